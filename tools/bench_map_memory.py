"""Peak memory of `usdexpr map` as the frame count grows (long sequences stream).

Loops a performer track (ping-pong, so there is no jump at the seams) to each
requested length, imports it as a driver stage, then runs `usdexpr map` in a
fresh Python process per length and reports that process's peak RSS
(``ru_maxrss``), wall time and output size. Flat memory = the peak does not
grow with the frame count.

    python tools/bench_map_memory.py --subject /tmp/s600/subject/subject.usda \
        --track /tmp/s600/performer/tracked40.json --frames 240 2400
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = """
import resource, sys
from usdexpr.cli.main import main
rc = main(sys.argv[1:])
print("MAXRSS_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
sys.exit(rc)
"""


def looped_track(src, n, out):
    """Write a JSON sequence of ``n`` frames: ``src`` played forwards, backwards, forwards, ..."""
    from usdexpr.io.points import read_sequence, write_sequence

    seq = read_sequence(src)
    fr = seq["frames"]
    cycle = np.concatenate([fr, fr[-2:0:-1]]) if len(fr) > 2 else fr
    reps = int(np.ceil(n / len(cycle)))
    frames = np.concatenate([cycle] * reps)[:n]
    write_sequence(out, frames, layout=seq["layout"], indices=seq["indices"], fps=seq["fps"] or 24)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subject", required=True)
    ap.add_argument("--track", required=True, help="a JSON sequence (e.g. performer/tracked40.json)")
    ap.add_argument("--layout", default="ict134")
    ap.add_argument("--frames", type=int, nargs="+", default=[240, 2400])
    ap.add_argument("--smooth", type=float, default=1.0)
    ap.add_argument("--workdir", default=None, help="keep outputs here (default: a temp folder, removed)")
    ap.add_argument("--json", default=None, help="also write the results as JSON")
    args = ap.parse_args(argv)
    from usdexpr.cli.main import main as cli

    results = []
    with tempfile.TemporaryDirectory() as tmpd:
        work = Path(args.workdir or tmpd)
        for n in args.frames:
            d = work / f"n{n}"
            d.mkdir(parents=True, exist_ok=True)
            looped_track(args.track, n, d / "track.json")
            rc = cli(["import-curves", str(d / "track.json"), "--layout", args.layout, "--out", str(d / "driver.usda"),
                      "--neutral-frame", "1"])
            if rc:
                return rc
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-c", CHILD, "map", "--subject", args.subject, "--driver",
                                str(d / "driver.usda"), "--out", str(d / "shot" / "shot.usda"),
                                "--smooth", str(args.smooth)], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode:
                print(p.stderr, file=sys.stderr)
                return p.returncode
            rss = int([ln for ln in p.stderr.splitlines() if ln.startswith("MAXRSS_KB")][-1].split()[1])
            stage = d / "shot" / "shot.usda"
            r = {"frames": n, "peak_rss_mib": round(rss / 1024, 1), "wall_s": round(wall, 1),
                 "s_per_frame": round(wall / n, 4), "stage_mib": round(stage.stat().st_size / 2**20, 2)}
            results.append(r)
            print(json.dumps(r))
            if args.workdir is None:
                for f in (d / "shot" / "textures").glob("*.png"):
                    f.unlink()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

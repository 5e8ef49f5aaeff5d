"""Time ``usdexpr render`` of a shot stage: the working tree against a git revision, in one run.

Both render the same frames of the same stage at the same size, alternating
(``--repeats`` each). Per run: the wall time of the process, the command's
``seconds`` and the seconds a frame (the median of the progress lines'
per-frame seconds after the first frame, which also carries the start:
imports, the stage, the EGL context, the shaders). Then the frames of the
two are compared pixel by pixel (largest difference in 8-bit code values,
pixels that differ at all and by more than 3 code values, render-test's
hard limit).

    python tools/bench_render.py STAGE [--frames 1-12] [--size 600x800] [--repeats 2] [--rev HEAD]
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench_common import REPO, baseline_tree, median, run_cli  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage")
    ap.add_argument("--frames", default="1-12")
    ap.add_argument("--size", default="600x800")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rev", default="HEAD", help="git revision of the baseline (default HEAD)")
    ap.add_argument("--work", default=None, help="folder for the frames (default: a temporary one)")
    a = ap.parse_args(argv)
    work = Path(a.work or tempfile.mkdtemp(prefix="bench-render-"))
    base = baseline_tree(a.rev, work / "baseline-src")
    trees = {f"baseline ({a.rev})": base, "current": REPO}
    stats = {k: [] for k in trees}
    for rep in range(a.repeats):
        for name, src in trees.items():
            out = work / f"{'base' if src == base else 'cur'}{rep}"
            wall, lines, doc = run_cli(src, ["render", Path(a.stage).resolve(), "--out", out, "--frames", a.frames,
                                             "--size", a.size], cwd=work)
            per = [x["seconds"] for x in lines]
            stats[name].append((wall, doc["seconds"], per[0], median(per[1:]) if len(per) > 1 else per[0], out))
            print(f"{name:16s} run {rep}: wall {wall:6.2f} s, render {doc['seconds']:6.2f} s, first frame "
                  f"{per[0]:5.2f} s, then {1e3 * stats[name][-1][3]:6.1f} ms a frame", flush=True)
    print(f"\n{len(lines)} frames at {a.size} of {a.stage}")
    print(f"{'':16s} {'wall s':>8s} {'render s':>9s} {'ms/frame':>9s}  (medians over {a.repeats} runs)")
    meds = {}
    for name, rows in stats.items():
        meds[name] = [median([r[k] for r in rows]) for k in (0, 1, 3)]
        w, s, f = meds[name]
        print(f"{name:16s} {w:8.2f} {s:9.2f} {1e3 * f:9.1f}")
    (bw, bs, bf), (cw, cs, cf) = meds.values()
    print(f"speed-up: {bw / cw:.2f}x wall, {bs / cs:.2f}x render seconds, {bf / cf:.2f}x a frame")

    from usdexpr.io.images import read_image

    b_out, c_out = stats[f"baseline ({a.rev})"][0][4], stats["current"][0][4]
    worst = []
    for p in sorted(b_out.glob("*.png")):
        x = read_image(p, dtype=np.uint8).astype(np.int16)
        y = read_image(c_out / p.name, dtype=np.uint8).astype(np.int16)
        d = np.abs(x - y).max(axis=2)
        worst.append((int(d.max()), int((d > 0).sum()), int((d > 3).sum())))
    print("pixels against the baseline (per frame: max code-value difference, pixels differing, pixels > 3):")
    print("  " + ", ".join(f"{m}/{n}/{h}" for m, n, h in worst))
    again = stats["current"][1][4] if a.repeats > 1 else None
    if again is not None:
        same = all((c_out / p.name).read_bytes() == (again / p.name).read_bytes() for p in c_out.glob("*.png"))
        print(f"current frames byte-identical run to run: {same}")


if __name__ == "__main__":
    main()

"""Time ``usdexpr render`` of a shot stage: the working tree against git revisions, in one run.

All render the same frames of the same stage at the same size, alternating
(``--repeats`` each; ``--rev`` may be given more than once, each a
baseline). Per run: the wall time of the process, its CPU time (user +
system of the child, all threads: llvmpipe rasterizes on every core), the
command's ``seconds``, the seconds a frame (the median of the progress
lines' per-frame seconds after the first frame, which also carries the start:
imports, the stage, the EGL context, the shaders) and the CPU seconds a
frame (the CPU time of the run less that of the same command for its first
frame alone, over the other frames: robust to a machine others load, where
wall times are not). Then the frames of the
working tree are compared pixel by pixel with each baseline's (largest
difference in 8-bit code values, pixels that differ at all and by more than
3 code values, render-test's hard limit) and with its own second run.

    python tools/bench_render.py STAGE [--frames 1-12] [--size 600x800] [--repeats 2] [--rev HEAD [--rev REV2]]
"""

import argparse
import resource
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
    ap.add_argument("--rev", action="append", default=None,
                    help="git revision of a baseline (default HEAD); give it again for more baselines")
    ap.add_argument("--work", default=None, help="folder for the frames (default: a temporary one)")
    a = ap.parse_args(argv)
    revs = a.rev or ["HEAD"]
    work = Path(a.work or tempfile.mkdtemp(prefix="bench-render-"))
    trees = {f"baseline ({rev})": baseline_tree(rev, work / f"baseline-src-{k}") for k, rev in enumerate(revs)}
    trees["current"] = REPO
    tags = {name: f"t{k}" for k, name in enumerate(trees)}
    stats = {k: [] for k in trees}
    width = max(map(len, trees))
    def timed(src, out, frames):
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall, lines, doc = run_cli(src, ["render", Path(a.stage).resolve(), "--out", out, "--frames", frames,
                                         "--size", a.size], cwd=work)
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime), lines, doc

    for rep in range(a.repeats):
        for name, src in trees.items():
            out = work / f"{tags[name]}-{rep}"
            wall, cpu, lines, doc = timed(src, out, a.frames)
            # the same command for the first frame alone: the CPU seconds of the other frames are the difference
            first = lines[0]["frame"]
            _, cpu_one, _, _ = timed(src, work / f"{tags[name]}-{rep}-one", f"{first}-{first}")
            per = [x["seconds"] for x in lines]
            cpu_frame = (cpu - cpu_one) / max(len(lines) - 1, 1)
            stats[name].append((wall, cpu, doc["seconds"], median(per[1:]) if len(per) > 1 else per[0], cpu_frame,
                                out))
            print(f"{name:{width}s} run {rep}: wall {wall:6.2f} s, cpu {cpu:6.2f} s, render {doc['seconds']:6.2f} s, "
                  f"first frame {per[0]:5.2f} s, then {1e3 * stats[name][-1][3]:6.1f} ms a frame, "
                  f"{1e3 * cpu_frame:6.1f} cpu ms a frame", flush=True)
    print(f"\n{len(lines)} frames at {a.size} of {a.stage}")
    print("wall, cpu and render s: the whole command; ms/frame: the progress lines' seconds after the first frame;")
    print("cpu ms/frame: (cpu of the command - cpu of the same command for its first frame alone) / (frames - 1)")
    print(f"{'':{width}s} {'wall s':>8s} {'cpu s':>8s} {'render s':>9s} {'ms/frame':>9s} {'cpu ms/frame':>13s}  "
          f"(medians over {a.repeats} runs)")
    meds = {}
    for name, rows in stats.items():
        meds[name] = [median([r[k] for r in rows]) for k in range(5)]
        w, c, s, f, cf = meds[name]
        print(f"{name:{width}s} {w:8.2f} {c:8.2f} {s:9.2f} {1e3 * f:9.1f} {1e3 * cf:13.1f}")
    cur = meds["current"]
    for name in list(trees)[:-1]:
        b = meds[name]
        print(f"speed-up over {name}: {b[0] / cur[0]:.2f}x wall, {b[1] / cur[1]:.2f}x cpu, {b[2] / cur[2]:.2f}x render "
              f"seconds, {b[3] / cur[3]:.2f}x a frame, {b[4] / cur[4]:.2f}x cpu a frame")

    from usdexpr.io.images import read_image

    c_out = stats["current"][0][5]
    for name in list(trees)[:-1]:
        b_out = stats[name][0][5]
        worst = []
        for p in sorted(b_out.glob("*.png")):
            x = read_image(p, dtype=np.uint8).astype(np.int16)
            y = read_image(c_out / p.name, dtype=np.uint8).astype(np.int16)
            d = np.abs(x - y).max(axis=2)
            worst.append((int(d.max()), int((d > 0).sum()), int((d > 3).sum())))
        print(f"pixels against {name} (per frame: max code-value difference, pixels differing, pixels > 3):")
        print("  " + ", ".join(f"{m}/{n}/{h}" for m, n, h in worst))
        same = all((b_out / p.name).read_bytes() == (c_out / p.name).read_bytes() for p in c_out.glob("*.png"))
        print(f"  frames byte-identical to {name}'s: {same}")
    again = stats["current"][1][5] if a.repeats > 1 else None
    if again is not None:
        same = all((c_out / p.name).read_bytes() == (again / p.name).read_bytes() for p in c_out.glob("*.png"))
        print(f"current frames byte-identical run to run: {same}")

if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Time ``usdexpr demo`` phase by phase (in-process, the same code the CLI runs).

    python tools/bench_demo.py --quick              # the README's first-impression run
    python tools/bench_demo.py                      # the default demo
    python tools/bench_demo.py --out /tmp/d --keep  # reuse a folder (sample generated once)
    python tools/bench_demo.py --measure out/sample # measurements on a sample folder, no demo run:
        3D head pose vs the performer's true pose (40-point noisy track, and all 134 points),
        3D synthesis on the held-out meshes (usdexpr vs global vs neutral)

Without --keep a fresh temporary folder is used, so the first run includes
generating the sample; ``--runs 2`` then times a second run that reuses it.
Prints one line per run: wall seconds per phase and the total, plus the
machine's CPU count and load (timings on a loaded machine are not comparable).
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default=None, help="demo folder (default: a fresh temporary one)")
    p.add_argument("--keep", action="store_true", help="keep and reuse --out")
    p.add_argument("--runs", type=int, default=1, help="runs in the same folder (2: the second reuses the sample)")
    p.add_argument("--measure", default=None, metavar="SAMPLE_DIR", help="print the pose and 3D synthesis numbers")
    a = p.parse_args()
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    if a.measure:
        import json

        from usdexpr.pipeline.demo import sample_mesh_evaluation, sample_pose_evaluation

        for track in ("tracked40", "points"):
            print(f"head pose from {track}:", json.dumps(sample_pose_evaluation(a.measure, track)))
        print("3D synthesis on held-out meshes:", json.dumps(sample_mesh_evaluation(a.measure)))
        return 0
    from usdexpr.pipeline.demo import DemoConfig, run_demo

    cfg = DemoConfig.quick() if a.quick else DemoConfig()
    tmp = None
    if a.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="usdexpr-bench-demo-")
        out = Path(tmp.name)
    else:
        out = Path(a.out)
    print(f"cpus {os.cpu_count()}, load {os.getloadavg()[0]:.1f}; config {'quick' if a.quick else 'default'} "
          f"{cfg.sample.width}x{cfg.sample.height}, {cfg.sample.performer_frames} frames; out {out}")
    for r in range(a.runs):
        t0 = time.perf_counter()
        res = run_demo(out, cfg)
        wall = time.perf_counter() - t0
        phases = ", ".join(f"{k} {v:.1f}" for k, v in res["timings"].items() if k != "total")
        print(f"run {r + 1}: {wall:.1f} s ({phases}); load {os.getloadavg()[0]:.1f}")
    if tmp is not None and not a.keep:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())

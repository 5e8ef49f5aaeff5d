#!/usr/bin/env python
"""The real-face benchmark: a subject built from a tracked video, measured on its held-out frames.

    python tools/real_benchmark.py [--data DIR] --out DIR [--tracked DIR]

On the actress clip (``WolfgangLanger_Pexels.mp4`` in ``--data``, default
``../shared/data/real`` beside the repository; ``tools/fetch_real_data.py``
fetches it where that is missing), with the library's own steps (:func:`usdexpr.pipeline.demo.real_benchmark`,
which ``usdexpr demo --real`` runs too):

1. track: MediaPipe Face Mesh, 478 points (:func:`usdexpr.pipeline.track.track`)
   into OUT/actress/frame.NNNN.{png,json} and OUT/actress.json (``--tracked
   DIR`` uses frames tracked before instead, and is reported as such);
2. select: 15 examples and 5 teeth examples by subregion cover of the frames
   not covered by hands (64-231 excluded), the neutral the frame nearest the
   median shape; 40 held-out frames more than 2 frames from every example,
   spread over the clip; the other frames more than 2 frames from every
   held-out one are the training points (PCA) (:func:`usdexpr.pipeline.select.select_capture`,
   into OUT/split);
3. build: the subject (:func:`usdexpr.pipeline.build.build_subject`) written
   to OUT/subject/subject.usda;
4. synthesis: each held-out frame synthesized at its own points with
   usdexpr, global and warp_only (:func:`usdexpr.pipeline.evaluate.evaluate_synthesis`),
   PSNR and SSIM over three masks from the tracked points: ``face`` (the
   convex hull of the layout's outline), ``mouth`` (the subject's ``mouth``
   and ``teeth`` region masks) and ``upper`` (``forehead_r/l``, ``brow_r/l``,
   ``glabella``, ``eye_r/l``), the region masks being the subject's, warped to
   each held-out frame's points. Face numbers are means over the frames; a
   region's PSNR pools its squared error over them, its SSIM is the
   pixel-weighted mean;
5. propagation: from 17 known points (ict134's ``track17`` brows, eye corners,
   nose tip, mouth corners and lips, carried onto mediapipe478 by ict134's
   mediapipe478 correspondence), the mean error (px) on the other points of
   usdexpr's default inference (``SynthesisSettings.inference``), of the
   paper's hierarchical propagation and of the shape prior, of the neutral
   (no inference) and of one global PCA fit
   (:func:`usdexpr.core.propagation.global_pca_fit`), and the face PSNR of
   synthesis from the inferred points (:func:`usdexpr.pipeline.evaluate.evaluate_propagation`).

Writes OUT/real_benchmark.json::

    {"frames": N, "methods": {"usdexpr"|"global"|"warp_only": {"face"|"mouth"|"upper": {"psnr": dB, "ssim": s}}},
     "propagation": {"known": 17, "usdexpr_px": e, "neutral_px": e, "global_pca_px": e, ...},
     "seconds": {stage: s}, ...}

Deterministic: the same video gives the same numbers (the seconds aside).
"""

import argparse
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "real"


def main():
    from usdexpr.pipeline.demo import REAL_ACTRESS, RealBenchmarkConfig, real_benchmark

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_DATA), help=f"folder with {REAL_ACTRESS} (default %(default)s)")
    ap.add_argument("--out", required=True, help="output folder (tracked frames, split, subject, JSON)")
    ap.add_argument("--tracked", default=None, metavar="DIR",
                    help="frame.NNNN.{png,json} tracked before (skips the tracking)")
    ap.add_argument("--count", type=int, default=15, help="examples (default 15)")
    ap.add_argument("--teeth", type=int, default=5, help="teeth examples (default 5)")
    ap.add_argument("--heldout", type=int, default=40, help="held-out frames (default 40)")
    ap.add_argument("--gap", type=int, default=2, help="held-out frames are more than this from every example")
    args = ap.parse_args()

    from usdexpr.io.report import write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.tracked:
        frames_dir = Path(args.tracked)
        tracking = {"source": str(frames_dir), "tracked_here": False}
    else:
        from usdexpr.pipeline.track import track

        video = Path(args.data) / REAL_ACTRESS
        if not video.is_file():
            sys.exit(f"real_benchmark: {video} not found; give --data DIR with {REAL_ACTRESS} "
                     "(python tools/fetch_real_data.py fetches it)")
        frames_dir = out / "actress"
        if frames_dir.exists():
            shutil.rmtree(frames_dir)
        summary = track(video, out / "actress.json", images_out=frames_dir)
        tracking = {"source": str(video), "tracked_here": True, "frames": summary.frames, "tracked": summary.tracked,
                    "null_frames": list(summary.null_frames)}
    t_track = time.perf_counter() - t0
    cfg = RealBenchmarkConfig(count=args.count, teeth=args.teeth, heldout=args.heldout, gap=args.gap)
    res = real_benchmark(frames_dir, out, cfg, log=lambda m: print(m, file=sys.stderr))
    res.pop("subject")
    res["seconds"] = {"track": round(t_track, 2), **res["seconds"]}
    res["seconds"]["total"] = round(time.perf_counter() - t0, 2)
    res["tracking"] = tracking
    write_json(out / "real_benchmark.json", res)
    print(f"{'method':10s} {'face':>14s} {'mouth':>14s} {'upper':>14s}   (PSNR dB / SSIM, {res['frames']} frames)")
    for m, v in res["methods"].items():
        print(f"{m:10s} " + " ".join(f"{v[k]['psnr']:7.2f}/{v[k]['ssim']:.3f}" for k in ("face", "mouth", "upper")))
    p = res["propagation"]
    print(f"propagation from {p['known']} points, unknown-point error (px): default ({p['default_inference']}) "
          f"{p['usdexpr_px']:.2f}, hierarchical {p['hierarchical_px']:.2f}, prior {p['prior_px']:.2f}, "
          f"neutral {p['neutral_px']:.2f}, global PCA {p['global_pca_px']:.2f}")
    s = p["synthesis_face_psnr"]
    print(f"face PSNR from the inferred points: hierarchical {s['hierarchical']:.2f}, prior {s['prior']:.2f} "
          f"(all points {s['all_points']:.2f}, warp_only from the known {s['warp_only']:.2f})")
    print(f"seconds: {res['seconds']}; wrote {out / 'real_benchmark.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

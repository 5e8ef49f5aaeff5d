#!/usr/bin/env python
"""Synthesis on a real capture: build a subject from tracked video frames and measure it on held-out frames.

A folder of tracked frames (``NAME.png`` beside ``NAME.json`` in a layout,
e.g. MediaPipe's 478 points) is one capture session. The script

1. takes the frames outside ``--exclude`` (frame ranges where hands cover the
   face) as the capture, the one nearest the median shape after removing the
   head motion as the neutral (:func:`usdexpr.core.mapping.auto_neutral_frame`);
2. chooses ``--count`` examples and ``--teeth`` teeth examples by subregion
   cover (:func:`usdexpr.pipeline.select.select_capture`);
3. builds the subject (:func:`usdexpr.pipeline.build.build`; its warnings are
   counted) and holds out every capture frame more than ``--gap`` frames from
   every example;
4. synthesizes each held-out frame at its own points with usdexpr, global and
   warp_only and prints the face PSNR (:func:`usdexpr.core.evaluation.evaluate`),
   the mouth (lips and mouth interior) and upper-face (forehead, brows,
   glabella, eyes) PSNR pooled over the frames, and the PSNR of a ring
   around the face (the pixels within ``--ring`` of the face width outside
   the face mask: hair, ears, neck, collar, where the warped face meets the
   rest of the photo).

    python tools/measure_real_synthesis.py --frames /tmp/real/actress --exclude 64-231 [--json out.json]
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from usdexpr import tolerances
from usdexpr.core.evaluation import evaluate, face_mask
from usdexpr.core.mapping import auto_neutral_frame
from usdexpr.core.synthesis import METHODS, Synthesizer
from usdexpr.io.examples import find_examples, read_layout_points
from usdexpr.io.images import read_image
from usdexpr.io.layouts import load_layout
from usdexpr.pipeline.build import build
from usdexpr.pipeline.select import select_capture
from usdexpr.pipeline.settings import DEFAULTS

MOUTH = ("mouth", "teeth")
UPPER = ("forehead_r", "forehead_l", "brow_r", "brow_l", "glabella", "eye_r", "eye_l")


def ranges(spec):
    """Frame numbers of ``"64-231,300-310"``."""
    out = set()
    for part in filter(None, (spec or "").split(",")):
        lo, _, hi = part.partition("-")
        out |= set(range(int(lo), int(hi or lo) + 1))
    return out


def frame_number(name):
    return int("".join(c for c in name if c.isdigit()))


def pooled(summary, method, names):
    """PSNR of the regions ``names`` pooled over the frames (from the per-frame region PSNRs and pixel counts)."""
    sse = cnt = 0.0
    for entry in summary["methods"][method]["per_frame"]:
        for n in names:
            r = entry["regions"].get(n)
            if r is not None and np.isfinite(r["psnr"]):
                sse += 10 ** (-r["psnr"] / 10) * r["pixels"] * 3
                cnt += r["pixels"] * 3
    return float(10 * np.log10(cnt / sse)) if sse > 0 else float("nan")


def ring_psnr(syn, frames, fraction):
    """Mean over frames of each method's PSNR in the ring outside the face mask, ``{method: dB}``."""
    out = {m: [] for m in METHODS}
    for _, gt, pts in frames:
        face = face_mask(syn.layout, pts, syn.subject.size)
        ring_pts = pts[syn.layout.outline]
        width = ring_pts[:, 0].max() - ring_pts[:, 0].min()
        grown = ndimage.distance_transform_edt(~face) <= fraction * width
        ring = grown & ~face
        for m in METHODS:
            img = syn.synthesize(pts, method=m).image
            d = (img[ring] - gt[ring]).astype(np.float64)
            out[m].append(10 * np.log10(1.0 / max((d ** 2).mean(), 1e-12)))
    return {m: float(np.mean(v)) for m, v in out.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", default="/tmp/real/actress", help="folder of tracked frames NAME.png + NAME.json")
    ap.add_argument("--layout", default="mediapipe478")
    ap.add_argument("--exclude", default="64-231", help="frame ranges left out of the capture (hands on the face)")
    ap.add_argument("--count", type=int, default=15)
    ap.add_argument("--teeth", type=int, default=5)
    ap.add_argument("--gap", type=int, default=2, help="held-out frames are more than this from every example")
    ap.add_argument("--ring", type=float, default=0.25, help="ring width outside the face, fraction of its width")
    ap.add_argument("--sheet", default=None, help="write PNGs of some held-out frames (gt | usdexpr | global) here")
    ap.add_argument("--json", default=None, help="write the numbers here")
    ap.add_argument("--surround", type=float, default=tolerances.SURROUND_FADE,
                    help="Synthesizer(surround=): how far the neutral photo follows the face (0: not at all)")
    ap.add_argument("--relax-limit", type=float, default=None,
                    help="accept fold relaxations up to this fraction of the face size (default: the build's)")
    ap.add_argument("--no-repair", action="store_true",
                    help="align folded examples through their points as tracked (the fold checks off)")
    args = ap.parse_args()
    if args.no_repair:
        import usdexpr.core.standard as standard
        import usdexpr.pipeline.build as building

        def as_tracked(layout, points, reference):
            return standard.FoldRepair(points=np.asarray(points, float), folded=np.zeros(0, np.int64), moved=0.0,
                                       usable=True)
        standard.repair_folds = building.repair_folds = as_tracked
    if args.relax_limit is not None:
        tolerances.FOLD_RELAX_MAX_FRACTION = args.relax_limit
    layout = load_layout(args.layout)
    skip = ranges(args.exclude)
    items = [it for it in find_examples(Path(args.frames), images=True) if frame_number(it[0]) not in skip]
    nums = [frame_number(n) for n, _, _ in items]
    pts = [read_layout_points(p, layout) for _, p, _ in items]
    k0 = auto_neutral_frame(np.array(pts), np.asarray(layout.stable))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="real_synth_") as tmp:
        cap = Path(tmp) / "capture"
        cap.mkdir()
        for k, (name, p, img) in enumerate(items):
            stem = "neutral" if k == k0 else name
            os.symlink(Path(p).resolve(), cap / f"{stem}{Path(p).suffix}")
            os.symlink(Path(img).resolve(), cap / f"{stem}{Path(img).suffix}")
        sel = select_capture(cap, layout, count=args.count, teeth=args.teeth, out=Path(tmp) / "split")
        res = build(Path(tmp) / "split" / "examples", layout, teeth_dir=Path(tmp) / "split" / "teeth")
    t_build = time.perf_counter() - t0
    subject = res.subject
    by_name = {("neutral" if k == k0 else n): k for k, (n, _, _) in enumerate(items)}
    chosen = [by_name[sel.names[i]] for i in list(sel.examples) + list(sel.teeth)]
    used = np.array([nums[k] for k in chosen])
    held = [k for k in range(len(items)) if np.abs(used - nums[k]).min() > args.gap]
    frames = [(items[k][0], read_image(items[k][2]), pts[k]) for k in held]
    syn = Synthesizer(subject, teeth_from=DEFAULTS.teeth_from, locality=DEFAULTS.locality,
                      interpolation=DEFAULTS.interpolation, surround=args.surround)
    t1 = time.perf_counter()
    summary, _ = evaluate(syn, frames)
    ring = ring_psnr(syn, frames, args.ring)
    t_eval = time.perf_counter() - t1
    out = {"neutral": items[k0][0], "examples": sorted(int(nums[k]) for k in chosen), "heldout": len(frames),
           "build_warnings": len(res.warnings), "build_seconds": t_build, "eval_seconds": t_eval, "methods": {}}
    for m in METHODS:
        out["methods"][m] = {"face": summary["methods"][m]["psnr"], "mouth": pooled(summary, m, MOUTH),
                             "upper": pooled(summary, m, UPPER), "ring": ring[m],
                             "eyes": pooled(summary, m, ("eye_r", "eye_l"))}
    out["roundtrip"] = summary["misalignment"]["roundtrip_psnr"]
    if args.sheet:
        from usdexpr.io.images import write_image
        Path(args.sheet).mkdir(parents=True, exist_ok=True)
        for name, gt, p in frames[::max(1, len(frames) // 6)]:
            row = [gt] + [syn.synthesize(p, method=m).image for m in ("usdexpr", "global")]
            write_image(Path(args.sheet) / f"{name}.png", np.clip(np.concatenate(row, axis=1), 0, 1))
    print(f"neutral {out['neutral']}, {len(chosen)} examples {out['examples']}, {len(frames)} held out, "
          f"{len(res.warnings)} build warnings ({t_build:.0f} s build, {t_eval:.0f} s eval)", file=sys.stderr)
    print(f"{'method':10s} {'face':>7s} {'mouth':>7s} {'upper':>7s} {'eyes':>7s} {'ring':>7s}")
    for m in METHODS:
        r = out["methods"][m]
        print(f"{m:10s} {r['face']:7.2f} {r['mouth']:7.2f} {r['upper']:7.2f} {r['eyes']:7.2f} {r['ring']:7.2f}")
    print(f"roundtrip {out['roundtrip']:.2f} dB")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

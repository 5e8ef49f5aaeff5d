"""Where synthesis error comes from, and how much better any geometry-driven weights could do.

    usdexpr sample --out /tmp/s600
    usdexpr build /tmp/s600/examples --layout ict134 --teeth /tmp/s600/teeth --training /tmp/s600/training \
        --out /tmp/s600/subject/subject.usda
    python tools/measure_synthesis_budget.py /tmp/s600/subject/subject.usda /tmp/s600/heldout

Two tables, per region:

- **share**: each region's share of the face pixels and of the squared error
  of ``usdexpr`` and ``global`` in the synthesized images (region labels
  carried by the warp, the face outline's interior, pooled over frames);
- **oracle**: in the standard frame, on each face region's unblended pixels,
  the PSNR of the image-optimal convex weights (the examples' aligned
  textures fitted to the aligned ground truth by eq. 2's QP on pixels
  instead of points) next to the ``usdexpr`` and ``global`` weights: the
  ceiling of any weights computed from geometry with these examples.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usdexpr.core.evaluation import face_mask  # noqa: E402
from usdexpr.core.qp import ConvexProjector  # noqa: E402
from usdexpr.core.synthesis import Synthesizer  # noqa: E402
from usdexpr.core.warp import Warp  # noqa: E402
from usdexpr.io.examples import read_heldout  # noqa: E402
from usdexpr.io.subject import read_subject  # noqa: E402


def _psnr(sse, count):
    return float(10 * np.log10(count / max(sse, 1e-300)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("subject")
    ap.add_argument("heldout")
    args = ap.parse_args(argv)
    sub = read_subject(args.subject)
    syn = Synthesizer(sub)
    lay = sub.layout
    frames = read_heldout(args.heldout, lay, sub.size)
    names = [r.name for r in syn.regions]
    R = len(names)
    share = {m: np.zeros(R + 1) for m in ("usdexpr", "global")}
    pixels = np.zeros(R + 1)
    oracle = {m: np.zeros(R) for m in ("oracle", "usdexpr", "global")}
    values = np.zeros(R)
    align = Warp(syn.std_m, syn.triangles, (syn.width, syn.height))
    face_idx = syn.face_idx
    for _, img, pts in frames:
        face = face_mask(lay, pts, sub.size)
        lab = syn.labels(pts)
        for m in share:
            err = ((syn.synthesize(pts, method=m).image - img) ** 2).sum(axis=2)
            for k in range(R + 1):
                sel = face & (lab == k)
                share[m][k] += err[sel].sum()
                if m == "usdexpr":
                    pixels[k] += sel.sum()
        aligned, _ = align.apply(img.astype(np.float32), lay.with_margin(pts))
        g = aligned.reshape(-1, 3)[syn.flat]
        W, _ = syn.region_weight_matrix(pts)
        gw, _ = syn.global_weights(pts)
        for k, lo, hi in syn.pure_slices:
            if syn.regions[k].teeth:
                continue
            T = syn.textures[face_idx, lo:hi].reshape(len(face_idx), -1).astype(np.float64)
            x = g[lo:hi].reshape(-1).astype(np.float64)
            for m, c in (("oracle", ConvexProjector(T).weights(x)), ("usdexpr", W[k, face_idx]),
                         ("global", gw[face_idx])):
                oracle[m][k] += float(((c @ T - x) ** 2).sum())
            values[k] += x.size
    out = {"frames": len(frames), "share": {}, "oracle": {}}
    for k, name in enumerate(["(outside regions)"] + names):
        out["share"][name] = {"pixels": pixels[k] / pixels.sum(),
                              **{m: share[m][k] / share[m].sum() for m in share},
                              "psnr_usdexpr": _psnr(share["usdexpr"][k], 3 * pixels[k]),
                              "psnr_global": _psnr(share["global"][k], 3 * pixels[k])}
    for k, name in enumerate(names):
        if values[k]:
            out["oracle"][name] = {m: _psnr(oracle[m][k], values[k]) for m in oracle}
    out["oracle"]["all face regions"] = {m: _psnr(oracle[m].sum(), values.sum()) for m in oracle}
    print(f"{'region':18s} {'pixels':>7s} {'usdexpr':>8s} {'global':>7s}   share of the squared error", file=sys.stderr)
    for name, v in out["share"].items():
        print(f"{name:18s} {100 * v['pixels']:6.1f}% {100 * v['usdexpr']:7.1f}% {100 * v['global']:6.1f}%",
              file=sys.stderr)
    print(f"{'region':18s} {'oracle':>7s} {'usdexpr':>8s} {'global':>7s}   PSNR, standard frame", file=sys.stderr)
    for name, v in out["oracle"].items():
        print(f"{name:18s} {v['oracle']:7.2f} {v['usdexpr']:8.2f} {v['global']:7.2f}", file=sys.stderr)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""How much better could each region's convex weights be? Oracle bounds on held-out frames.

    python tools/measure_region_oracle.py SUBJECT HELDOUT_DIR

Every held-out photo is aligned to the standard shape (as the build aligns
the examples) and compared, over each face region's unblended pixels, with
the composites (eq. 6) of four weight vectors over the face examples:

- ``global``: the global baseline's weights (one convex fit of all points);
- ``usdexpr``: the subject's per-region weights (as synthesis computes them);
- ``oracle_region``: per region, the convex weights that fit the photo's own
  aligned texture best (least squares on the simplex): no geometry, the
  best any per-region weights could do with these examples;
- ``oracle_global``: one such vector for the whole face.

Printed: the pooled PSNR (dB, standard frame) of each per region and over
all face regions. A second table, from the same synthesized images as
``usdexpr eval`` (face mask, each frame's labels), gives the mean per-frame
PSNR over the face regions of usdexpr, of global and of the best of the two
chosen per region and per frame with hindsight: the most that any rule
choosing between the two weight vectors could gain.
"""

import argparse
import sys

import numpy as np


def simplex_ls(T, y):
    """``argmin ||T^T w - y||^2`` over the simplex: ``T (k, N)``, ``y (N,)`` -> ``(k,)``."""
    import quadprog

    H = T @ T.T
    k = len(H)
    H = H + 1e-9 * max(np.trace(H), 1e-12) * np.eye(k)
    C = np.concatenate([np.ones((k, 1)), np.eye(k)], 1)
    b = np.concatenate([[1.0], np.zeros(k)])
    return quadprog.solve_qp(H, T @ y, C, b, meq=1)[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("subject")
    ap.add_argument("heldout")
    args = ap.parse_args()

    from usdexpr.core.evaluation import face_mask
    from usdexpr.core.warp import Warp
    from usdexpr.io.examples import read_heldout
    from usdexpr.io.subject import read_subject
    from usdexpr.pipeline.settings import DEFAULTS

    subject = read_subject(args.subject)
    frames = read_heldout(args.heldout, subject.layout, subject.size)
    syn = DEFAULTS.synthesizer(subject)
    lay = subject.layout
    names = [r.name for r in lay.regions]
    to_std = Warp(syn.std_m, syn.triangles, subject.size)
    T = syn.textures.astype(np.float64)
    fi = syn.face_idx
    pure = [(k, lo, hi) for k, lo, hi in syn.pure_slices if k in syn.face_regions]
    allp = np.concatenate([np.arange(lo, hi) for _, lo, hi in pure])
    sse = {k: np.zeros(4) for k, _, _ in pure}
    count = {k: 0 for k, _, _ in pure}
    per_frame = []
    for _, gt, pts in frames:
        al = to_std.apply(gt, lay.with_margin(pts), cubic=True)[0].reshape(-1, 3).astype(np.float64)[syn.flat]
        W, _ = syn.region_weight_matrix(pts)
        g, _ = syn.global_weights(pts)
        og = np.zeros(syn.m)
        og[fi] = simplex_ls(T[fi][:, allp].reshape(len(fi), -1), al[allp].reshape(-1))
        for k, lo, hi in pure:
            y = al[lo:hi].reshape(-1)
            Tr = T[:, lo:hi].reshape(syn.m, -1)
            orr = np.zeros(syn.m)
            orr[fi] = simplex_ls(Tr[fi], y)
            for j, w in enumerate((g, W[k], orr, og)):
                sse[k][j] += float(((w @ Tr - y) ** 2).sum())
            count[k] += y.size
        # the image-frame bound: the better of usdexpr and global per region, with hindsight
        face = face_mask(lay, pts, subject.size)
        labels = syn.labels(pts)
        err = {m: ((syn.synthesize(pts, method=m).image.astype(np.float64) - gt) ** 2).sum(-1)
               for m in ("usdexpr", "global")}
        tot = np.zeros(3)
        px = 0
        for k in syn.face_regions + syn.teeth_regions:
            rm = face & (labels == k + 1)
            eu, eg = err["usdexpr"][rm].sum(), err["global"][rm].sum()
            tot += (eu, eg, min(eu, eg))
            px += 3 * int(rm.sum())
        per_frame.append(10 * np.log10(px / tot))
    print(f"{len(frames)} frames; pooled PSNR (dB) in the standard frame over each region's unblended pixels")
    print(f"{'region':12s} {'global':>7s} {'usdexpr':>7s} {'oracle_region':>13s} {'oracle_global':>13s}")
    for k, _, _ in pure:
        print(f"{names[k]:12s} " + " ".join(f"{10 * np.log10(count[k] / v):{w}.2f}"
                                              for v, w in zip(sse[k], (7, 7, 13, 13))))
    tot = sum(sse.values())
    c = sum(count.values())
    print(f"{'all':12s} " + " ".join(f"{10 * np.log10(c / v):{w}.2f}" for v, w in zip(tot, (7, 7, 13, 13))))
    pf = np.array(per_frame)
    print(f"image frame, mean per-frame PSNR over the regions: usdexpr {pf[:, 0].mean():.3f}, global "
          f"{pf[:, 1].mean():.3f}, best of the two per region and frame {pf[:, 2].mean():.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Time one synthesized frame (weights, composite, blend, layers, warp) against a dense implementation.

The dense implementation is the straightforward reading of sec. 6-7: for every
region, every example composited at every pixel of the image (no pixel lists,
no skipping of negligible weights), the blend of eq. 7 evaluated at every
pixel from the stack of region images, the layered regions (teeth, eyeballs)
composited from every example over their whole domains, the QP set up from
scratch per region, the warp by OpenCV's remap over the whole image (the
sampler synthesis uses, bicubic by default), and the openings' contour
pixels from a 4 x 4 supersampled raster of the whole image. Both run in the
same process on the same frame; the script prints the per-stage medians, the ratio and the
largest pixel difference between the two outputs.

    python tools/bench_synthesis.py /tmp/s600/subject/subject.usda [--points P.json] [--repeat 7] \
        [--interpolation cubic|linear]
"""

import argparse
import sys
import time

import numpy as np


def dense_frame(subject, points, syn):
    """The straightforward implementation; returns (image, timings)."""
    import cv2

    from usdexpr import tolerances
    from usdexpr.core.layers import PIECES, apply_affine, layer_map, layer_pieces, visible_layer
    from usdexpr.core.qp import ConvexProjector
    from usdexpr.core.similarity import apply_similarity, similarity
    from usdexpr.core.warp import raster_triangles

    def sample(img, xy, where):
        """``img`` at positions ``xy`` of the pixels ``where`` (row-major), from a whole-image remap."""
        maps = np.zeros((2, h, w), np.float32)
        maps[:, where] = (xy - 0.5).T
        res = cv2.remap(np.ascontiguousarray(img, np.float32), maps[0], maps[1],
                        cv2.INTER_CUBIC if syn.interpolation == "cubic" else cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return res[where]

    tm = {}
    t0 = time.perf_counter()
    lay = subject.layout
    w, h = subject.size
    st = lay.stable
    norm = apply_similarity(similarity(points[st], subject.standard[st]), points)
    exn = [apply_similarity(similarity(e.points[st], subject.standard[st]), e.points) for e in subject.examples]
    face = [i for i, e in enumerate(subject.examples) if e.role == "face"]
    teeth = list(syn.teeth_examples)                      # the synthesizer's teeth example set
    m = len(subject.examples)
    W = np.zeros((len(lay.regions), m))
    std = subject.standard

    def region(P, p):                                  # the region's points aligned onto the standard's (core.qp)
        return apply_similarity(similarity(P[p], std[p]), P[p]).ravel()

    for k, r in enumerate(lay.regions):
        role = teeth if r.teeth else face
        Gi = np.stack([region(exn[i], r.points) for i in role])
        W[k, role] = ConvexProjector(Gi, syn.locality).weights(region(norm, r.points))
    t1 = time.perf_counter()
    tm["weights"] = t1 - t0
    tex = [e.texture for e in subject.examples]
    region_img = np.zeros((len(lay.regions), subject.size[1], subject.size[0], 3), np.float32)
    for k in range(len(lay.regions)):
        for i in range(m):
            region_img[k] += np.float32(W[k, i]) * tex[i]
    t2 = time.perf_counter()
    tm["composite"] = t2 - t1
    a = np.where(subject.blend_a > 0, subject.blend_a, subject.mask).astype(np.int64)
    b = np.where(subject.blend_b > 0, subject.blend_b, a).astype(np.int64)
    r = subject.blend_weight[..., None]
    hh, ww = np.mgrid[0:subject.size[1], 0:subject.size[0]]
    ia = region_img[np.maximum(a - 1, 0), hh, ww]
    ib = region_img[np.maximum(b - 1, 0), hh, ww]
    std = syn.base.reshape(subject.size[1], subject.size[0], 3).copy()
    inside = a > 0
    std[inside] = (r * ia + (1 - r) * ib)[inside]
    t3 = time.perf_counter()
    tm["blend"] = t3 - t2
    # layers (the teeth): every example at every domain pixel, weighted by its visibility
    layer_img = np.zeros((PIECES, h * w, 3), np.float32)
    floor = tolerances.LAYER_VISIBILITY_FLOOR
    for k, piece, flat, tex, vis, seen, seen_any in syn.layers:
        wv = W[k][:, None] * vis
        plain = np.einsum("m,mdc->dc", W[k], tex)
        fb = np.where(seen_any[:, None], seen, plain)
        layer_img[piece, flat] = (np.einsum("md,mdc->dc", wv, tex) + floor * fb) / (wv.sum(axis=0) + floor)[:, None]
    t4 = time.perf_counter()
    tm["layers"] = t4 - t3
    dst = lay.with_margin(points)
    tri, bary = raster_triangles(dst, syn.triangles, subject.size)   # openings first
    cov = tri >= 0
    src = lay.with_margin(subject.standard)[syn.triangles[tri[cov]]]
    pos = np.einsum("pk,pkd->pd", bary[cov].astype(np.float64), src)
    which = visible_layer(lay, points, subject.size, syn.triangles).reshape(h, w)[cov]   # layered pixels
    piece_of = np.full(len(pos), -1)
    ys, xs = np.nonzero(cov)
    for k in lay.layered_regions():
        sel = np.flatnonzero(which == k + 1)
        xy = np.stack([xs[sel] + 0.5, ys[sel] + 0.5], axis=1)
        side = layer_pieces(lay.regions[k], dst, xy)
        for p in range(PIECES):
            if (side == p).any():
                pos[sel[side == p]] = apply_affine(layer_map(lay.regions[k], dst, syn.std_m, p, syn.std_m),
                                                   xy[side == p])
                piece_of[sel[side == p]] = p
    ok = (pos[:, 0] >= 0) & (pos[:, 0] <= w) & (pos[:, 1] >= 0) & (pos[:, 1] <= h)
    # beyond the standard image: the neutral photo warped to the target
    npos = np.einsum("pk,pkd->pd", bary[cov].astype(np.float64),
                     syn.neutral_m[syn.triangles[tri[cov]]])
    out = subject.neutral_image.copy()
    sources = [(std, pos, ok & (piece_of == -1))]
    sources += [(layer_img[p].reshape(h, w, 3), pos, ok & (piece_of == p)) for p in range(PIECES)]
    sources += [(subject.neutral_image, npos, ~ok)]
    for img, at, use in sources:
        cj = cov.copy()
        cj[cov] = use
        out[cj] = sample(img, at[use], cj)
    if syn.antialias:
        # contour pixels: the opening's share of 4 x 4 samples of the whole image mixes layer and skin
        ss = tolerances.EDGE_SUPERSAMPLE
        fine = visible_layer(lay, points * ss, (w * ss, h * ss), syn.triangles).reshape(h, ss, w, ss)
        opening = visible_layer(lay, points, subject.size, syn.triangles).reshape(h, w)
        before = out.copy()
        for k in lay.layered_regions():
            share = (fine == k + 1).mean(axis=(1, 3))
            ys_, xs_ = np.nonzero((share > 0) & (share < 1))
            xy = np.stack([xs_ + 0.5, ys_ + 0.5], axis=1)
            side = layer_pieces(lay.regions[k], dst, xy)
            layer_val = np.empty((len(xy), 3), np.float32)
            for p in range(PIECES):
                at = side == p
                if at.any():
                    q = apply_affine(layer_map(lay.regions[k], dst, syn.std_m, p, syn.std_m), xy[at])
                    where = np.zeros((h, w), bool)
                    where[ys_[at], xs_[at]] = True
                    order = np.lexsort((xs_[at], ys_[at]))              # row-major, as where's pixels
                    layer_val[np.flatnonzero(at)[order]] = sample(layer_img[p].reshape(h, w, 3), q[order], where)
            inside = opening[ys_, xs_] == k + 1
            layer_val[inside] = before[ys_[inside], xs_[inside]]
            skin = before[ys_, xs_].copy()
            for j in np.flatnonzero(inside):
                y, x = ys_[j], xs_[j]
                nb = [(y + dy, x + dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
                nb = [(min(max(a, 0), h - 1), min(max(c, 0), w - 1)) for a, c in nb]
                vals = [before[a, c] for a, c in nb if opening[a, c] == 0]
                if vals:
                    skin[j] = np.mean(vals, axis=0)
            sh = share[ys_, xs_][:, None]
            out[ys_, xs_] = sh * layer_val + (1 - sh) * skin
    tm["warp"] = time.perf_counter() - t4
    tm["total"] = time.perf_counter() - t0
    return out, tm


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("subject")
    ap.add_argument("--points", default=None, help="points file (default: the mean of two face examples)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--interpolation", choices=("cubic", "linear"), default="cubic",
                    help="the warp's sampling, for both implementations (default cubic, synthesis' default)")
    args = ap.parse_args(argv)

    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.points import read_points
    from usdexpr.io.subject import read_subject

    subject = read_subject(args.subject)
    t = time.perf_counter()
    syn = Synthesizer(subject, interpolation=args.interpolation)
    setup = time.perf_counter() - t
    if args.points:
        pts = read_points(args.points)[0][:, :2]
    else:
        f = subject.face_examples()
        pts = 0.5 * (f[1].points + f[min(2, len(f) - 1)].points)
    fast, dense, cpu_fast, cpu_dense = [], [], [], []
    for _ in range(args.repeat):
        c0 = time.process_time()
        fast.append(syn.synthesize(pts).timings)
        c1 = time.process_time()
        img_d, td = dense_frame(subject, pts, syn)
        c2 = time.process_time()
        dense.append(td)
        cpu_fast.append(c1 - c0)
        cpu_dense.append(c2 - c1)
    img_f = syn.synthesize(pts).image
    keys = ["weights", "composite", "blend", "layers", "warp", "total"]
    med = {k: 1000 * np.median([t[k] for t in fast]) for k in keys}
    medd = {k: 1000 * np.median([t[k] for t in dense]) for k in keys}
    w, h = subject.size
    print(f"subject {args.subject}: {w}x{h}, {len(subject.examples)} examples "
          f"({len(subject.face_examples())} face, {len(subject.teeth_examples())} teeth), "
          f"{len(subject.layout.regions)} regions, {len(syn.flat)} face pixels; setup {setup * 1000:.0f} ms; "
          f"{syn.interpolation} warp")
    print(f"{'stage':<10} {'usdexpr ms':>11} {'dense ms':>10} {'ratio':>7}")
    for k in keys:
        print(f"{k:<10} {med[k]:>11.1f} {medd[k]:>10.1f} {medd[k] / max(med[k], 1e-9):>7.1f}")
    cf, cd = 1000 * np.median(cpu_fast), 1000 * np.median(cpu_dense)
    print(f"{'cpu total':<10} {cf:>11.1f} {cd:>10.1f} {cd / max(cf, 1e-9):>7.1f}   (process CPU time; wall times above)")
    try:
        import os
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    except OSError:
        pass
    print(f"max |usdexpr - dense| = {float(np.abs(img_f - img_d).max()):.2e} "
          f"(negligible-weight skipping and summation order); median of {args.repeat} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())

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

The dense implementation moves the neutral photo beyond the triangulation
with the face as synthesis does (``Synthesizer(surround=)``), from a
distance transform of the whole image.

The memory-traffic floor is the time the bytes a frame must touch take at
the machine's memory bandwidth, measured in the same run (a large array
copy): the face pixels of every example that keeps a weight in each region
(and of both regions in a blend), the layers' texels and visibility of the
examples with weight over the pixels the warp samples, the standard image
the warp reads, and the output written once.

``--sweep`` then times frames of the subject resampled to other sizes
(``--sizes``, OpenCV area/linear resampling of every image, nearest for the
region maps, points scaled) and of subsets of its examples
(``--counts``; counts above the subject's own take further subjects given
with ``--subjects``), and says which stage dominates each.

``--serial`` (with ``--baseline-tree``) runs each frame on one thread,
the worker threads' jobs inline and OpenCV single-threaded: its CPU time is
the work a frame does, which a machine shared with other processes distorts
far less than the threaded wall time.

With ``--baseline-tree DIR`` (another source tree with ``usdexpr/``, e.g.
``git archive HEAD usdexpr schemas | tar -x -C DIR``) only usdexpr's frame is
timed, in child processes that alternate between that tree and this one
(``--rounds`` times each, ``--repeat`` frames a round), and the script prints
the stage medians, per-frame wall and CPU time of both and their ratios, and
the largest difference between the two trees' frames (``--check DIR``: also
at every points file in DIR, with each method).

    python tools/bench_synthesis.py /tmp/s600/subject/subject.usda [--points P.json] [--repeat 7] \
        [--interpolation cubic|linear] [--sweep [--sizes 300x400,600x800,1200x1600] [--counts 5,10,20,40]]
    python tools/bench_synthesis.py SUBJECT --baseline-tree /tmp/base --rounds 4 --repeat 15 [--check S/heldout]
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
    if syn.surround > 0:
        dense_surround(out, cov, dst, syn, subject)
    tm["warp"] = time.perf_counter() - t4
    tm["total"] = time.perf_counter() - t0
    return out, tm


def dense_surround(out, cov, dst, syn, subject):
    """The surround of ``Synthesizer._follow_surround`` from a distance transform of the whole image (in place)."""
    from scipy import ndimage

    from usdexpr import tolerances
    from usdexpr.core.similarity import apply_similarity, similarity
    from usdexpr.core.warp import raster_triangles, sample_remap

    lay = subject.layout
    w, h = subject.size
    reach = syn.surround * float(np.ptp(dst[np.asarray(lay.outline)][:, 0]))
    dist, (ri, ci) = ndimage.distance_transform_edt(~cov, return_indices=True)
    sel = ~cov & (dist < reach)
    ys, xs = np.nonzero(sel)
    xy = np.stack([xs + 0.5, ys + 0.5], axis=1)
    q = np.stack([ci[sel] + 0.5, ri[sel] + 0.5], axis=1)          # the nearest warped pixel's centre
    tri, bary = raster_triangles(dst, syn.triangles, subject.size)
    tq = tri[ri[sel], ci[sel]]
    # the nearest pixel's place in the neutral photo, from the destination triangle's affine map in float64
    p = dst[syn.triangles[tq]]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    d = q - p[:, 0]
    l1 = (e2[:, 1] * d[:, 0] - e2[:, 0] * d[:, 1]) / det
    l2 = (-e1[:, 1] * d[:, 0] + e1[:, 0] * d[:, 1]) / det
    nv = syn.neutral_m[syn.triangles[tq]]
    qn = (1 - l1 - l2)[:, None] * nv[:, 0] + l1[:, None] * nv[:, 1] + l2[:, None] * nv[:, 2]
    shift = q - qn
    head = xy - apply_similarity(similarity(dst[syn.stable], syn.neutral_points[syn.stable]), xy)
    u = dist[sel] / reach
    slow = 1.0 - u * u * (3.0 - 2.0 * u)
    v = np.minimum(u * tolerances.SURROUND_EXPRESSION_RATIO, 1.0)
    fast = 1.0 - v * v * (3.0 - 2.0 * v)
    src = xy - slow[:, None] * head - fast[:, None] * (shift - head)
    src[:, 0] = w - np.abs(w - np.abs(src[:, 0]))
    src[:, 1] = h - np.abs(h - np.abs(src[:, 1]))
    out[sel] = sample_remap(subject.neutral_image, src, syn.interpolation == "cubic")


def bandwidth_gbs(mb=256, repeat=5):
    """Memory bandwidth in GB/s: bytes read plus written by the fastest of ``repeat`` copies of ``mb`` MB."""
    a = np.ones(mb * 2 ** 20 // 4, np.float32)
    b = np.empty_like(a)
    best = min(_timed(np.copyto, b, a) for _ in range(repeat))
    return 2 * a.nbytes / best / 1e9


def _timed(fn, *args):
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


def frame_bytes(syn, pts):
    """Bytes one frame must read and write at the least (see the module docstring), by stage."""
    from usdexpr.core.qp import kept_weights

    W, _ = syn.region_weight_matrix(pts)
    kept = [len(kept_weights(W[k])[0]) for k in range(len(syn.regions))]
    px = 12                                                  # float32 RGB
    comp = sum(kept[k] * (hi - lo) * px for k, lo, hi in syn.pure_slices)
    comp += sum((kept[a] + kept[b]) * (hi - lo) * px for a, b, lo, hi, _ in syn.blend_slices)
    needed = {}
    composite_layers = syn.composite_layers

    def spy(W, want=None):                                   # the layer pixels the warp samples this frame
        needed.update({} if want is None else want)
        return composite_layers(W, want)

    syn.composite_layers = spy
    try:
        res = syn.synthesize(pts)
    finally:
        del syn.composite_layers
    layers = sum(kept[k] * int(np.isin(flat, needed.get(piece, ())).sum()) * 16      # RGB + visibility
                 for k, piece, flat, *_ in syn.layers)
    w, h = syn.width, syn.height
    warp = int(res.covered.sum()) * px + w * h * px          # the standard image's face once, the output once
    return {"composite+blend": comp, "layers": layers, "warp": warp}


def bench(subject, pts, interpolation, repeat, dense=True):
    """Median stage timings (ms) of usdexpr's frame and the dense one, the CPU times and the largest difference."""
    from usdexpr.core.synthesis import Synthesizer

    t = time.perf_counter()
    syn = Synthesizer(subject, interpolation=interpolation)
    setup = time.perf_counter() - t
    fast, dense_t, cpu_fast, cpu_dense = [], [], [], []
    img_d = None
    for _ in range(repeat):
        c0 = time.process_time()
        fast.append(syn.synthesize(pts).timings)
        c1 = time.process_time()
        cpu_fast.append(c1 - c0)
        if dense:
            img_d, td = dense_frame(subject, pts, syn)
            cpu_dense.append(time.process_time() - c1)
            dense_t.append(td)
    img_f = syn.synthesize(pts).image
    keys = ["weights", "composite", "blend", "layers", "warp", "total"]
    med = {k: 1000 * np.median([t[k] for t in fast]) for k in keys}
    medd = {k: 1000 * np.median([t[k] for t in dense_t]) for k in keys} if dense else None
    return {"syn": syn, "setup": setup, "fast": med, "dense": medd, "cpu_fast": 1000 * np.median(cpu_fast),
            "cpu_dense": 1000 * np.median(cpu_dense) if dense else None,
            "maxdiff": float(np.abs(img_f - img_d).max()) if dense else None}


def frames_only(args):
    """Child of :func:`compare`: time ``--repeat`` frames of this tree's synthesis, write JSON and the image."""
    import json

    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.points import read_points
    from usdexpr.io.subject import read_subject

    subject = read_subject(args.subject)
    pts = read_points(args.points)[0][:, :2] if args.points else default_points(subject)
    if args.serial:
        serial_threads()
    t = time.perf_counter()
    syn = Synthesizer(subject, interpolation=args.interpolation)
    setup = time.perf_counter() - t
    for _ in range(3):                                       # warm-up: first allocations, thread pools
        syn.synthesize(pts)
    wall, cpu, stages = [], [], []
    for _ in range(args.repeat):
        t, c = time.perf_counter(), time.process_time()
        res = syn.synthesize(pts)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        stages.append(res.timings)
    np.save(args.child + ".npy", res.image)
    if args.check:                                           # the frames the trees' pixels are compared on
        from pathlib import Path

        for f in sorted(Path(args.check).glob("*.json")):
            p = read_points(str(f))[0][:, :2]
            for method in ("usdexpr", "global", "warp_only"):
                np.save(f"{args.child}.{f.stem}.{method}.npy", syn.synthesize(p, method=method).image)
    keys = ["weights", "composite", "blend", "layers", "warp"]
    out = {"setup_ms": 1e3 * setup, "wall_ms": [1e3 * v for v in wall], "cpu_ms": [1e3 * v for v in cpu],
           "stages_ms": {k: [1e3 * s[k] for s in stages] for k in keys}}
    with open(args.child, "w") as f:
        json.dump(out, f)
    return 0


def serial_threads():
    """Run every worker-thread job of synthesis inline, on the calling thread, and OpenCV on one thread.

    A frame's CPU time is then the work it does, without what waiting threads and a loaded machine add
    (``--serial``); whatever pool a tree's synthesis and warp modules keep is replaced.
    """
    from concurrent.futures import Future

    import cv2

    import usdexpr.core.synthesis as synthesis
    import usdexpr.core.warp as warp

    class Inline:
        def submit(self, fn, *args, **kwargs):
            f = Future()
            try:
                f.set_result(fn(*args, **kwargs))
            except BaseException as exc:                     # handed to whoever asks for the result
                f.set_exception(exc)
            return f

        def map(self, fn, *iterables):
            return [fn(*a) for a in zip(*iterables)]

    cv2.setNumThreads(1)
    for module, name in ((synthesis, "_worker"), (synthesis, "_compositor"), (warp, "_pool")):
        if hasattr(module, name):
            setattr(module, name, lambda *a: Inline())


def interleave(args):
    """Frames of this tree and of ``--baseline-tree`` alternately in one process (``--interleave``).

    The baseline tree's package is imported under another name (its modules import each other
    relatively), so both synthesizers run side by side on the same subject and points, frame after
    frame: a machine shared with other processes slows both alike. Prints the per-frame wall and CPU
    medians and minima of both, their ratios, and the largest difference between their frames.
    """
    import os
    from pathlib import Path

    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.points import read_points
    from usdexpr.io.subject import read_subject

    subject = read_subject(args.subject)
    pts = read_points(args.points)[0][:, :2] if args.points else default_points(subject)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _bench_common import import_baseline

    base_module, = import_baseline(args.baseline_tree, "core.synthesis")
    syns = {"baseline": base_module.Synthesizer(subject, interpolation=args.interpolation),
            "current": Synthesizer(subject, interpolation=args.interpolation)}
    images = {k: s.synthesize(pts).image for k, s in syns.items()}
    for _ in range(2):                                       # warm-up: first allocations, thread pools
        for s in syns.values():
            s.synthesize(pts)
    wall = {k: [] for k in syns}
    cpu = {k: [] for k in syns}
    for i in range(args.rounds * args.repeat):
        for k in (("baseline", "current") if i % 2 == 0 else ("current", "baseline")):
            t, c = time.perf_counter(), time.process_time()
            syns[k].synthesize(pts)
            wall[k].append(1e3 * (time.perf_counter() - t))
            cpu[k].append(1e3 * (time.process_time() - c))
    print(f"{args.rounds * args.repeat} frames of each tree, alternating in one process (ms)")
    print(f"{'':<12} {'baseline':>9} {'current':>9} {'ratio':>7}")
    for label, data, fn in (("frame", wall, np.median), ("frame min", wall, np.min), ("frame p95", wall,
                            lambda v: np.percentile(v, 95)), ("frame CPU", cpu, np.median), ("CPU min", cpu, np.min)):
        b, c = float(fn(data["baseline"])), float(fn(data["current"]))
        print(f"{label:<12} {b:>9.1f} {c:>9.1f} {b / max(c, 1e-9):>6.2f}x")
    try:
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    except OSError:
        pass
    print(f"max |current - baseline| = {float(np.abs(images['current'] - images['baseline']).max()):.2e}")
    return 0


def compare(args):
    """Time usdexpr's frame on ``--baseline-tree`` and on this tree, alternately, in child processes."""
    import os
    import tempfile
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _bench_common import alternate_runs

    def argv(kind, i, out):
        cmd = [args.subject, "--repeat", args.repeat, "--interpolation", args.interpolation, "--child", out]
        if args.points:
            cmd += ["--points", args.points]
        if args.check and i == 0:
            cmd += ["--check", args.check]
        if args.serial:
            cmd += ["--serial"]
        return cmd

    with tempfile.TemporaryDirectory() as tmp:
        runs = alternate_runs(Path(__file__).resolve(), args.baseline_tree, args.rounds, argv, tmp)
        diff = float(np.abs(np.load(str(Path(tmp) / "baseline0.json.npy"))
                            - np.load(str(Path(tmp) / "current0.json.npy"))).max())
        checked = sorted(Path(tmp).glob("baseline0.json.*.*.npy"))
        worst = {}
        for f in checked:
            method = f.name.split(".")[-2]
            d = float(np.abs(np.load(str(f)) - np.load(str(f).replace("baseline0", "current0"))).max())
            worst[method] = max(worst.get(method, 0.0), d)
    med = {}
    print(f"{args.rounds} rounds x {args.repeat} frames each, alternating trees (wall ms unless noted)")
    print(f"{'':<10} {'baseline':>9} {'current':>9} {'ratio':>7}")
    rows = ["weights", "composite", "blend", "layers", "warp"]
    for kind, rs in runs.items():
        med[kind] = {k: float(np.median(np.concatenate([r["stages_ms"][k] for r in rs]))) for k in rows}
        med[kind]["total"] = float(np.median(np.concatenate([r["wall_ms"] for r in rs])))
        med[kind]["p95"] = float(np.percentile(np.concatenate([r["wall_ms"] for r in rs]), 95))
        med[kind]["min"] = float(np.min(np.concatenate([r["wall_ms"] for r in rs])))
        med[kind]["cpu"] = float(np.median(np.concatenate([r["cpu_ms"] for r in rs])))
        med[kind]["cpu_min"] = float(np.min(np.concatenate([r["cpu_ms"] for r in rs])))
        med[kind]["setup"] = float(np.median([r["setup_ms"] for r in rs]))
    # the minima: what a frame takes when the other processes on the machine leave it alone
    for k, label in [(k, k) for k in rows] + [("total", "frame"), ("p95", "frame p95"), ("min", "frame min"),
                                               ("cpu", "frame CPU"), ("cpu_min", "CPU min"), ("setup", "setup")]:
        b, c = med["baseline"][k], med["current"][k]
        print(f"{label:<10} {b:>9.1f} {c:>9.1f} {b / max(c, 1e-9):>6.2f}x")
    try:
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    except OSError:
        pass
    print(f"max |current - baseline| = {diff:.2e}")
    if worst:
        print(f"on the {len(checked) // 3} frames of {args.check}: max |current - baseline| "
              + ", ".join(f"{m} {v:.2e}" for m, v in worst.items()))
    return med


def resampled(subject, size):
    """``subject`` resampled to ``size`` (width, height): images area/linear, region maps nearest, points scaled."""
    import copy
    import dataclasses

    import cv2

    w0, h0 = subject.size
    w, h = size
    sx, sy = w / w0, h / h0
    scale = np.array([sx, sy])
    interp = cv2.INTER_AREA if w < w0 else cv2.INTER_LINEAR

    def img(a):
        return None if a is None else np.ascontiguousarray(cv2.resize(np.asarray(a, np.float32), (w, h),
                                                                       interpolation=interp))

    def lab(a):
        return cv2.resize(np.asarray(a), (w, h), interpolation=cv2.INTER_NEAREST)

    exs = []
    for e in subject.examples:
        e2 = copy.copy(e)
        e2.points = np.asarray(e.points, np.float64) * scale
        e2.texture = img(e.texture)
        if e.layer_texture is not None:
            e2.layer_texture = np.stack([img(p) for p in e.layer_texture])
        exs.append(e2)
    return dataclasses.replace(
        subject, size=(w, h), standard=np.asarray(subject.standard) * scale, neutral_image=img(subject.neutral_image),
        examples=exs, mask=lab(subject.mask), blend_weight=img(subject.blend_weight), blend_a=lab(subject.blend_a),
        blend_b=lab(subject.blend_b), training_neutral=np.asarray(subject.training_neutral) * scale)


def subset(subject, count):
    """``subject`` with its first ``count`` examples (the neutral and, where there are any, 5 teeth examples kept)."""
    import dataclasses

    face = [e for e in subject.face_examples() if e.name != subject.neutral]
    teeth = subject.teeth_examples()
    nt = min(len(teeth), max(0, min(5, count // 4)))
    keep = [subject.example(subject.neutral)] + face[:count - 1 - nt] + teeth[:nt]
    return dataclasses.replace(subject, examples=keep)


def default_points(subject):
    f = subject.face_examples()
    return 0.5 * (f[1].points + f[min(2, len(f) - 1)].points)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("subject")
    ap.add_argument("--points", default=None, help="points file (default: the mean of two face examples)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--interpolation", choices=("cubic", "linear"), default="cubic",
                    help="the warp's sampling, for both implementations (default cubic, synthesis' default)")
    ap.add_argument("--sweep", action="store_true", help="also time other sizes and example counts")
    ap.add_argument("--sizes", default="300x400,600x800,1200x1600")
    ap.add_argument("--counts", default="5,10,20,40")
    ap.add_argument("--subjects", nargs="*", default=[],
                    help="further subjects (same size) for example counts beyond the first subject's")
    ap.add_argument("--baseline-tree", help="time usdexpr's frame on this source tree and on this one, alternately")
    ap.add_argument("--rounds", type=int, default=3, help="with --baseline-tree: child runs of each (default 3)")
    ap.add_argument("--check", metavar="DIR",
                    help="with --baseline-tree: also compare both trees' frames (all three methods) at every "
                         "points file DIR/*.json (e.g. the sample's heldout/)")
    ap.add_argument("--serial", action="store_true",
                    help="with --baseline-tree: run every frame on one thread (worker jobs inline, OpenCV on one "
                         "thread): its CPU time is the frame's work, less sensitive to a loaded machine")
    ap.add_argument("--interleave", action="store_true",
                    help="with --baseline-tree: alternate the two trees' frames in one process (--rounds x "
                         "--repeat frames each) instead of alternating child processes")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return frames_only(args)
    if args.baseline_tree and args.interleave:
        if args.serial:
            serial_threads()
        return interleave(args)
    if args.baseline_tree:
        compare(args)
        return 0

    from usdexpr.io.points import read_points
    from usdexpr.io.subject import read_subject

    subject = read_subject(args.subject)
    pts = read_points(args.points)[0][:, :2] if args.points else default_points(subject)
    r = bench(subject, pts, args.interpolation, args.repeat)
    syn, med, medd = r["syn"], r["fast"], r["dense"]
    keys = list(med)
    w, h = subject.size
    print(f"subject {args.subject}: {w}x{h}, {len(subject.examples)} examples "
          f"({len(subject.face_examples())} face, {len(subject.teeth_examples())} teeth), "
          f"{len(subject.layout.regions)} regions, {len(syn.flat)} face pixels; setup {r['setup'] * 1000:.0f} ms; "
          f"{syn.interpolation} warp")
    print(f"{'stage':<10} {'usdexpr ms':>11} {'dense ms':>10} {'ratio':>7}")
    for k in keys:
        print(f"{k:<10} {med[k]:>11.1f} {medd[k]:>10.1f} {medd[k] / max(med[k], 1e-9):>7.1f}")
    cf, cd = r["cpu_fast"], r["cpu_dense"]
    print(f"{'cpu total':<10} {cf:>11.1f} {cd:>10.1f} {cd / max(cf, 1e-9):>7.1f}   (process CPU time; wall times above)")
    gbs = bandwidth_gbs()
    nbytes = frame_bytes(syn, pts)
    floor = sum(nbytes.values()) / gbs / 1e6
    print(f"memory-traffic floor {floor:.2f} ms ({sum(nbytes.values()) / 1e6:.1f} MB at {gbs:.1f} GB/s: "
          + ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in nbytes.items())
          + f"); usdexpr's frame is {med['total'] / floor:.1f}x the floor")
    try:
        import os
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    except OSError:
        pass
    print(f"max |usdexpr - dense| = {r['maxdiff']:.2e} "
          f"(negligible-weight skipping and summation order); median of {args.repeat} runs")
    if args.sweep:
        sweep(subject, args)
    return 0


def sweep(subject, args):
    """Print ms a frame (and the dominant stage) against image size and against example count."""
    from usdexpr.io.subject import read_subject

    print(f"\n{'sweep':<22} {'total':>7} {'weights':>8} {'compos.':>8} {'blend':>7} {'layers':>7} {'warp':>7} "
          f"{'floor':>6}  dominant")
    gbs = bandwidth_gbs()
    rows = []
    for spec in args.sizes.split(","):
        w, h = (int(v) for v in spec.lower().split("x"))
        sub = subject if (w, h) == tuple(subject.size) else resampled(subject, (w, h))
        rows.append((f"{w}x{h}, {len(sub.examples)} ex", sub))
    pool = [subject] + [read_subject(p) for p in args.subjects]
    for n in (int(v) for v in args.counts.split(",")):
        src = next((s for s in pool if len(s.examples) >= n), None)
        if src is None:
            print(f"{n} examples: no subject with as many (give one with --subjects)")
            continue
        sub = src if len(src.examples) == n else subset(src, n)
        rows.append((f"{sub.size[0]}x{sub.size[1]}, {len(sub.examples)} ex", sub))
    for name, sub in rows:
        pts = default_points(sub)
        r = bench(sub, pts, args.interpolation, max(3, args.repeat // 2), dense=False)
        m = r["fast"]
        floor = sum(frame_bytes(r["syn"], pts).values()) / gbs / 1e6
        stages = {k: v for k, v in m.items() if k != "total"}
        top = max(stages, key=stages.get)
        print(f"{name:<22} {m['total']:>7.1f} {m['weights']:>8.1f} {m['composite']:>8.1f} {m['blend']:>7.1f} "
              f"{m['layers']:>7.1f} {m['warp']:>7.1f} {floor:>6.2f}  {top} ({100 * stages[top] / m['total']:.0f}%)")


if __name__ == "__main__":
    sys.exit(main())

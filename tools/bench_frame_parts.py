"""Time the parts of one synthesized frame on this tree and on another, alternating in one process.

The baseline tree's package is imported under another name (its core modules import each other
relatively), both synthesizers are made from the same subject, and each part is called on both
alternately (``--calls`` times each, OpenCV on one thread): the thread CPU medians and what the
current tree saves. Parts: the destination raster, the remap's maps, the composite, the composite
pasted into the standard image, the surround, the openings' contour pixels and the remap footprint.

    python tools/bench_frame_parts.py /tmp/t23a/subject/subject.usda --baseline-tree /tmp/base [--calls 25]
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("subject")
    ap.add_argument("--baseline-tree", required=True, help="a source tree with usdexpr/ (e.g. git archive HEAD)")
    ap.add_argument("--calls", type=int, default=25)
    args = ap.parse_args(argv)

    import cv2

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _bench_common import import_baseline
    from bench_synthesis import default_points

    import usdexpr.core.synthesis as S1
    import usdexpr.core.warp as W1
    from usdexpr.core.layers import layer_map
    from usdexpr.io.subject import read_subject

    S0, W0 = import_baseline(args.baseline_tree, "core.synthesis", "core.warp")
    cv2.setNumThreads(1)
    s = read_subject(args.subject)
    syn0, syn1 = S0.Synthesizer(s), S1.Synthesizer(s)
    pts = default_points(s)
    w, h = syn1.width, syn1.height
    dst = syn1.layout.with_margin(pts)
    wp0, wp1 = W0.Warp(dst, syn1.triangles, (w, h)), W1.Warp(dst, syn1.triangles, (w, h))
    t0, t1 = wp0._map_table(syn1.std_m), wp1._map_table(syn1.std_m)
    W, _ = syn1.region_weight_matrix(pts)
    centre = np.zeros(w * h, np.int16)
    for k, tri_in in syn1._layer_tris:
        centre[wp1.pixels(tri_in)] = k + 1

    def piece_map(k, p):
        return layer_map(syn1.regions[k], dst, syn1.std_m, p, syn1.std_m)

    xy = np.random.default_rng(0).random((20000, 2)) * (w / 4, h / 8) + (w / 3, h / 2)
    buf = syn1.base.copy()
    parts = [
        ("raster", lambda: W0.raster_ids(dst, syn1.triangles, w, h), lambda: W1.raster_ids(dst, syn1.triangles, w, h)),
        ("maps", lambda: wp0._maps_rows(t0, 0, h), lambda: wp1._maps_rows(t1, 0, h)),
        ("composite", lambda: syn0.composite(W), lambda: syn1.composite(W)),
        ("composite + standard image", lambda: syn0.standard_image(syn0.composite(W)[0]),
         lambda: syn1.standard_image(syn1.composite(W)[0], out=buf)),
        ("surround", lambda: syn0._surround(wp0, dst), lambda: syn1._surround(wp1, dst)),
        ("opening edges", lambda: syn0._opening_edges(dst, centre, piece_map),
         lambda: syn1._opening_edges(dst, centre, piece_map)),
        ("remap footprint", lambda: W0.remap_footprint(xy, w, h), lambda: W1.remap_footprint(xy, w, h)),
    ]
    print(f"thread CPU ms, median of {args.calls} calls each, alternating")
    print(f"{'part':<28} {'baseline':>9} {'current':>9} {'saved':>7}")
    for name, f0, f1 in parts:
        a, b = [], []
        for i in range(args.calls):
            for f, out in ((f0, a), (f1, b)) if i % 2 else ((f1, b), (f0, a)):
                t = time.thread_time()
                f()
                out.append(time.thread_time() - t)
        ma, mb = 1e3 * np.median(a), 1e3 * np.median(b)
        print(f"{name:<28} {ma:>9.2f} {mb:>9.2f} {ma - mb:>7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

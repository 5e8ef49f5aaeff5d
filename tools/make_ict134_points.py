#!/usr/bin/env python
"""Choose the 134 feature points of the ``ict134`` layout on the ICT-FaceKit mesh.

The first 68 are ICT-FaceKit's own Multi-PIE/iBUG landmarks. The other 66
are the front-facing face vertices nearest (in the frontal x-y projection) to
target positions given below in centimetres, plus teeth points on the teeth
mesh. Writes ``usdexpr/layouts/ict134_points.json`` (names and vertex ids),
which ``tools/make_layouts.py`` turns into the full layout.

    python tools/make_ict134_points.py [--model ../shared/data/ict-facekit/ict_facekit.npz]
"""

import argparse
import json
from pathlib import Path

import numpy as np

from usdexpr.core.mesh_synthesis import triangulate, vertex_normals

ROOT = Path(__file__).resolve().parent.parent

IBUG_NAMES = (
    [f"jaw_{i:02d}" for i in range(17)]
    + [f"brow_r_{i}" for i in range(5)] + [f"brow_l_{i}" for i in range(5)]
    + [f"nose_bridge_{i}" for i in range(4)] + [f"nose_base_{i}" for i in range(5)]
    + [f"eye_r_{i}" for i in range(6)] + [f"eye_l_{i}" for i in range(6)]
    + [f"lip_outer_{i:02d}" for i in range(12)] + [f"lip_inner_{i}" for i in range(8)]
)

# name: (x, y) in cm on the neutral, x to the subject's left (image right), y up.
SKIN_TARGETS = {}


def _sym(name, x, y):
    SKIN_TARGETS[f"{name}_r"] = (-x, y)
    SKIN_TARGETS[f"{name}_l"] = (x, y)


SKIN_TARGETS["hairline_c"] = (0.0, 11.6)
_sym("hairline_1", 3.2, 11.2)
_sym("hairline_2", 6.0, 10.0)
SKIN_TARGETS["forehead_c"] = (0.0, 9.0)
_sym("forehead_1", 2.6, 8.9)
_sym("forehead_2", 5.2, 8.4)
SKIN_TARGETS["glabella"] = (0.0, 6.2)
_sym("procerus", 1.1, 5.6)
_sym("temple", 7.6, 6.4)
_sym("crowsfeet_1", 6.2, 3.8)
_sym("crowsfeet_2", 6.0, 2.4)
_sym("undereye_1", 4.6, 1.9)
_sym("undereye_2", 3.0, 2.1)
_sym("cheek_1", 5.6, 0.2)
_sym("cheek_2", 6.6, -2.4)
_sym("cheek_3", 4.6, -1.2)
_sym("nasolabial_1", 2.3, -0.4)
_sym("nasolabial_2", 2.9, -1.6)
_sym("nasolabial_3", 3.4, -2.8)
_sym("nasolabial_4", 3.7, -4.1)
_sym("nose_side", 1.7, 1.8)
_sym("nose_bridge_side", 1.3, 3.9)
SKIN_TARGETS["chin_c"] = (0.0, -6.3)
_sym("chin", 1.9, -6.0)
SKIN_TARGETS["mentolabial_c"] = (0.0, -5.0)
_sym("mentolabial", 1.5, -5.1)
_sym("jaw_cheek", 5.4, -5.0)
_sym("philtrum", 0.55, -2.25)

# Teeth: (x, y-role) picked on the teeth mesh: incisal edges and gum lines.
TEETH_X = {"c": 0.0, "1": 0.9, "2": 1.8}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(ROOT.parent / "shared/data/ict-facekit/ict_facekit.npz"))
    ap.add_argument("--out", default=str(ROOT / "usdexpr/layouts/ict134_points.json"))
    args = ap.parse_args()
    d = np.load(args.model)
    v = d["neutral"].astype(np.float64)
    normals = vertex_normals(v, triangulate(d["face_vertex_counts"], d["face_vertex_indices"]))
    names = list(d["expression_names"])
    points = [{"name": n, "vertex": int(i)} for n, i in zip(IBUG_NAMES, d["landmarks68"])]
    used = {p["vertex"] for p in points}

    face = np.arange(9409)
    front = face[normals[face, 2] > 0.25]
    for name, (x, y) in SKIN_TARGETS.items():
        dist = np.hypot(v[front, 0] - x, v[front, 1] - y)
        for i in front[np.argsort(dist)]:
            if int(i) not in used:
                break
        used.add(int(i))
        points.append({"name": name, "vertex": int(i)})

    teeth = np.arange(17039, 21451)
    jaw = d["expression_deltas"][names.index("jawOpen")]
    lower = teeth[np.linalg.norm(jaw[teeth], axis=1) > 1e-3]
    upper = teeth[np.linalg.norm(jaw[teeth], axis=1) <= 1e-3]
    for part, ids, edge in (("upper", upper, np.argmin), ("lower", lower, np.argmax)):
        front_ids = ids[v[ids, 2] > v[ids, 2].max() - 1.2]
        for key, x in TEETH_X.items():
            for side in ((0.0,) if key == "c" else (-x, x)):
                near = front_ids[np.abs(v[front_ids, 0] - side) < 0.25]
                i = near[edge(v[near, 1])]  # incisal edge: lowest upper / highest lower
                label = "c" if key == "c" else f"{key}_{'r' if side < 0 else 'l'}"
                points.append({"name": f"teeth_{part}_{label}", "vertex": int(i)})
    # gum line of the upper and lower canine region and the tongue tip
    gums = np.arange(14062, 17039)
    gfront = gums[v[gums, 2] > v[gums, 2].max() - 1.5]
    for part, sign in (("upper", 1), ("lower", -1)):
        for side in (-1.4, 1.4):
            near = gfront[np.abs(v[gfront, 0] - side) < 0.35]
            sel = near[(v[near, 1] > -3.4) if sign > 0 else (v[near, 1] < -3.4)]
            i = sel[np.argmax(v[sel, 2])]
            points.append({"name": f"gum_{part}_{'r' if side < 0 else 'l'}", "vertex": int(i)})
    # tongue tip: the front-most point of the gums/tongue mesh near the midline, below the upper gum
    mid = gums[(np.abs(v[gums, 0]) < 0.3) & (v[gums, 1] < -3.6) & (v[gums, 1] > -5.0)]
    points.append({"name": "tongue_tip", "vertex": int(mid[np.argmax(v[mid, 2])])})
    assert len(points) == 134, len(points)
    assert len({p["vertex"] for p in points}) == 134
    Path(args.out).write_text(json.dumps({"layout": "ict134", "points": points}, indent=1) + "\n")
    print(f"wrote {args.out}: {len(points)} points")


if __name__ == "__main__":
    main()

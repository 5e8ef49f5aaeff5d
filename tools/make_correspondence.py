#!/usr/bin/env python
"""Derive the ``mediapipe478`` -> ``ict134`` correspondence and store it in ``usdexpr/layouts/ict134.json``.

A MediaPipe Face Mesh track (478 points, ``refine_landmarks``) drives an
ict134 subject through ``layout.correspondences["mediapipe478"]["indices"]``:
row ``j`` of a mediapipe478 file is ict134 point ``indices[j]`` (-1 where
it has no counterpart; :func:`usdexpr.io.trackers.to_layout`). It is derived
from the two face models:

1. The 68 iBUG/Multi-PIE landmarks, ict134's points 0-67, have a known
   MediaPipe vertex each (:data:`IBUG68_FROM_MEDIAPIPE`, the mapping in
   common use with MediaPipe Face Mesh).
2. The ICT-FaceKit neutral's ict134 points (3D, cm) are aligned to MediaPipe's
   canonical face (``usdexpr/layouts/canonical_face_model.obj``, cm) by the
   least-squares 3D similarity (Umeyama) of the 51 interior landmarks
   (17-67: brows, nose, eyes, lips; the jaw line is a silhouette, not a
   fixed surface point).
3. Every other ict134 skin point takes the nearest canonical vertex not yet
   taken, if it is within ``--max-cm`` (after the alignment); the nearest
   ict134 point wins a vertex two of them want. The 15 teeth, gum and tongue
   points and the 10 iris points have no counterpart (MediaPipe tracks no
   teeth; ict134 no irises): the subject infers them from the tracked ones.

    python tools/make_correspondence.py [--model ../shared/data/ict-facekit/ict_facekit.npz] [--check]

writes the ``mediapipe478`` entry of ``usdexpr/layouts/ict134.json``'s
``correspondences`` (everything else of the file kept) and prints each
mapped point's distance; ``--check`` only compares with the stored entry
(exit 1 when it differs). ``tools/make_layouts.py`` calls
:func:`mediapipe478_correspondence` when it regenerates ict134.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
LAYOUT_DIR = ROOT / "usdexpr" / "layouts"
DEFAULT_MODEL = ROOT.parent / "shared" / "data" / "ict-facekit" / "ict_facekit.npz"
SAMPLE_MODEL = ROOT / "samples" / "ict_sample_model.npz"

#: MediaPipe Face Mesh vertex of each iBUG 68 landmark (jaw 0-16, brows 17-26, nose 27-35, eyes 36-47,
#: outer lip 48-59, inner lip 60-67).
IBUG68_FROM_MEDIAPIPE = [
    127, 234, 93, 132, 58, 136, 150, 176, 152, 400, 379, 365, 288, 361, 323, 454, 356,
    70, 63, 105, 66, 107, 336, 296, 334, 293, 300,
    168, 197, 5, 4, 75, 97, 2, 326, 305,
    33, 160, 158, 133, 153, 144, 362, 385, 387, 263, 373, 380,
    61, 39, 37, 0, 267, 269, 291, 405, 314, 17, 84, 181,
    78, 82, 13, 312, 308, 317, 14, 87,
]

#: Points of MediaPipe's refine_landmarks output (468 mesh vertices + 10 iris points).
MEDIAPIPE_N = 478

#: Default largest distance (cm, after the alignment) of a nearest-vertex match.
MAX_CM = 1.2


def read_obj_vertices(path):
    """The ``v`` lines of an OBJ file, ``(V, 3) float64``."""
    return np.array([[float(x) for x in line.split()[1:4]]
                     for line in Path(path).read_text().splitlines() if line.startswith("v ")])


def umeyama(src, dst):
    """Least-squares similarity ``dst ~ s R src + t`` of 3D point sets: ``(s, R (3, 3), t (3,))``."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a ** 2).sum(axis=1).mean())
    return s, R, mu_d - s * R @ mu_s


def mediapipe478_correspondence(model_path=None, max_cm=MAX_CM, details=False):
    """The ``mediapipe478`` entry of ict134's correspondences (see the module docstring).

    Parameters
    ----------
    model_path : str or Path or None
        An ICT-FaceKit ``.npz`` with ``neutral`` (default: the shared model,
        else the repository's sample model).
    max_cm : float
        Largest distance of a nearest-vertex match.
    details : bool
        Also return, per ict134 point, its MediaPipe vertex (-1 none) and the
        distance (cm) after the alignment.

    Returns
    -------
    dict
        ``{"indices": [478 x int]}``, -1 where a MediaPipe point has no counterpart.
    (134,) int64, (134,) float64
        With ``details``.
    """
    if model_path is None:
        model_path = DEFAULT_MODEL if DEFAULT_MODEL.is_file() else SAMPLE_MODEL
    spec = json.loads((LAYOUT_DIR / "ict134_points.json").read_text())
    names = [p["name"] for p in spec["points"]]
    vid = np.array([p["vertex"] for p in spec["points"]])
    ict = np.load(model_path)["neutral"].astype(np.float64)[vid]
    canon = read_obj_vertices(LAYOUT_DIR / "canonical_face_model.obj")
    ib = np.array(IBUG68_FROM_MEDIAPIPE)
    s, R, t = umeyama(ict[17:68], canon[ib[17:68]])
    aligned = s * ict @ R.T + t
    n = len(names)
    match = np.full(n, -1, dtype=np.int64)
    match[:68] = ib
    dist = np.full(n, np.nan)
    dist[:68] = np.linalg.norm(aligned[:68] - canon[ib], axis=1)
    skip = {i for i, nm in enumerate(names) if nm.startswith(("teeth_", "gum_", "tongue"))}
    taken = set(ib.tolist())
    rest = [i for i in range(68, n) if i not in skip]
    d = np.linalg.norm(aligned[rest, None, :] - canon[None, :, :], axis=2)      # (r, V)
    # nearest first, so the nearest ict134 point wins a vertex two want
    for k in np.argsort(d.min(axis=1), kind="stable"):
        i = rest[k]
        for v in np.argsort(d[k], kind="stable"):
            if d[k, v] > max_cm:
                break
            if int(v) not in taken:
                match[i], dist[i] = int(v), float(d[k, v])
                taken.add(int(v))
                break
    indices = [-1] * MEDIAPIPE_N
    for i, v in enumerate(match):
        if v >= 0:
            indices[int(v)] = int(i)
    entry = {"indices": indices}
    return (entry, match, dist) if details else entry


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="ICT-FaceKit .npz (default: the shared model, else the sample's)")
    ap.add_argument("--max-cm", type=float, default=MAX_CM, help="largest nearest-vertex distance (cm)")
    ap.add_argument("--check", action="store_true", help="only compare with the stored entry")
    args = ap.parse_args()
    entry, match, dist = mediapipe478_correspondence(args.model, args.max_cm, details=True)
    path = LAYOUT_DIR / "ict134.json"
    layout = json.loads(path.read_text())
    names = layout["point_names"]
    for i, (v, e) in enumerate(zip(match, dist)):
        print(f"{i:3d} {names[i]:22s} {'-' if v < 0 else int(v):>4} {'' if v < 0 else f'{e:.2f} cm'}")
    mapped = int((match >= 0).sum())
    print(f"{mapped} of {len(names)} ict134 points mapped; iBUG mean {np.nanmean(dist[:68]):.2f} cm, "
          f"others mean {np.nanmean(dist[68:]):.2f} cm, max {np.nanmax(dist[68:]):.2f} cm", file=sys.stderr)
    if args.check:
        same = layout.get("correspondences", {}).get("mediapipe478") == entry
        print("stored entry " + ("matches" if same else "differs"), file=sys.stderr)
        return 0 if same else 1
    layout.setdefault("correspondences", {})["mediapipe478"] = entry
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(layout, separators=(",", ":")) + "\n")
    tmp.replace(path)
    print(f"wrote the mediapipe478 correspondence into {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

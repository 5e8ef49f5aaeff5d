"""Generic 3D face models for head pose estimation (paper sec. 12.1, Fig. 5), read from the shipped files.

The generic model stands in for the performer's neutral head: the 3D
position (cm, +y up, +z out of the face) of every point of a layout.

- Layouts on the ICT-FaceKit mesh (``vertex_ids`` set, e.g. ``ict134``): the
  ICT neutral's vertices, from the compact model shipped in ``samples/``.
- ``ibug68``: the ICT neutral's 68 landmark vertices.
- ``mediapipe478``: MediaPipe's canonical face mesh (468 vertices, cm); the
  10 iris points have no generic position (NaN).
"""

from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError, LayoutError

__all__ = ["ICT_MODEL_FILE", "MEDIAPIPE_OBJ", "generic_model_points", "mediapipe_obj"]

#: The compact ICT-FaceKit model shipped in ``samples/`` (the file ``usdexpr.sample.model`` loads).
ICT_MODEL_FILE = Path(__file__).resolve().parents[2] / "samples" / "ict_sample_model.npz"

#: MediaPipe's canonical face (Apache-2.0, see layouts/NOTICE.txt), shipped with the layouts.
MEDIAPIPE_OBJ = Path(__file__).resolve().parents[1] / "layouts" / "canonical_face_model.obj"


def mediapipe_obj():
    """:data:`MEDIAPIPE_OBJ` when the file is there, else None."""
    return MEDIAPIPE_OBJ if MEDIAPIPE_OBJ.is_file() else None


def _read_obj_vertices(path):
    rows = [ln.split()[1:4] for ln in Path(path).read_text().splitlines() if ln.startswith("v ")]
    return np.array(rows, dtype=np.float64)


@lru_cache(maxsize=1)
def _ict_neutral():
    """The ICT neutral's vertices (V, 3) float32 and its 68 landmark vertex ids (68,) int64 (read-only)."""
    path = ICT_MODEL_FILE
    if not path.is_file():
        raise InputError(f"{path}: the sample face model is missing; regenerate it with "
                         "python tools/make_sample_model.py (needs ../shared/data/ict-facekit)")
    with np.load(path) as d:
        neutral = d["neutral"].astype(np.float32)
        landmarks = d["landmarks68"].astype(np.int64)
    neutral.flags.writeable = False
    landmarks.flags.writeable = False
    return neutral, landmarks


def generic_model_points(layout):
    """The generic face model's 3D position of every point of ``layout``.

    Parameters
    ----------
    layout : Layout

    Returns
    -------
    (n, 3) float64
        cm in the ICT frame (+y up, +z out of the face); NaN where the model has no such point.
    """
    n = layout.n
    if layout.vertex_ids is not None:
        neutral, _ = _ict_neutral()
        return np.asarray(neutral, dtype=np.float64)[np.asarray(layout.vertex_ids, dtype=np.int64)]
    if layout.name == "ibug68" or n == 68:
        neutral, landmarks = _ict_neutral()
        return np.asarray(neutral, dtype=np.float64)[landmarks]
    if layout.name.startswith("mediapipe"):
        obj = mediapipe_obj()
        if obj is None:
            raise LayoutError(f"layout {layout.name!r}: MediaPipe's canonical_face_model.obj (the generic model "
                              "for head pose) was not found in usdexpr/layouts/ or samples/")
        v = _read_obj_vertices(obj)
        out = np.full((n, 3), np.nan)
        out[: min(n, len(v))] = v[: min(n, len(v))]
        return out
    raise LayoutError(f"layout {layout.name!r} has no generic 3D face model for head pose; valid: layouts with "
                      "ICT vertex ids (ict134), ibug68, mediapipe478")

"""The compact ICT-FaceKit derivative shipped in ``samples/`` (see tools/make_sample_model.py).

Units are centimetres, +y up, +z out of the face; vertex ids are the ICT ids.
"""

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError

#: The shipped model file, relative to the repository root.
MODEL_FILE = Path(__file__).resolve().parents[2] / "samples" / "ict_sample_model.npz"

#: Vertices of ICT parts, [start, stop) (ICT-FaceKit README).
PARTS = {
    "face": (0, 9409),
    "head": (9409, 11248),
    "mouth_socket": (11248, 13294),
    "eye_sockets": (13294, 14062),
    "gums_tongue": (14062, 17039),
    "teeth": (17039, 21451),
    "eyeball_l": (21451, 23021),
    "eyeball_r": (23021, 24591),
    "iris_l": (22221, 23021),
    "iris_r": (23791, 24591),
    "lashes": (25351, 26719),
}
#: The vertices written to USD meshes: ICT ids 0 .. 24590 (everything up to the eyeballs).
USD_VERTEX_COUNT = 24591


@dataclass
class FaceModel:
    """The linear face model: neutral + identity + expression offsets.

    Attributes
    ----------
    neutral : (V, 3) float32
    uv : (U, 2) float32
    counts : (P,) int64          vertices per polygon
    indices : (sum counts,) int64 vertex id per polygon corner
    uv_indices : (sum counts,) int64
    material : (P,) int64        index into ``materials``
    materials : list of str
    expression_names : list of str
    expressions : (55, V, 3) float32
    identity : (K, V, 3) float32
    landmarks68 : (68,) int64
    """

    neutral: np.ndarray
    uv: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    uv_indices: np.ndarray
    material: np.ndarray
    materials: list
    expression_names: list
    expressions: np.ndarray
    identity: np.ndarray
    landmarks68: np.ndarray

    @property
    def n_identity(self):
        return self.identity.shape[0]

    def identity_neutral(self, coeffs):
        """Neutral head of an identity. ``coeffs`` : (K,) float -> (V, 3) float32."""
        coeffs = np.asarray(coeffs, dtype=np.float32)
        return self.neutral + np.tensordot(coeffs, self.identity[: len(coeffs)], 1)

    def shape(self, base, weights):
        """``base`` (V, 3) plus the blendshape combination ``weights`` (55,) -> (V, 3) float32."""
        w = np.asarray(weights, dtype=np.float32)
        nz = np.flatnonzero(w)
        if len(nz) == 0:
            return base.copy()
        return base + np.tensordot(w[nz], self.expressions[nz], 1)

    def polygons_of(self, material_names):
        """Polygon ids whose material is one of ``material_names``. -> (p,) int64."""
        ids = [self.materials.index(m) for m in material_names]
        return np.flatnonzero(np.isin(self.material, ids))


@lru_cache(maxsize=2)
def load_model(path=None):
    """Load the shipped sample model (cached). Returns :class:`FaceModel`."""
    path = Path(path) if path is not None else MODEL_FILE
    if not path.is_file():
        raise InputError(f"{path}: the sample face model is missing; regenerate it with "
                         "python tools/make_sample_model.py (needs ../shared/data/ict-facekit)")
    d = np.load(path)
    neutral = d["neutral"].astype(np.float32)
    n_v = neutral.shape[0]
    counts = d["expression_counts"].astype(np.int64)
    ids = np.cumsum(d["expression_ids_diff"].astype(np.int64))
    vals = d["expression_values"].astype(np.float32)
    expressions = np.zeros((len(counts), n_v, 3), dtype=np.float32)
    start = 0
    for k, c in enumerate(counts):
        seg = slice(start, start + c)
        # ids were delta-encoded per shape; undo the running sum of the previous shapes.
        base = ids[start - 1] if start > 0 else 0
        expressions[k, ids[seg] - base] = vals[seg]
        start += c
    return FaceModel(
        neutral=neutral,
        uv=d["uv"].astype(np.float32),
        counts=d["face_vertex_counts"].astype(np.int64),
        indices=d["face_vertex_indices"].astype(np.int64),
        uv_indices=d["face_uv_indices"].astype(np.int64),
        material=d["face_material"].astype(np.int64),
        materials=[str(m) for m in d["materials"]],
        expression_names=[str(n) for n in d["expression_names"]],
        expressions=expressions,
        identity=d["identity_deltas"].astype(np.float32),
        landmarks68=d["landmarks68"].astype(np.int64),
    )

"""Write one expression's head as a USD ``Mesh`` at ``/Face`` with the ICT vertex numbering."""

import numpy as np

from ..io.stages import export_layer, set_stage_units
from .model import USD_VERTEX_COUNT


class MeshTopology:
    """Polygons of the model whose vertices are all below :data:`USD_VERTEX_COUNT` (face .. eyeballs)."""

    def __init__(self, model):
        offsets = np.concatenate([[0], np.cumsum(model.counts)])
        corner_poly = np.repeat(np.arange(len(model.counts)), model.counts)
        bad = np.zeros(len(model.counts), dtype=bool)
        bad[corner_poly[model.indices >= USD_VERTEX_COUNT]] = True
        keep = np.flatnonzero(~bad)
        self.counts = model.counts[keep].astype(np.int32)
        sel = np.concatenate([np.arange(offsets[p], offsets[p + 1]) for p in keep])
        self.indices = model.indices[sel].astype(np.int32)


def write_mesh(path, positions, topology):
    """Write ``positions`` (V, 3) cm (the first :data:`USD_VERTEX_COUNT` are used) as ``/Face``."""
    from pxr import Gf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateInMemory()
    set_stage_units(stage)
    mesh = UsdGeom.Mesh.Define(stage, "/Face")
    stage.SetDefaultPrim(mesh.GetPrim())
    pts = np.ascontiguousarray(positions[:USD_VERTEX_COUNT], dtype=np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(topology.counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(topology.indices))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    mesh.GetPrim().SetMetadata("comment", "ICT-FaceKit vertex numbering (ids 0..%d); MIT, see "
                               "samples/ICT-FaceKit-LICENSE" % (USD_VERTEX_COUNT - 1))
    export_layer(stage.GetRootLayer(), path, "mesh layer")

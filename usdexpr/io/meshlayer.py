"""The face mesh's time samples of a shot stage in a binary sublayer (``shot.mesh.usdc``).

A per-frame face mesh of 24k vertices is about 2.4 MB a frame in a text
stage; :func:`split_mesh_layer` moves the points into a ``.usdc`` layer the
shot sublayers, with texture coordinates that follow them.
"""

from pathlib import Path

import numpy as np

from ..core.camera import project
from .atomic import atomic_path

__all__ = ["mesh_layer_path", "split_mesh_layer"]


def mesh_layer_path(shot_path):
    """``shot.usda`` -> ``shot.mesh.usdc``: the binary layer holding the face mesh's time samples."""
    shot_path = Path(shot_path)
    return shot_path.with_name(f"{shot_path.stem}.mesh.usdc")


def split_mesh_layer(shot_path, camera):
    """Move the face mesh's time samples into a binary sublayer, with texture coordinates that follow them.

    ``usdexpr map`` with per-frame meshes writes every frame's points (and
    normals) of a 24k-vertex mesh into the text stage (about 2.4 MB a frame).
    This moves them into ``shot.mesh.usdc`` (sublayered by the shot), drops
    the normals (renderers compute them from the points) and time-samples
    ``primvars:st`` with each frame's vertices projected through the
    subject's camera into that frame's synthesized image (a deforming face
    needs texture coordinates that follow it). Both files are written
    atomically, the binary layer first.

    Returns
    -------
    int : the number of frames moved (0 when the mesh is not time-sampled).
    """
    from pxr import Sdf, Vt

    shot_path = Path(shot_path)
    layer = Sdf.Layer.FindOrOpen(str(shot_path))
    face = Sdf.Path("/Shot/Head/Face")
    pts_path, st_path, nrm_path = (face.AppendProperty(n) for n in ("points", "primvars:st", "normals"))
    times = layer.ListTimeSamplesForPath(pts_path)
    if not times:
        return 0
    w, h = float(camera["width"]), float(camera["height"])
    mesh = Sdf.Layer.CreateAnonymous(".usdc")
    spec = Sdf.CreatePrimInLayer(mesh, face)
    spec.specifier = Sdf.SpecifierOver
    Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    Sdf.AttributeSpec(spec, "primvars:st", Sdf.ValueTypeNames.TexCoord2fArray)
    for t in times:
        p = np.asarray(layer.QueryTimeSample(pts_path, t), dtype=np.float64)
        uv = project(camera, p)
        st = np.stack([uv[:, 0] / w, 1.0 - uv[:, 1] / h], axis=1).astype(np.float32)
        mesh.SetTimeSample(pts_path, t, Vt.Vec3fArray.FromNumpy(p.astype(np.float32)))
        mesh.SetTimeSample(st_path, t, Vt.Vec2fArray.FromNumpy(st))
        layer.EraseTimeSample(pts_path, t)
    # the root layer is stronger than its sublayers: its defaults must go for the samples to show
    for path in (pts_path, st_path):
        attr = layer.GetAttributeAtPath(path)
        if attr is not None:
            attr.ClearDefaultValue()
    prim = layer.GetPrimAtPath(face)
    if nrm_path.name in prim.properties:
        prim.RemoveProperty(prim.properties[nrm_path.name])
    sub = mesh_layer_path(shot_path)
    with atomic_path(sub) as tmp:
        mesh.Export(str(tmp))
    if sub.name not in list(layer.subLayerPaths):
        layer.subLayerPaths.insert(0, sub.name)
    with atomic_path(shot_path) as tmp:
        layer.Export(str(tmp))
    layer.Reload()
    return len(times)

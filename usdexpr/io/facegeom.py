"""The viewable face: a mesh (or card) with ``primvars:st`` and a ``UsdPreviewSurface`` material.

Shared by the subject asset (``/Subject/Geom``: the neutral face with the
neutral texture) and the shot (``/Shot/Looks/Face``: the per-frame
texture), so both author the same texture coordinates and the same shading
network:

    def Material "<name>"                 outputs:surface <- Surface
        def Shader "Surface"              UsdPreviewSurface, diffuseColor <- Texture.outputs:rgb
        def Shader "Texture"              UsdUVTexture, inputs:file, inputs:st <- st.outputs:result
        def Shader "st"                   UsdPrimvarReader_float2, varname "st"

:func:`face_texture_space` gives a 3D face mesh's :class:`~usdexpr.core.texturespace.TextureSpace`
(through the subject's camera), its ``st`` and its vertex normals.
"""

import numpy as np

from ..core.camera import card_geometry, project
from ..core.mesh_synthesis import triangulate, vertex_normals
from ..core.texturespace import mesh_st, texture_space

__all__ = ["face_texture_space", "card_face", "define_material", "author_face_mesh", "COLOR_SPACES"]

#: ``inputs:sourceColorSpace`` of a texture by file extension: 8-bit images are sRGB, EXR is linear (raw).
COLOR_SPACES = {".png": "sRGB", ".jpg": "sRGB", ".jpeg": "sRGB", ".tif": "sRGB", ".tiff": "sRGB", ".exr": "raw"}


def face_texture_space(points, counts, indices, camera, size):
    """The rest face mesh as seen through the subject's camera.

    Parameters
    ----------
    points : (V, 3) float64
        The neutral mesh (cm, world = model frame of ``camera``).
    counts, indices : int arrays
        ``faceVertexCounts``, ``faceVertexIndices``.
    camera : dict
        OpenCV-convention camera (``meshes/camera.json``).
    size : (int, int)
        (width, height) of the subject's images.

    Returns
    -------
    space : usdexpr.core.texturespace.TextureSpace
    st : (V, 2) float64
        The vertices' projections as texture coordinates, hidden vertices
        moved onto unseen texels (:meth:`TextureSpace.hidden_st`).
    normals : (V, 3) float64
        Unit vertex normals.
    """
    pts = np.asarray(points, dtype=np.float64)
    tris = triangulate(np.asarray(counts, dtype=np.int64), np.asarray(indices, dtype=np.int64))
    w2c = np.asarray(camera["world_to_camera"], dtype=np.float64)
    pc = pts @ w2c[:3, :3].T + w2c[:3, 3]
    normals = vertex_normals(pts, tris)
    nc = normals @ w2c[:3, :3].T
    cos = np.einsum("vd,vd->v", nc, -pc / np.maximum(np.linalg.norm(pc, axis=1, keepdims=True), 1e-12))
    uv = project(camera, pts)
    space = texture_space(uv, pc[:, 2], cos, tris, size)
    return space, space.hidden_st(mesh_st(uv, size)), normals


def card_face(size):
    """The card of a 2D subject: ``(points (4, 3), counts, indices, st (4, 2), normals (4, 3))``."""
    pts, counts, idx = card_geometry(size)
    st = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    return pts, counts, idx, st, normals


def author_face_mesh(mesh, points=None, counts=None, indices=None, st=None, normals=None):
    """Author a ``UsdGeom.Mesh``'s face data (each argument only when given): points and extent,
    topology, vertex ``normals``, vertex ``primvars:st`` (indexed when values repeat); no subdivision,
    double-sided."""
    from pxr import Sdf, UsdGeom, Vt

    if points is not None:
        p32 = np.asarray(points, dtype=np.float32)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p32))
        lo, hi = p32.min(axis=0), p32.max(axis=0)
        mesh.CreateExtentAttr(Vt.Vec3fArray([tuple(map(float, lo)), tuple(map(float, hi))]))
    if counts is not None:
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, dtype=np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    if normals is not None:
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(normals, dtype=np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if st is not None:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        values, index = np.unique(np.asarray(st, dtype=np.float32), axis=0, return_inverse=True)
        if len(values) < len(st):
            pv.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(values)))
            pv.SetIndices(Vt.IntArray.FromNumpy(index.reshape(-1).astype(np.int32)))
        else:
            pv.Set(Vt.Vec2fArray.FromNumpy(np.asarray(st, dtype=np.float32)))


def define_material(stage, path, color_space="sRGB", file=None):
    """Define the face's material at ``path`` (see the module docstring).

    Parameters
    ----------
    stage : Usd.Stage
    path : str
    color_space : str
        ``inputs:sourceColorSpace`` (:data:`COLOR_SPACES`).
    file : str or None
        A default ``inputs:file`` (an asset path); None leaves it to time samples.

    Returns
    -------
    (UsdShade.Material, Usd.Attribute)
        The material and its texture's ``inputs:file``.
    """
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    reader = UsdShade.Shader.Define(stage, f"{path}/st")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader_out)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    attr = tex.CreateInput("file", Sdf.ValueTypeNames.Asset).GetAttr()
    if file is not None:
        attr.Set(Sdf.AssetPath(file))
    return mat, attr

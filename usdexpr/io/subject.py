"""Subject assets as USD: write one, read it back.

:func:`write_subject` writes the component asset: ``subject.usda`` with
defaultPrim ``/Subject`` (kind component, assetInfo name/identifier/version,
upAxis Y, metersPerUnit 0.01), a readable text layer over
``subject.data.usdc`` (crate: every array of more than 64 values), and
beside it ``textures/`` (aligned examples, their layers ``NAME_layers`` and
``NAME_layers_lower`` as RGB + visibility, the unwarped neutral, the neutral
face's texture), ``maps/`` (mask, weight map, blend regions) and ``meshes/``
(3D examples, with normals). Asset paths are relative. The files are one
transaction (:class:`usdexpr.io.transaction.Transaction`): staged under hidden
names, switched in together with the stage last, then the files the previous
subject at that path used and this one does not are removed; a failed or
interrupted build leaves the previous subject whole and no file of its own.

What a viewer shows is ``/Subject/Geom`` (:data:`GEOM_PATH`): ``Face``, the
neutral mesh (referenced from ``meshes/``) with ``primvars:st`` through the
subject's camera, or for a 2D subject the card of its image, bound to
``Looks/Neutral`` (UsdPreviewSurface, the neutral photo with skin beyond the
face). The ``expression`` variant set on ``/Subject`` switches the face to
any example's mesh. Shots reference ``/Subject/Geom``.
:func:`read_subject` reads it back as a :class:`~usdexpr.core.model.Subject`.
The subject is built by :func:`usdexpr.pipeline.build.build_subject`.

Texture format: 8-bit PNG when the source photos are 8-bit (rounding the
aligned textures to 8 bits loses at most half a code value, no more than the
source's own quantisation), otherwise 32-bit float EXR so that 16-bit and
float sources keep their precision.
"""

import json
import os
from pathlib import Path

import numpy as np

from ..core.model import Example, FeatureBasis, Layout, Subject
from ..errors import InputError, StageError
from .crate import export_with_data
from .images import read_image, write_image
from .stages import export_layer, open_stage, set_stage_units
from .usdattrs import asset_path, expr_name, get, ints, prim_name, set_attr, to_vt

__all__ = ["write_subject", "read_subject", "read_layout_prim", "write_mesh", "read_mesh", "stage_kind",
           "require_prior", "subject_face", "GEOM_PATH", "EXPRESSION_VARIANT_SET"]


def _read_basis(prim):
    """The FeatureBasis stored on a prim (a feature set, the shape prior), or None when it holds none."""
    if not prim or get(prim, "expr:mean") is None:
        return None
    mean = np.asarray(get(prim, "expr:mean"), np.float64)
    c = int(get(prim, "expr:components", 0))
    samples = get(prim, "expr:samples")
    return FeatureBasis(mean=mean, basis=np.asarray(get(prim, "expr:basis", []), np.float64).reshape(len(mean), c),
                        variance=np.asarray(get(prim, "expr:variance", []), np.float64),
                        samples=None if samples is None or c == 0 else np.asarray(samples, np.float64).reshape(-1, c))


def _write_basis(prim, basis):
    """Author a FeatureBasis's mean, basis, components and variance on a prim (and its samples, when kept)."""
    set_attr(prim, "expr:mean", to_vt("double", basis.mean))
    set_attr(prim, "expr:basis", to_vt("double", basis.basis))
    set_attr(prim, "expr:components", int(basis.basis.shape[1]))
    set_attr(prim, "expr:variance", to_vt("double", basis.variance))
    if basis.samples is not None:
        set_attr(prim, "expr:samples", to_vt("double", basis.samples))


# ------------------------------------------------------------------ USD writing

def _write_layout(stage, path, layout):
    from pxr import Sdf

    prim = stage.DefinePrim(path, "Scope")
    prim.ApplyAPI("ExprLayoutAPI")
    set_attr(prim, "expr:name", layout.name)
    set_attr(prim, "expr:pointNames", to_vt("string", layout.point_names))
    set_attr(prim, "expr:triangles", to_vt("int3", layout.triangles))
    set_attr(prim, "expr:collapsible", to_vt("int", layout.collapsible))
    set_attr(prim, "expr:marginOutline", to_vt("int", layout.margin_outline))
    set_attr(prim, "expr:marginScale", float(layout.margin_scale))
    if len(layout.contour_indices):
        set_attr(prim, "expr:contourIndices", to_vt("int", layout.contour_indices))
        set_attr(prim, "expr:contourWeights", to_vt("double", layout.contour_weights))
    set_attr(prim, "expr:outline", to_vt("int", layout.outline))
    set_attr(prim, "expr:stable", to_vt("int", layout.stable))
    set_attr(prim, "expr:pose", to_vt("int", layout.pose))
    set_attr(prim, "expr:poseFallback", to_vt("int", layout.pose_fallback))
    set_attr(prim, "expr:mirror", to_vt("int", layout.mirror))
    if layout.vertex_ids is not None:
        set_attr(prim, "expr:vertexIds", to_vt("int", layout.vertex_ids))
    if layout.reference is not None:
        set_attr(prim, "expr:reference", to_vt("double2", layout.reference))
    set_attr(prim, "expr:naturalEdges", to_vt("string", [f"{a}|{b}" for a, b in layout.natural_edges]))
    subs = sorted(layout.subsets)
    set_attr(prim, "expr:subsetNames", to_vt("token", subs))
    set_attr(prim, "expr:subsetCounts", to_vt("int", [len(layout.subsets[k]) for k in subs]))
    set_attr(prim, "expr:subsetIndices",
             to_vt("int", np.concatenate([layout.subsets[k] for k in subs]) if subs else []))
    cors = sorted(layout.correspondences)
    set_attr(prim, "expr:correspondenceNames", to_vt("token", cors))
    set_attr(prim, "expr:correspondenceCounts",
             to_vt("int", [len(layout.correspondences[k]["indices"]) for k in cors]))
    set_attr(prim, "expr:correspondenceIndices",
             to_vt("int", np.concatenate([layout.correspondences[k]["indices"] for k in cors]) if cors else []))
    set_attr(prim, "expr:derived", json.dumps(layout.derived, sort_keys=True) if layout.derived else "")
    regions = stage.DefinePrim(path.AppendChild("Regions"), "Scope")
    for i, r in enumerate(layout.regions):
        rp = stage.DefinePrim(regions.GetPath().AppendChild(prim_name(r.name)), "Scope")
        rp.ApplyAPI("ExprRegionAPI")
        if prim_name(r.name) != r.name:
            rp.SetCustomDataByKey("exprName", r.name)
        set_attr(rp, "expr:points", to_vt("int", r.points))
        set_attr(rp, "expr:polygon", to_vt("int", r.polygon))
        set_attr(rp, "expr:teeth", bool(r.teeth))
        for attr, arr in (("expr:anchors", r.anchors), ("expr:lowerAnchors", r.lower_anchors),
                          ("expr:split", r.split)):
            if len(arr):
                set_attr(rp, attr, to_vt("int", arr))
        set_attr(rp, "expr:maskIndex", i + 1)
    return Sdf.Path(path)


def write_subject(subject, path):
    """Write ``subject`` as a component asset at ``path`` (``.usda`` or ``.usdc``), as one transaction.

    Images go beside it (``textures/``, ``maps/``, ``meshes/``), the data
    layer and the stage last, all staged and then switched in together; the
    files the previous subject at ``path`` used that this one does not are
    removed afterwards (never a file another stage in the folder uses). If
    anything fails, or the build is interrupted, the previous subject and its
    files are as they were and nothing of this call is left.
    """
    from .transaction import Transaction, collect, sibling_stage_files, stage_files

    path = Path(path)
    with Transaction("subject asset") as tx:
        def staged_write_image(p, *a, **k):
            return write_image(tx.stage(p), *a, **k)

        _write_subject(subject, path, staged_write_image, tx)
        old = stage_files(path)
        tx.commit()
    root = Path(os.path.abspath(path.parent))
    gone = {p for p in old - stage_files(path)
            if p.parent.parent == root and p.parent.name in ("textures", "maps", "meshes")
            or p.parent == root and p.name.startswith(f"{path.stem}.")}
    if gone:
        collect(gone, set(), lambda p: True, sibling_stage_files(path.parent, exclude=old | {path}))
    return path


def _write_subject(subject, path, write_image, tx):
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom

    out_dir = path.parent
    tx.mkdir(out_dir)
    ext = ".png" if subject.source_bits == 8 else ".exr"
    bits = None if ext == ".png" else 32
    w, h = subject.size
    rel = {}
    names = [prim_name(e.name) for e in subject.examples]
    if len(set(names)) != len(names):
        raise InputError(f"example names {[e.name for e in subject.examples]} collide as USD prim names")
    for e, pname in zip(subject.examples, names):
        if e.texture is None:
            raise StageError(f"example {e.name!r} has no aligned texture to write")
        rel[e.name] = f"textures/{pname}{ext}"
        write_image(out_dir / rel[e.name], e.texture, bits=bits)
        if e.layer_texture is not None:
            for piece, suffix in enumerate(("layers", "layers_lower")):
                rel[e.name, suffix] = f"textures/{pname}_{suffix}{ext}"
                write_image(out_dir / rel[e.name, suffix], e.layer_texture[piece], bits=bits)
    rel_neutral = f"textures/_source_{prim_name(subject.neutral)}{ext}"
    write_image(out_dir / rel_neutral, subject.neutral_image, bits=bits)
    write_image(out_dir / "maps/mask.png", subject.mask.astype(np.float64) / 65535.0, bits=16)
    write_image(out_dir / "maps/blend_weight.exr", subject.blend_weight.astype(np.float32), bits=32)
    ab = np.stack([subject.blend_a, subject.blend_b, np.zeros_like(subject.blend_a)], axis=2)
    write_image(out_dir / "maps/blend_regions.png", ab.astype(np.float64) / 65535.0, bits=16)
    mesh_rel = {}
    if subject.meshes:
        for e, pname in zip(subject.examples, names):
            mesh_rel[e.name] = f"meshes/{pname}.usdc"
            write_mesh(tx.stage(out_dir / mesh_rel[e.name]), subject.meshes["points"][e.name],
                       subject.meshes["face_vertex_counts"], subject.meshes["face_vertex_indices"],
                       normals=_normals(subject.meshes["points"][e.name], subject.meshes["face_vertex_counts"],
                                        subject.meshes["face_vertex_indices"]))
    geom = _face_geometry(subject, out_dir, ext, bits, write_image, rel_neutral)

    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    set_stage_units(stage)
    root = UsdGeom.Xform.Define(stage, "/Subject").GetPrim()
    stage.SetDefaultPrim(root)
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    root.ApplyAPI("ExprSubjectAPI")
    set_attr(root, "expr:layoutName", subject.layout.name)
    set_attr(root, "expr:imageSize", Gf.Vec2i(int(w), int(h)))
    set_attr(root, "expr:standard", to_vt("double2", subject.standard))
    set_attr(root, "expr:neutral", subject.neutral)
    set_attr(root, "expr:neutralImage", Sdf.AssetPath("./" + rel_neutral))
    set_attr(root, "expr:mask", Sdf.AssetPath("./maps/mask.png"))
    set_attr(root, "expr:blendWeight", Sdf.AssetPath("./maps/blend_weight.exr"))
    set_attr(root, "expr:blendRegions", Sdf.AssetPath("./maps/blend_regions.png"))
    set_attr(root, "expr:trainingNeutral", to_vt("double2", subject.training_neutral))
    _write_layout(stage, Sdf.Path("/Subject/Layout"), subject.layout)
    fs_root = stage.DefinePrim("/Subject/FeatureSets", "Scope")
    for fs in subject.layout.feature_sets:
        p = stage.DefinePrim(fs_root.GetPath().AppendChild(prim_name(fs.name)), "Scope")
        p.ApplyAPI("ExprFeatureSetAPI")
        if prim_name(fs.name) != fs.name:
            p.SetCustomDataByKey("exprName", fs.name)
        set_attr(p, "expr:level", int(fs.level))
        set_attr(p, "expr:points", to_vt("int", fs.points))
        if fs.name in subject.bases:
            _write_basis(p, subject.bases[fs.name])
    if subject.prior is not None:
        p = stage.DefinePrim("/Subject/ShapePrior", "Scope")
        p.ApplyAPI("ExprShapePriorAPI")
        _write_basis(p, subject.prior)
    ex_root = stage.DefinePrim("/Subject/Examples", "Scope")
    for e, pname in zip(subject.examples, names):
        p = stage.DefinePrim(ex_root.GetPath().AppendChild(pname), "Scope")
        p.ApplyAPI("ExprExampleAPI")
        if pname != e.name:
            p.SetCustomDataByKey("exprName", e.name)
        set_attr(p, "expr:role", e.role)
        set_attr(p, "expr:points", to_vt("double2", e.points))
        set_attr(p, "expr:texture", Sdf.AssetPath("./" + rel[e.name]))
        if (e.name, "layers") in rel:
            set_attr(p, "expr:layerTexture", Sdf.AssetPath("./" + rel[e.name, "layers"]))
            set_attr(p, "expr:lowerLayerTexture", Sdf.AssetPath("./" + rel[e.name, "layers_lower"]))
        if e.points3d is not None:
            set_attr(p, "expr:points3d", to_vt("double3", e.points3d))
        if e.name in mesh_rel:
            set_attr(p, "expr:mesh", Sdf.AssetPath("./" + mesh_rel[e.name]))
    if subject.camera:
        cam = subject.camera
        cp = UsdGeom.Camera.Define(stage, "/Subject/Camera")
        prim = cp.GetPrim()
        prim.ApplyAPI("ExprCameraAPI")
        set_attr(prim, "expr:intrinsics", Gf.Vec4d(cam["fx"], cam["fy"], cam["cx"], cam["cy"]))
        set_attr(prim, "expr:imageSize", Gf.Vec2i(int(cam["width"]), int(cam["height"])))
        set_attr(prim, "expr:worldToCamera", Gf.Matrix4d(*[float(v) for row in cam["world_to_camera"] for v in row]))
        prim.SetCustomDataByKey("exprConvention", str(cam.get("convention", "opencv: x right, y down, z forward")))
    _define_geometry(stage, geom)
    del stage
    if geom["variants"]:
        _author_variants(layer, geom["variants"], prim_name(subject.neutral))
    export_with_data(layer, path, "subject asset", asset_name=path.stem, stage=tx.stage)
    return path


#: Where the subject's viewable face is: a Mesh with primvars:st, bound to the material beside it.
GEOM_PATH = "/Subject/Geom"

#: The variant set on ``/Subject`` that selects the example whose mesh the face shows (3D subjects).
EXPRESSION_VARIANT_SET = "expression"


def _normals(points, counts, indices):
    from ..core.mesh_synthesis import triangulate, vertex_normals

    return vertex_normals(np.asarray(points, np.float64), triangulate(np.asarray(counts, np.int64),
                                                                      np.asarray(indices, np.int64)))


def subject_face(subject):
    """The subject's viewable face: the neutral mesh through its camera, or the card of a 2D subject.

    Returns
    -------
    dict
        ``points`` (V, 3) cm, ``counts``, ``indices``, ``st`` (V, 2), ``normals`` (V, 3), ``space``
        (:class:`usdexpr.core.texturespace.TextureSpace`, None for a card), ``card`` (bool).
    """
    from .facegeom import card_face, face_texture_space

    m = subject.meshes
    if m and subject.camera is not None and subject.neutral in m.get("points", {}):
        pts = np.asarray(m["points"][subject.neutral], np.float64)
        space, st, normals = face_texture_space(pts, m["face_vertex_counts"], m["face_vertex_indices"],
                                                subject.camera, subject.size)
        return {"points": pts, "counts": np.asarray(m["face_vertex_counts"], np.int32),
                "indices": np.asarray(m["face_vertex_indices"], np.int32), "st": st, "normals": normals,
                "space": space, "card": False}
    pts, counts, idx, st, normals = card_face(subject.size)
    return {"points": pts, "counts": counts, "indices": idx, "st": st, "normals": normals, "space": None,
            "card": True}


def _face_geometry(subject, out_dir, ext, bits, write_image, rel_neutral):
    """Compute the face geometry and write its texture: the neutral photo, skin beyond the face (3D)."""
    face = subject_face(subject)
    texture = rel_neutral
    if face["space"] is not None:
        texture = f"textures/neutral_face{ext}"
        write_image(out_dir / texture, face["space"].apply(np.asarray(subject.neutral_image, np.float32)),
                    bits=bits)
    variants = []
    if not face["card"]:
        variants = [(prim_name(e.name), f"./meshes/{prim_name(e.name)}.usdc") for e in subject.examples
                    if e.name in subject.meshes["points"]]
    return {**face, "texture": "./" + texture, "color_space": "raw" if ext == ".exr" else "sRGB",
            "variants": variants}


def _define_geometry(stage, geom):
    """``/Subject/Geom``: ``Face`` (the card, or the st, normals and binding over the variants' meshes)
    and ``Looks/Neutral``."""
    from pxr import UsdGeom, UsdShade

    from .facegeom import author_face_mesh, define_material

    UsdGeom.Xform.Define(stage, GEOM_PATH)
    UsdGeom.Scope.Define(stage, f"{GEOM_PATH}/Looks")
    mat, _ = define_material(stage, f"{GEOM_PATH}/Looks/Neutral", geom["color_space"], geom["texture"])
    face = UsdGeom.Mesh.Define(stage, f"{GEOM_PATH}/Face")
    if geom["card"]:
        author_face_mesh(face, geom["points"], geom["counts"], geom["indices"], geom["st"], geom["normals"])
    else:
        author_face_mesh(face, st=geom["st"])
    UsdShade.MaterialBindingAPI.Apply(face.GetPrim()).Bind(mat)


def _author_variants(layer, variants, selection):
    """The face's meshes: ``Face`` references the neutral's; the ``expression`` variant set on ``/Subject``
    has one variant per example, whose ``Geom/Face`` references that example's mesh.

    The set is on the component's root, not on the face, so a shot that references ``/Subject/Geom``
    gets the selected (neutral) face without the set.
    """
    from pxr import Sdf

    face = layer.GetPrimAtPath(f"{GEOM_PATH}/Face")
    assets = dict(variants)
    face.referenceList.Prepend(Sdf.Reference(assets[selection]))
    root = layer.GetPrimAtPath("/Subject")
    vset = Sdf.VariantSetSpec(root, EXPRESSION_VARIANT_SET)
    for name, asset in variants:
        v = Sdf.VariantSpec(vset, name)
        if name == selection:
            continue
        geom = Sdf.PrimSpec(v.primSpec, "Geom", Sdf.SpecifierOver)
        over = Sdf.PrimSpec(geom, "Face", Sdf.SpecifierOver)
        over.referenceList.Prepend(Sdf.Reference(asset))
    root.variantSetNameList.Prepend(EXPRESSION_VARIANT_SET)
    root.variantSelections[EXPRESSION_VARIANT_SET] = selection


def write_mesh(path, points, counts, indices, normals=None):
    """Write one ``Mesh`` at ``/Face`` (cm, Y up, no subdivision, with its extent) atomically; the format
    follows the extension.

    Parameters
    ----------
    points : (V, 3) float
    counts, indices : int arrays
        USD ``faceVertexCounts`` and ``faceVertexIndices``.
    normals : (V, 3) float or None
        Per-vertex normals.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    layer = Sdf.Layer.CreateAnonymous(Path(path).suffix or ".usdc")
    stage = Usd.Stage.Open(layer)
    set_stage_units(stage)
    mesh = UsdGeom.Mesh.Define(stage, "/Face")
    stage.SetDefaultPrim(mesh.GetPrim())
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
    mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    p32 = np.asarray(points, np.float32)
    mesh.GetExtentAttr().Set(Vt.Vec3fArray([tuple(map(float, p32.min(axis=0))), tuple(map(float, p32.max(axis=0)))]))
    if normals is not None:
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(normals, np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    export_layer(layer, path, "mesh layer")


# ------------------------------------------------------------------ USD reading

def read_mesh(path):
    """Read the ``Mesh`` of a mesh stage (``/Face``, else its first Mesh prim).

    Returns
    -------
    points : (V, 3) float32
    counts, indices : int32 arrays
        USD ``faceVertexCounts`` and ``faceVertexIndices``.
    """
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise InputError(f"{path}: cannot open mesh stage")
    prim = stage.GetPrimAtPath("/Face")
    if not prim or not prim.IsA(UsdGeom.Mesh):
        prim = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)), None)
    if prim is None:
        raise InputError(f"{path}: no Mesh prim (expected /Face)")
    mesh = UsdGeom.Mesh(prim)
    pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float32)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int32)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int32)
    return pts, counts, idx


def stage_kind(path_or_stage):
    """'subject', 'driver', 'shot' or 'unknown' from the default prim's applied schemas."""
    stage = open_stage(path_or_stage) if not hasattr(path_or_stage, "GetDefaultPrim") else path_or_stage
    prim = stage.GetDefaultPrim()
    if not prim:
        return "unknown"
    if prim.HasAPI("ExprSubjectAPI"):
        return "subject"
    if prim.HasAPI("ExprDriverAPI") or any(p.HasAPI("ExprDriverAPI") for p in prim.GetChildren()):
        return "driver"
    if prim.GetName() == "Shot" or any(p.HasAPI("ExprShotExpressionAPI") for p in prim.GetChildren()):
        return "shot"
    return "unknown"


def read_layout_prim(prim, source):
    """The :class:`Layout` recorded under a ``Layout`` prim (with its ``Regions`` children)."""
    from ..core.model import FeatureSet, Region

    if not prim or not prim.HasAPI("ExprLayoutAPI"):
        raise StageError(f"{source}: no Layout prim with ExprLayoutAPI")
    stage = prim.GetStage()
    names = list(get(prim, "expr:pointNames", []))
    tris = get(prim, "expr:triangles")
    regions = []
    reg_root = prim.GetChild("Regions")
    for rp in (reg_root.GetChildren() if reg_root else []):
        regions.append((int(get(rp, "expr:maskIndex", 0)), Region(
            name=expr_name(rp), points=ints(rp, "expr:points"), polygon=ints(rp, "expr:polygon"),
            teeth=bool(get(rp, "expr:teeth", False)), anchors=ints(rp, "expr:anchors"),
            lower_anchors=ints(rp, "expr:lowerAnchors"), split=ints(rp, "expr:split"))))
    regions = [r for _, r in sorted(regions, key=lambda t: t[0])]
    fs_root = stage.GetPrimAtPath(prim.GetPath().GetParentPath().AppendChild("FeatureSets"))
    sets = [FeatureSet(name=expr_name(p), level=int(get(p, "expr:level", 0)), points=ints(p, "expr:points"))
            for p in (fs_root.GetChildren() if fs_root else [])]

    def grouped(names_attr, counts_attr, idx_attr):
        ks = list(get(prim, names_attr, []))
        counts = ints(prim, counts_attr)
        idx = ints(prim, idx_attr)
        offs = np.concatenate([[0], np.cumsum(counts)])
        return {k: idx[offs[i]:offs[i + 1]] for i, k in enumerate(ks)}

    derived = get(prim, "expr:derived", "")
    ref = get(prim, "expr:reference")
    vids = ints(prim, "expr:vertexIds")
    layout = Layout(
        name=get(prim, "expr:name", ""), point_names=names,
        triangles=np.zeros((0, 3), np.int64) if tris is None else np.asarray(tris, np.int64).reshape(-1, 3),
        margin_outline=ints(prim, "expr:marginOutline"), margin_scale=float(get(prim, "expr:marginScale", 1.3)),
        regions=regions,
        natural_edges=[tuple(s.split("|", 1)) for s in get(prim, "expr:naturalEdges", [])],
        feature_sets=sets,
        subsets=grouped("expr:subsetNames", "expr:subsetCounts", "expr:subsetIndices"),
        outline=ints(prim, "expr:outline"), stable=ints(prim, "expr:stable"), pose=ints(prim, "expr:pose"),
        pose_fallback=ints(prim, "expr:poseFallback"),
        mirror=ints(prim, "expr:mirror"), vertex_ids=vids if vids.size else None,
        correspondences={k: {"indices": v} for k, v in grouped(
            "expr:correspondenceNames", "expr:correspondenceCounts", "expr:correspondenceIndices").items()},
        reference=None if ref is None else np.asarray(ref, np.float64),
        collapsible=ints(prim, "expr:collapsible"),
        derived=json.loads(derived) if derived else None,
        contour_indices=_fours(ints(prim, "expr:contourIndices"), "expr:contourIndices", source),
        contour_weights=_fours(np.asarray(get(prim, "expr:contourWeights", []), np.float64), "expr:contourWeights",
                               source))
    return layout


def _fours(values, name, source):
    """A flat attribute of four values per row as ``(c, 4)``, or a :class:`StageError` naming it."""
    if len(values) % 4:
        raise StageError(f"{source}: {name} holds {len(values)} values; it needs four per contour point")
    return values.reshape(-1, 4)


def read_subject(path, load_textures=True):
    """Read a subject asset written by :func:`write_subject`.

    Parameters
    ----------
    path : str or Path
    load_textures : bool
        Load the aligned textures, the neutral photo and the maps (else
        textures are None and the maps are read anyway: they are small).

    Returns
    -------
    Subject
    """
    path = Path(path)
    stage = open_stage(path)
    root = stage.GetDefaultPrim()
    if not root or not root.HasAPI("ExprSubjectAPI"):
        raise StageError(f"{path}: the default prim is not a subject (needs ExprSubjectAPI on /Subject); "
                         f"is this a {stage_kind(stage)} stage?")
    base = Path(stage.GetRootLayer().realPath).parent
    layout = read_layout_prim(root.GetChild("Layout"), path)
    size = tuple(int(v) for v in get(root, "expr:imageSize", (0, 0)))
    std = np.asarray(get(root, "expr:standard", []), np.float64).reshape(-1, 2)

    def image(attr, required=True):
        p = asset_path(root, attr, base)
        if p is None:
            if required:
                raise StageError(f"{path}: {attr} is not set")
            return None
        return read_image(p, channels=None)

    mask = np.rint(image("expr:mask")[:, :, 0] * 65535.0).astype(np.int16)
    r = image("expr:blendWeight")[:, :, 0].astype(np.float32)
    ab = np.rint(image("expr:blendRegions") * 65535.0).astype(np.int16)
    examples, mesh_points, topo = [], {}, None
    ex_root = root.GetChild("Examples")
    for p in (ex_root.GetChildren() if ex_root else []):
        tex = layer_tex = None
        if load_textures:
            tp = asset_path(p, "expr:texture", base)
            if tp is None:
                raise StageError(f"{path}: example {p.GetName()} has no expr:texture")
            tex = read_image(tp)
            lp = asset_path(p, "expr:layerTexture", base)
            if lp is not None:
                lower = asset_path(p, "expr:lowerLayerTexture", base)
                if lower is None:
                    raise StageError(f"{path}: example {p.GetName()} has expr:layerTexture but no "
                                     "expr:lowerLayerTexture; rebuild the subject")
                layer_tex = np.stack([read_image(lp, channels=4), read_image(lower, channels=4)])
        p3 = get(p, "expr:points3d")
        name = expr_name(p)
        examples.append(Example(name=name, role=str(get(p, "expr:role", "face")),
                                points=np.asarray(get(p, "expr:points", []), np.float64).reshape(-1, 2),
                                texture=tex, layer_texture=layer_tex,
                                points3d=None if p3 is None or len(p3) == 0 else np.asarray(p3, np.float64)))
        mp = asset_path(p, "expr:mesh", base)
        if mp is not None:
            if not mp.is_file():
                raise StageError(f"{path}: mesh {mp} of example {name} is missing")
            pts, counts, idx = read_mesh(mp)
            mesh_points[name] = pts
            topo = topo or (counts, idx)
    fs_root = root.GetChild("FeatureSets")
    bases = {expr_name(p): b for p in (fs_root.GetChildren() if fs_root else []) if (b := _read_basis(p)) is not None}
    camera = None
    cam = root.GetChild("Camera")
    if cam and cam.HasAPI("ExprCameraAPI"):
        fx, fy, cx, cy = get(cam, "expr:intrinsics")
        cw, ch = get(cam, "expr:imageSize")
        m = get(cam, "expr:worldToCamera")
        camera = {"width": int(cw), "height": int(ch), "fx": fx, "fy": fy, "cx": cx, "cy": cy,
                  "world_to_camera": [[float(m[i][j]) for j in range(4)] for i in range(4)],
                  "convention": cam.GetCustomDataByKey("exprConvention") or "opencv: x right, y down, z forward"}
    meshes = None
    if mesh_points:
        meshes = {"points": mesh_points, "face_vertex_counts": topo[0], "face_vertex_indices": topo[1],
                  "camera": camera}
    neutral = get(root, "expr:neutral", "neutral")
    neutral_image = image("expr:neutralImage") if load_textures else None
    if neutral_image is not None:
        neutral_image = neutral_image[:, :, :3]
    bits = 8
    first = ex_root.GetChildren()[0] if examples else None
    tp = asset_path(first, "expr:texture", base) if first is not None else None
    if tp is not None and tp.suffix.lower() == ".exr":
        bits = 32
    return Subject(layout=layout, size=size, standard=std, neutral=neutral, neutral_image=neutral_image,
                   examples=examples, mask=mask, blend_weight=r, blend_a=ab[:, :, 0], blend_b=ab[:, :, 1],
                   bases=bases, training_neutral=np.asarray(get(root, "expr:trainingNeutral", []),
                                                            np.float64).reshape(-1, 2),
                   meshes=meshes, camera=camera, source_bits=bits, prior=_read_basis(root.GetChild("ShapePrior")))

"""Subject assets: build one from raw examples, write it as USD, read it back.

The raw input (DESIGN.md) is a folder of example photos, each beside a
points file; ``teeth/`` holds open-mouth examples, ``training/`` points-only
expressions for PCA, ``meshes/`` optional 3D examples and ``camera.json``.

:func:`build_subject` (the offline part of paper Fig. 1):

1. reads and checks every example (point count, NaN, points inside the image
   give or take ``tolerances.POINTS_OFF_IMAGE_FRACTION`` for a face cropped by
   the frame, one image size for all);
2. defines the standard shape (sec. 5.2): the neutral geometry, with the
   mouth taken from the teeth standard (the teeth example with the widest
   mouth opening, mapped onto the neutral by the 2D similarity of the stable
   points). Per point the weight of the teeth standard ramps linearly from 0
   at the eyes' height to 1 at the mouth's, so the upper face is exactly the
   neutral and the mouth exactly the teeth standard; where the face outline
   would leave the frame (an open jaw's chin below the photo), the whole
   shape is moved, and if need be shrunk, into it (:func:`fit_standard`);
3. aligns every example photo to the standard shape with the layout's
   piecewise-affine warp (pixels beyond the margin keep the photo's own
   pixels) and rejects examples whose triangles fold; for a layout with
   layered regions (ict134: the teeth and the eyeballs) it also samples each example's layers
   through their anchor maps onto the standard frame, with visibility
   (:func:`usdexpr.core.layers.layer_texture`);
4. rasterises the subregion mask and the boundary weight map on the standard;
5. fits the PCA bases of the 21 feature sets from the training points plus the
   examples' points, as displacements from the neutral after removing each
   shape's 2D similarity to it (sec. 12), like the runtime does, and one PCA
   of all points' displacements with its variances and every expression's
   coefficients (the shape prior of ``usdexpr infer --inference prior``,
   beyond the paper).

:func:`write_subject` writes the component asset: ``subject.usda`` with
defaultPrim ``/Subject`` (kind component, upAxis Y, metersPerUnit 0.01), and
beside it ``textures/`` (aligned examples, their layers ``NAME_layers`` and
``NAME_layers_lower`` as RGB + visibility, the unwarped neutral), ``maps/``
(mask, weight map, blend regions) and ``meshes/`` (3D examples). Asset paths
are relative; every file is written atomically, the stage last.

Texture format: 8-bit PNG when the source photos are 8-bit (the alignment's
bilinear resampling then loses at most half a code value, no more than the
source's own quantisation), otherwise 32-bit float EXR so that 16-bit and
float sources keep their precision.
"""

import json
from pathlib import Path

import numpy as np

from .. import tolerances
from ..core import regions as _regions
from ..core.layers import layer_texture
from ..core.model import Example, FeatureBasis, Layout, Subject
from ..core.pca import fit_bases, prior_basis
from ..errors import GeometryError, ImageReadError, InputError, LayoutError, PointsFormatError, StageError
from .images import IMAGE_EXTENSIONS, image_bits, image_size, read_image, write_image
from .layouts import complete_points, load_layout
from .points import POINTS_EXTENSIONS, check_points, read_points
from .stages import export_layer, open_stage, set_stage_units

__all__ = ["build_subject", "write_subject", "read_subject", "find_examples", "standard_shape", "fit_standard",
           "align_examples", "stage_kind"]

#: Mesh file extensions looked for in ``--meshes``.
MESH_EXTENSIONS = (".usdc", ".usda", ".usd")


# ------------------------------------------------------------------ reading raw input

def find_examples(folder, images=True):
    """Pair the points files of a folder with their images.

    Parameters
    ----------
    folder : str or Path
    images : bool
        When False (``training/``), only points files are listed.

    Returns
    -------
    list of (name, points_path, image_path or None), sorted by name.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of examples")
    files = [p for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")]
    points = {}
    imgs = {}
    for p in files:
        ext = p.suffix.lower()
        if ext in POINTS_EXTENSIONS:
            if p.stem in points:
                raise InputError(f"{p}: a second points file for {p.stem!r} (already {points[p.stem].name}); "
                                 "keep one of " + ", ".join(POINTS_EXTENSIONS))
            points[p.stem] = p
        elif ext in IMAGE_EXTENSIONS:
            if p.stem in imgs:
                raise InputError(f"{p}: a second image for {p.stem!r} (already {imgs[p.stem].name})")
            imgs[p.stem] = p
    if not points:
        raise InputError(f"{folder}: no points files (valid: NAME{'|'.join(POINTS_EXTENSIONS)})")
    out = []
    for name in sorted(points):
        img = imgs.get(name)
        if images and img is None:
            raise InputError(f"{points[name]}: no image beside it; valid: {name}" + "|".join(IMAGE_EXTENSIONS))
        out.append((name, points[name], img))
    if images:
        orphans = sorted(set(imgs) - set(points))
        if orphans:
            raise InputError(f"{imgs[orphans[0]]}: image without a points file; valid: "
                             f"{orphans[0]}" + "|".join(POINTS_EXTENSIONS))
    return out


def read_heldout(folder, layout, size):
    """[(name, image (H, W, 3), points (n, 2))] of a held-out folder."""
    out = []
    for name, pts_path, img_path in find_examples(folder, images=True):
        pts, _ = read_points(pts_path)
        check_points(pts[:, :2], pts_path, layout.n, image_size=size)
        img = read_image(img_path)
        if (img.shape[1], img.shape[0]) != tuple(size):
            raise ImageReadError(f"{img_path}: is {img.shape[1]}x{img.shape[0]}, the subject's photos are "
                                 f"{size[0]}x{size[1]}")
        out.append((name, img, pts[:, :2]))
    if not out:
        raise InputError(f"{folder}: no held-out images")
    return out


def read_layout_points(path, layout, size=None):
    pts, named = read_points(path)
    if named is not None and named != layout.name:
        raise PointsFormatError(f"{path}: points are for layout {named!r}, building with layout {layout.name!r}")
    pts = complete_points(layout, pts[:, :2])
    check_points(pts, path, layout.n)
    if size is not None:
        check_in_image(pts, path, size)
    return pts


def check_in_image(points, path, size):
    """Raise unless every point lies in the image (see :func:`usdexpr.io.points.check_points`).

    Parameters
    ----------
    points : (n, 2) float64
    path : str or Path
        Named in the message.
    size : (int, int)
        (width, height) of the image.
    """
    check_points(points, path, len(points), image_size=size)


def _resize(img, size):
    import OpenImageIO as oiio
    from OpenImageIO import ImageBuf, ImageBufAlgo

    h, w, c = img.shape
    buf = ImageBuf(oiio.ImageSpec(w, h, c, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, w, 0, h), img)
    out = ImageBufAlgo.resize(buf, roi=oiio.ROI(0, int(size[0]), 0, int(size[1]), 0, 1, 0, c))
    return np.asarray(out.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(int(size[1]), int(size[0]), c)


def _read_set(folder, layout, role, target_size, size_ref):
    """Read one folder of examples: [(name, points, image, path)] with images resized to target_size."""
    items = []
    for name, ppath, ipath in find_examples(folder):
        isize = image_size(ipath)
        if size_ref[0] is None:
            size_ref[0] = (isize, ipath)
        elif isize != size_ref[0][0]:
            w0, h0 = size_ref[0][0]
            raise ImageReadError(f"{ipath}: image is {isize[0]}x{isize[1]}, but {size_ref[0][1]} is {w0}x{h0}; "
                                 "every example and teeth image must have the same size")
        pts = read_layout_points(ppath, layout, isize)
        img = read_image(ipath)
        if target_size is not None and tuple(target_size) != tuple(isize):
            sx, sy = target_size[0] / isize[0], target_size[1] / isize[1]
            pts = pts * np.array([sx, sy])
            img = _resize(img, target_size)
        items.append({"name": name, "role": role, "points": pts, "image": img, "points_path": ppath,
                      "image_path": ipath, "bits": image_bits(ipath)})
    return items


# ------------------------------------------------------------------ geometry

def _stable_similarity(layout, src, dst):
    from ..core.similarity import similarity

    idx = layout.stable if len(layout.stable) >= 2 else np.arange(layout.n)
    return similarity(src[idx], dst[idx])


def _apply_sim(params, pts):
    from ..core.similarity import apply_similarity

    return apply_similarity(params, pts)


def standard_shape(layout, neutral, teeth_points=()):
    """The standard shape of sec. 5.2.

    Parameters
    ----------
    layout : Layout
    neutral : (n, 2) float64
    teeth_points : sequence of (n, 2) float64
        The teeth examples' geometries.

    Returns
    -------
    standard : (n, 2) float64
    teeth_standard : int or None
        Index into ``teeth_points`` of the teeth standard (widest mouth opening).
    """
    neutral = np.asarray(neutral, dtype=np.float64)
    teeth = layout.teeth_region()
    if teeth is None or len(teeth_points) == 0:
        return neutral.copy(), None
    areas = [_regions.polygon_area(layout.with_margin(np.asarray(t, float))[teeth.polygon]) for t in teeth_points]
    k = int(np.argmax(areas))
    ts = _apply_sim(_stable_similarity(layout, np.asarray(teeth_points[k], float), neutral),
                    np.asarray(teeth_points[k], float))
    eyes = [r for r in layout.regions if r.name.startswith("eye")]
    y_eye = np.mean([neutral[_own(layout, r.polygon), 1].mean() for r in eyes]) if eyes else neutral[:, 1].min()
    lips = next((r for r in layout.regions if r.name == "mouth"), teeth)
    y_mouth = neutral[_own(layout, lips.polygon), 1].min()
    span = max(y_mouth - y_eye, 1e-6)
    w = np.clip((neutral[:, 1] - y_eye) / span, 0.0, 1.0)
    w[lips.points] = 1.0
    w[teeth.points] = 1.0
    return neutral + w[:, None] * (ts - neutral), k


def fit_standard(layout, standard, size, border=tolerances.STANDARD_BORDER_FRACTION):
    """The standard shape moved (and shrunk only if it must) so its face outline lies inside the frame.

    The outline's bounding box is to keep ``border`` (a fraction of the width
    and the height) from every edge. A shape that already does is returned
    unchanged; otherwise it is scaled about the box centre by the largest
    factor <= 1 that lets the box fit, then translated by the least amount
    that brings the box inside (whole pixels when it is not scaled: the
    upper face, the neutral's own, then aligns without resampling, as it
    does unmoved). Synthesis does not depend on where the
    standard lies (its weights are computed after removing the similarity to
    it), only on what of it the standard image holds.

    Parameters
    ----------
    layout : Layout
    standard : (n, 2) float64
    size : (int, int)
        (width, height) of the subject's photos.

    Returns
    -------
    (n, 2) float64
    """
    std = np.asarray(standard, dtype=np.float64)
    frame = np.asarray(size, dtype=np.float64)
    b = border * frame
    ring = std[np.asarray(layout.outline)]
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    if (lo >= b).all() and (hi <= frame - b).all():
        return std.copy()
    centre = (lo + hi) / 2.0
    s = float(min(1.0, *((frame - 2.0 * b) / np.maximum(hi - lo, 1e-9))))
    out = centre + s * (std - centre)
    lo, hi = centre + s * (lo - centre), centre + s * (hi - centre)
    shift = np.maximum(b - lo, 0.0) - np.maximum(hi - (frame - b), 0.0)
    if s == 1.0:
        # whole pixels: the neutral then aligns onto the standard's upper face without resampling
        shift = np.where(shift > 0, np.ceil(shift), np.floor(shift))
    return out + shift


def _folds(layout, pts, ref):
    from ..core.warp import folded_triangles

    f = folded_triangles(layout.with_margin(pts), layout.triangles, layout.with_margin(ref))
    return np.setdiff1d(f, layout.collapsible)


def align_examples(layout, standard, items, size):
    """Warp every example image onto the standard shape (cubic: once per subject, so sharper); raise on folds.

    Returns
    -------
    list of (H, W, 3) float32
    """
    from ..core.warp import Warp

    warp = Warp(layout.with_margin(standard), layout.triangles, size)
    out = []
    for it in items:
        bad = _folds(layout, it["points"], standard)
        if len(bad):
            t = layout.triangles[bad[0]]
            raise GeometryError(f"{it['points_path']}: {len(bad)} triangles fold over after alignment to the "
                                f"standard shape (first: points {t.tolist()}); the points cross each other there, "
                                "fix them or leave this example out")
        img, covered = warp.apply(it["image"], layout.with_margin(it["points"]), cubic=True)
        img[~covered] = it["image"][~covered]
        out.append(img)
    return out


def aligned_displacements(layout, neutral, shapes):
    """Displacements (m, n, 2) from ``neutral`` after removing each shape's stable-point similarity (head motion)."""
    disp = []
    for s in shapes:
        aligned = _apply_sim(_stable_similarity(layout, s, neutral), s)
        disp.append(aligned - neutral)
    return np.asarray(disp, dtype=np.float64).reshape(len(disp), layout.n, 2)


# ------------------------------------------------------------------ meshes

def _read_mesh(path):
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


def _read_meshes(meshes_dir, layout, names):
    meshes_dir = Path(meshes_dir)
    if not meshes_dir.is_dir():
        raise InputError(f"{meshes_dir}: not a folder of meshes")
    if layout.vertex_ids is None:
        raise LayoutError(f"layout {layout.name!r} has no mesh vertex ids; --meshes needs a layout on a mesh "
                          "(valid: ict134)")
    points, topo = {}, None
    for name in names:
        path = next((meshes_dir / f"{name}{e}" for e in MESH_EXTENSIONS if (meshes_dir / f"{name}{e}").is_file()),
                    None)
        if path is None:
            raise InputError(f"{meshes_dir}: no mesh for example {name!r}; valid: {name}" + "|".join(MESH_EXTENSIONS))
        pts, counts, idx = _read_mesh(path)
        if topo is None:
            topo = (counts, idx, path)
        elif len(pts) != len(points[names[0]]) or not np.array_equal(counts, topo[0]):
            raise InputError(f"{path}: mesh topology differs from {topo[2]}; all example meshes need one topology")
        if layout.vertex_ids.max() >= len(pts):
            raise InputError(f"{path}: mesh has {len(pts)} vertices but the layout uses vertex "
                             f"{int(layout.vertex_ids.max())}")
        points[name] = pts
    camera = None
    cam_path = meshes_dir / "camera.json"
    if cam_path.is_file():
        try:
            camera = json.loads(cam_path.read_text())
            for key in ("fx", "fy", "cx", "cy", "width", "height", "world_to_camera"):
                camera[key]
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise InputError(f"{cam_path}: not a camera file ({exc}); valid keys: width, height, fx, fy, cx, cy, "
                             "world_to_camera") from None
    return {"points": points, "face_vertex_counts": topo[0], "face_vertex_indices": topo[1],
            "camera": camera}


# ------------------------------------------------------------------ build

def build_subject(examples_dir, layout, teeth_dir=None, training_dir=None, neutral="neutral", size=None,
                  meshes_dir=None):
    """Build a :class:`Subject` from the raw input format (see the module docstring).

    Parameters
    ----------
    examples_dir : str or Path
    layout : Layout or str
        A layout or its name/path.
    teeth_dir, training_dir, meshes_dir : str or Path or None
    neutral : str
        Name of the neutral example in ``examples_dir``.
    size : (int, int) or None
        Resample the examples to (width, height), points scaled alike.

    Returns
    -------
    Subject
    """
    if not isinstance(layout, Layout):
        layout = load_layout(layout)
    size_ref = [None]
    face = _read_set(examples_dir, layout, "face", size, size_ref)
    names = [it["name"] for it in face]
    if neutral not in names:
        raise InputError(f"{examples_dir}: no neutral example {neutral!r}; valid (--neutral): {', '.join(names)}")
    if len(face) < 2:
        raise InputError(f"{examples_dir}: needs at least two examples (the neutral and one expression)")
    teeth = _read_set(teeth_dir, layout, "teeth", size, size_ref) if teeth_dir else []
    clash = sorted(set(names) & {it["name"] for it in teeth})
    if clash:
        raise InputError(f"{teeth_dir}: teeth example {clash[0]!r} has the name of a face example; names must be unique")
    size = tuple(size) if size is not None else tuple(size_ref[0][0])
    neutral_item = face[names.index(neutral)]
    std, _ = standard_shape(layout, neutral_item["points"], [t["points"] for t in teeth])
    std = fit_standard(layout, std, size)
    bad = _folds(layout, std, layout.reference) if layout.reference is not None else []
    if len(bad):
        raise GeometryError(f"{neutral_item['points_path']}: the standard shape (neutral with the teeth standard's "
                            f"mouth) folds {len(bad)} triangles of layout {layout.name}; check the points")
    items = face + teeth
    textures = align_examples(layout, std, items, size)
    mask = _regions.rasterize_mask(std, layout, size)
    r, a, b = _regions.boundary_weights(mask, layout)
    shapes = [it["points"] for it in items]
    if training_dir:
        for _, ppath, _ in find_examples(training_dir, images=False):
            pts = read_layout_points(ppath, layout)
            if size is not None and size_ref[0] is not None and tuple(size) != tuple(size_ref[0][0]):
                pts = pts * (np.array(size, float) / np.array(size_ref[0][0], float))
            shapes.append(pts)
    tn = neutral_item["points"]
    disp = aligned_displacements(layout, tn, shapes)
    bases = fit_bases(layout, disp)
    prior = prior_basis(disp)
    meshes = camera = None
    if meshes_dir:
        meshes = _read_meshes(meshes_dir, layout, [it["name"] for it in items])
        camera = meshes["camera"]
    examples = []
    for it, tex in zip(items, textures):
        p3 = None if meshes is None else meshes["points"][it["name"]][layout.vertex_ids].astype(np.float64)
        lt = layer_texture(layout, std, it["image"], it["points"], size) if layout.layered_regions() else None
        examples.append(Example(name=it["name"], role=it["role"], points=it["points"], texture=tex, points3d=p3,
                                layer_texture=lt))
    bits = max(it["bits"] for it in items)
    return Subject(layout=layout, size=size, standard=std, neutral=neutral, neutral_image=neutral_item["image"],
                   examples=examples, mask=mask, blend_weight=r, blend_a=a, blend_b=b, bases=bases,
                   training_neutral=tn.copy(), meshes=meshes, camera=camera, source_bits=bits, prior=prior)


def require_prior(subject, source):
    """``subject.prior``, or an InputError naming ``source`` (the subject file) when it has none."""
    if subject.prior is None:
        raise InputError(f"{source}: --inference prior needs the subject's shape prior, which subjects built "
                         "before it existed lack; rebuild the subject with usdexpr build")
    return subject.prior


def _read_basis(prim):
    """The FeatureBasis stored on a prim (a feature set, the shape prior), or None when it holds none."""
    if not prim or _get(prim, "expr:mean") is None:
        return None
    mean = np.asarray(_get(prim, "expr:mean"), np.float64)
    c = int(_get(prim, "expr:components", 0))
    samples = _get(prim, "expr:samples")
    return FeatureBasis(mean=mean, basis=np.asarray(_get(prim, "expr:basis", []), np.float64).reshape(len(mean), c),
                        variance=np.asarray(_get(prim, "expr:variance", []), np.float64),
                        samples=None if samples is None or c == 0 else np.asarray(samples, np.float64).reshape(-1, c))


def _write_basis(prim, basis):
    """Author a FeatureBasis's mean, basis, components and variance on a prim (and its samples, when kept)."""
    _set(prim, "expr:mean", _vt("double", basis.mean))
    _set(prim, "expr:basis", _vt("double", basis.basis))
    _set(prim, "expr:components", int(basis.basis.shape[1]))
    _set(prim, "expr:variance", _vt("double", basis.variance))
    if basis.samples is not None:
        _set(prim, "expr:samples", _vt("double", basis.samples))


# ------------------------------------------------------------------ USD writing

def _vt(kind, arr):
    from pxr import Vt

    arr = np.ascontiguousarray(arr)
    return {"int": lambda: Vt.IntArray.FromNumpy(arr.astype(np.int32).reshape(-1)),
            "int3": lambda: Vt.Vec3iArray.FromNumpy(arr.astype(np.int32).reshape(-1, 3)),
            "double": lambda: Vt.DoubleArray.FromNumpy(arr.astype(np.float64).reshape(-1)),
            "double2": lambda: Vt.Vec2dArray.FromNumpy(arr.astype(np.float64).reshape(-1, 2)),
            "double3": lambda: Vt.Vec3dArray.FromNumpy(arr.astype(np.float64).reshape(-1, 3)),
            "string": lambda: Vt.StringArray(list(arr)),
            "token": lambda: Vt.TokenArray(list(arr))}[kind]()


def _prim_name(name):
    from pxr import Tf

    return Tf.MakeValidIdentifier(name)


def _set(prim, name, value):
    attr = prim.GetAttribute(name)
    if not attr:
        raise StageError(f"schema attribute {name} is missing on {prim.GetPath()}: is the usdExpr plugin registered?")
    attr.Set(value)


def _own(layout, polygon):
    """The layout points of a region polygon (without its margin and contour points)."""
    polygon = np.asarray(polygon, dtype=np.int64)
    return polygon[polygon < layout.n]


def _write_layout(stage, path, layout):
    from pxr import Sdf

    prim = stage.DefinePrim(path, "Scope")
    prim.ApplyAPI("ExprLayoutAPI")
    _set(prim, "expr:name", layout.name)
    _set(prim, "expr:pointNames", _vt("string", layout.point_names))
    _set(prim, "expr:triangles", _vt("int3", layout.triangles))
    _set(prim, "expr:collapsible", _vt("int", layout.collapsible))
    _set(prim, "expr:marginOutline", _vt("int", layout.margin_outline))
    _set(prim, "expr:marginScale", float(layout.margin_scale))
    if len(layout.contour_indices):
        _set(prim, "expr:contourIndices", _vt("int", layout.contour_indices))
        _set(prim, "expr:contourWeights", _vt("double", layout.contour_weights))
    _set(prim, "expr:outline", _vt("int", layout.outline))
    _set(prim, "expr:stable", _vt("int", layout.stable))
    _set(prim, "expr:pose", _vt("int", layout.pose))
    _set(prim, "expr:poseFallback", _vt("int", layout.pose_fallback))
    _set(prim, "expr:mirror", _vt("int", layout.mirror))
    if layout.vertex_ids is not None:
        _set(prim, "expr:vertexIds", _vt("int", layout.vertex_ids))
    if layout.reference is not None:
        _set(prim, "expr:reference", _vt("double2", layout.reference))
    _set(prim, "expr:naturalEdges", _vt("string", [f"{a}|{b}" for a, b in layout.natural_edges]))
    subs = sorted(layout.subsets)
    _set(prim, "expr:subsetNames", _vt("token", subs))
    _set(prim, "expr:subsetCounts", _vt("int", [len(layout.subsets[k]) for k in subs]))
    _set(prim, "expr:subsetIndices", _vt("int", np.concatenate([layout.subsets[k] for k in subs]) if subs else []))
    cors = sorted(layout.correspondences)
    _set(prim, "expr:correspondenceNames", _vt("token", cors))
    _set(prim, "expr:correspondenceCounts", _vt("int", [len(layout.correspondences[k]["indices"]) for k in cors]))
    _set(prim, "expr:correspondenceIndices",
         _vt("int", np.concatenate([layout.correspondences[k]["indices"] for k in cors]) if cors else []))
    _set(prim, "expr:derived", json.dumps(layout.derived, sort_keys=True) if layout.derived else "")
    regions = stage.DefinePrim(path.AppendChild("Regions"), "Scope")
    for i, r in enumerate(layout.regions):
        rp = stage.DefinePrim(regions.GetPath().AppendChild(_prim_name(r.name)), "Scope")
        rp.ApplyAPI("ExprRegionAPI")
        if _prim_name(r.name) != r.name:
            rp.SetCustomDataByKey("exprName", r.name)
        _set(rp, "expr:points", _vt("int", r.points))
        _set(rp, "expr:polygon", _vt("int", r.polygon))
        _set(rp, "expr:teeth", bool(r.teeth))
        for attr, arr in (("expr:anchors", r.anchors), ("expr:lowerAnchors", r.lower_anchors),
                          ("expr:split", r.split)):
            if len(arr):
                _set(rp, attr, _vt("int", arr))
        _set(rp, "expr:maskIndex", i + 1)
    return Sdf.Path(path)


def write_subject(subject, path):
    """Write ``subject`` as a component asset at ``path`` (``.usda`` or ``.usdc``).

    Images go beside it (``textures/``, ``maps/``, ``meshes/``), then the
    stage, each atomically. If any write fails, the files this call created
    are removed again (files it replaced are not restored: rebuild).
    """
    path = Path(path)
    created = []
    real_write_image = write_image

    def tracked_write_image(p, *a, **k):
        p = Path(p)
        if not p.exists():
            created.append(p)
        return real_write_image(p, *a, **k)

    try:
        return _write_subject(subject, path, tracked_write_image, created)
    except BaseException:
        for p in created:
            p.unlink(missing_ok=True)
        raise


def _write_subject(subject, path, write_image, created):
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom

    out_dir = path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    ext = ".png" if subject.source_bits == 8 else ".exr"
    bits = None if ext == ".png" else 32
    w, h = subject.size
    rel = {}
    names = [_prim_name(e.name) for e in subject.examples]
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
    rel_neutral = f"textures/_source_{_prim_name(subject.neutral)}{ext}"
    write_image(out_dir / rel_neutral, subject.neutral_image, bits=bits)
    write_image(out_dir / "maps/mask.png", subject.mask.astype(np.float64) / 65535.0, bits=16)
    write_image(out_dir / "maps/blend_weight.exr", subject.blend_weight.astype(np.float32), bits=32)
    ab = np.stack([subject.blend_a, subject.blend_b, np.zeros_like(subject.blend_a)], axis=2)
    write_image(out_dir / "maps/blend_regions.png", ab.astype(np.float64) / 65535.0, bits=16)
    mesh_rel = {}
    if subject.meshes:
        for e, pname in zip(subject.examples, names):
            mesh_rel[e.name] = f"meshes/{pname}.usdc"
            if not (out_dir / mesh_rel[e.name]).exists():
                created.append(out_dir / mesh_rel[e.name])
            write_mesh(out_dir / mesh_rel[e.name], subject.meshes["points"][e.name],
                        subject.meshes["face_vertex_counts"], subject.meshes["face_vertex_indices"])

    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    set_stage_units(stage)
    root = UsdGeom.Xform.Define(stage, "/Subject").GetPrim()
    stage.SetDefaultPrim(root)
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    root.ApplyAPI("ExprSubjectAPI")
    _set(root, "expr:layoutName", subject.layout.name)
    _set(root, "expr:imageSize", Gf.Vec2i(int(w), int(h)))
    _set(root, "expr:standard", _vt("double2", subject.standard))
    _set(root, "expr:neutral", subject.neutral)
    _set(root, "expr:neutralImage", Sdf.AssetPath("./" + rel_neutral))
    _set(root, "expr:mask", Sdf.AssetPath("./maps/mask.png"))
    _set(root, "expr:blendWeight", Sdf.AssetPath("./maps/blend_weight.exr"))
    _set(root, "expr:blendRegions", Sdf.AssetPath("./maps/blend_regions.png"))
    _set(root, "expr:trainingNeutral", _vt("double2", subject.training_neutral))
    _write_layout(stage, Sdf.Path("/Subject/Layout"), subject.layout)
    fs_root = stage.DefinePrim("/Subject/FeatureSets", "Scope")
    for fs in subject.layout.feature_sets:
        p = stage.DefinePrim(fs_root.GetPath().AppendChild(_prim_name(fs.name)), "Scope")
        p.ApplyAPI("ExprFeatureSetAPI")
        if _prim_name(fs.name) != fs.name:
            p.SetCustomDataByKey("exprName", fs.name)
        _set(p, "expr:level", int(fs.level))
        _set(p, "expr:points", _vt("int", fs.points))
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
        _set(p, "expr:role", e.role)
        _set(p, "expr:points", _vt("double2", e.points))
        _set(p, "expr:texture", Sdf.AssetPath("./" + rel[e.name]))
        if (e.name, "layers") in rel:
            _set(p, "expr:layerTexture", Sdf.AssetPath("./" + rel[e.name, "layers"]))
            _set(p, "expr:lowerLayerTexture", Sdf.AssetPath("./" + rel[e.name, "layers_lower"]))
        if e.points3d is not None:
            _set(p, "expr:points3d", _vt("double3", e.points3d))
        if e.name in mesh_rel:
            _set(p, "expr:mesh", Sdf.AssetPath("./" + mesh_rel[e.name]))
    if subject.camera:
        cam = subject.camera
        cp = UsdGeom.Camera.Define(stage, "/Subject/Camera")
        prim = cp.GetPrim()
        prim.ApplyAPI("ExprCameraAPI")
        _set(prim, "expr:intrinsics", Gf.Vec4d(cam["fx"], cam["fy"], cam["cx"], cam["cy"]))
        _set(prim, "expr:imageSize", Gf.Vec2i(int(cam["width"]), int(cam["height"])))
        _set(prim, "expr:worldToCamera", Gf.Matrix4d(*[float(v) for row in cam["world_to_camera"] for v in row]))
        prim.SetCustomDataByKey("exprConvention", str(cam.get("convention", "opencv: x right, y down, z forward")))
    return export_layer(layer, path)


def write_mesh(path, points, counts, indices, normals=None):
    """Write one ``Mesh`` at ``/Face`` (cm, Y up) atomically; the format follows the extension.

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
    if normals is not None:
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(normals, np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    export_layer(layer, path, "mesh layer")


# ------------------------------------------------------------------ USD reading

def _open_stage(path):
    return open_stage(path)


def stage_kind(path_or_stage):
    """'subject', 'driver', 'shot' or 'unknown' from the default prim's applied schemas."""
    stage = _open_stage(path_or_stage) if not hasattr(path_or_stage, "GetDefaultPrim") else path_or_stage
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


def _get(prim, name, default=None):
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return default
    return attr.Get()


def _ints(prim, name):
    v = _get(prim, name)
    return np.zeros(0, np.int64) if v is None else np.asarray(v, dtype=np.int64).reshape(-1)


def _asset(prim, name, base):
    v = _get(prim, name)
    if v is None or not v.path:
        return None
    return Path(v.resolvedPath) if v.resolvedPath else (base / v.path)


def _name(prim):
    return prim.GetCustomDataByKey("exprName") or prim.GetName()


def read_layout_prim(prim, source):
    """The :class:`Layout` recorded under a ``Layout`` prim (with its ``Regions`` children)."""
    from ..core.model import FeatureSet, Region

    if not prim or not prim.HasAPI("ExprLayoutAPI"):
        raise StageError(f"{source}: no Layout prim with ExprLayoutAPI")
    stage = prim.GetStage()
    names = list(_get(prim, "expr:pointNames", []))
    tris = _get(prim, "expr:triangles")
    regions = []
    reg_root = prim.GetChild("Regions")
    for rp in (reg_root.GetChildren() if reg_root else []):
        regions.append((int(_get(rp, "expr:maskIndex", 0)), Region(
            name=_name(rp), points=_ints(rp, "expr:points"), polygon=_ints(rp, "expr:polygon"),
            teeth=bool(_get(rp, "expr:teeth", False)), anchors=_ints(rp, "expr:anchors"),
            lower_anchors=_ints(rp, "expr:lowerAnchors"), split=_ints(rp, "expr:split"))))
    regions = [r for _, r in sorted(regions, key=lambda t: t[0])]
    fs_root = stage.GetPrimAtPath(prim.GetPath().GetParentPath().AppendChild("FeatureSets"))
    sets = [FeatureSet(name=_name(p), level=int(_get(p, "expr:level", 0)), points=_ints(p, "expr:points"))
            for p in (fs_root.GetChildren() if fs_root else [])]

    def grouped(names_attr, counts_attr, idx_attr):
        ks = list(_get(prim, names_attr, []))
        counts = _ints(prim, counts_attr)
        idx = _ints(prim, idx_attr)
        offs = np.concatenate([[0], np.cumsum(counts)])
        return {k: idx[offs[i]:offs[i + 1]] for i, k in enumerate(ks)}

    derived = _get(prim, "expr:derived", "")
    ref = _get(prim, "expr:reference")
    vids = _ints(prim, "expr:vertexIds")
    layout = Layout(
        name=_get(prim, "expr:name", ""), point_names=names,
        triangles=np.zeros((0, 3), np.int64) if tris is None else np.asarray(tris, np.int64).reshape(-1, 3),
        margin_outline=_ints(prim, "expr:marginOutline"), margin_scale=float(_get(prim, "expr:marginScale", 1.3)),
        regions=regions,
        natural_edges=[tuple(s.split("|", 1)) for s in _get(prim, "expr:naturalEdges", [])],
        feature_sets=sets,
        subsets=grouped("expr:subsetNames", "expr:subsetCounts", "expr:subsetIndices"),
        outline=_ints(prim, "expr:outline"), stable=_ints(prim, "expr:stable"), pose=_ints(prim, "expr:pose"),
        pose_fallback=_ints(prim, "expr:poseFallback"),
        mirror=_ints(prim, "expr:mirror"), vertex_ids=vids if vids.size else None,
        correspondences={k: {"indices": v} for k, v in grouped(
            "expr:correspondenceNames", "expr:correspondenceCounts", "expr:correspondenceIndices").items()},
        reference=None if ref is None else np.asarray(ref, np.float64),
        collapsible=_ints(prim, "expr:collapsible"),
        derived=json.loads(derived) if derived else None,
        contour_indices=_fours(_ints(prim, "expr:contourIndices"), "expr:contourIndices", source),
        contour_weights=_fours(np.asarray(_get(prim, "expr:contourWeights", []), np.float64), "expr:contourWeights",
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
    stage = _open_stage(path)
    root = stage.GetDefaultPrim()
    if not root or not root.HasAPI("ExprSubjectAPI"):
        raise StageError(f"{path}: the default prim is not a subject (needs ExprSubjectAPI on /Subject); "
                         f"is this a {stage_kind(stage)} stage?")
    base = Path(stage.GetRootLayer().realPath).parent
    layout = read_layout_prim(root.GetChild("Layout"), path)
    size = tuple(int(v) for v in _get(root, "expr:imageSize", (0, 0)))
    std = np.asarray(_get(root, "expr:standard", []), np.float64).reshape(-1, 2)

    def image(attr, required=True):
        p = _asset(root, attr, base)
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
            tp = _asset(p, "expr:texture", base)
            if tp is None:
                raise StageError(f"{path}: example {p.GetName()} has no expr:texture")
            tex = read_image(tp)
            lp = _asset(p, "expr:layerTexture", base)
            if lp is not None:
                lower = _asset(p, "expr:lowerLayerTexture", base)
                if lower is None:
                    raise StageError(f"{path}: example {p.GetName()} has expr:layerTexture but no "
                                     "expr:lowerLayerTexture; rebuild the subject")
                layer_tex = np.stack([read_image(lp, channels=4), read_image(lower, channels=4)])
        p3 = _get(p, "expr:points3d")
        name = _name(p)
        examples.append(Example(name=name, role=str(_get(p, "expr:role", "face")),
                                points=np.asarray(_get(p, "expr:points", []), np.float64).reshape(-1, 2),
                                texture=tex, layer_texture=layer_tex,
                                points3d=None if p3 is None or len(p3) == 0 else np.asarray(p3, np.float64)))
        mp = _asset(p, "expr:mesh", base)
        if mp is not None:
            if not mp.is_file():
                raise StageError(f"{path}: mesh {mp} of example {name} is missing")
            pts, counts, idx = _read_mesh(mp)
            mesh_points[name] = pts
            topo = topo or (counts, idx)
    fs_root = root.GetChild("FeatureSets")
    bases = {_name(p): b for p in (fs_root.GetChildren() if fs_root else []) if (b := _read_basis(p)) is not None}
    camera = None
    cam = root.GetChild("Camera")
    if cam and cam.HasAPI("ExprCameraAPI"):
        fx, fy, cx, cy = _get(cam, "expr:intrinsics")
        cw, ch = _get(cam, "expr:imageSize")
        m = _get(cam, "expr:worldToCamera")
        camera = {"width": int(cw), "height": int(ch), "fx": fx, "fy": fy, "cx": cx, "cy": cy,
                  "world_to_camera": [[float(m[i][j]) for j in range(4)] for i in range(4)],
                  "convention": cam.GetCustomDataByKey("exprConvention") or "opencv: x right, y down, z forward"}
    meshes = None
    if mesh_points:
        meshes = {"points": mesh_points, "face_vertex_counts": topo[0], "face_vertex_indices": topo[1],
                  "camera": camera}
    neutral = _get(root, "expr:neutral", "neutral")
    neutral_image = image("expr:neutralImage") if load_textures else None
    if neutral_image is not None:
        neutral_image = neutral_image[:, :, :3]
    bits = 8
    first = ex_root.GetChildren()[0] if examples else None
    tp = _asset(first, "expr:texture", base) if first is not None else None
    if tp is not None and tp.suffix.lower() == ".exr":
        bits = 32
    return Subject(layout=layout, size=size, standard=std, neutral=neutral, neutral_image=neutral_image,
                   examples=examples, mask=mask, blend_weight=r, blend_a=ab[:, :, 0], blend_b=ab[:, :, 1],
                   bases=bases, training_neutral=np.asarray(_get(root, "expr:trainingNeutral", []),
                                                            np.float64).reshape(-1, 2),
                   meshes=meshes, camera=camera, source_bits=bits, prior=_read_basis(root.GetChild("ShapePrior")))

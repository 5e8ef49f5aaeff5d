"""The raw input of a subject: folders of example photos and their feature points.

The format (DESIGN.md): a folder of example photos, each ``NAME.png|jpg|tif|exr``
beside ``NAME.json|pts|csv|npy``; ``teeth/`` holds open-mouth examples,
``training/`` points-only expressions for PCA, ``meshes/`` optional 3D
examples ``NAME.usdc`` (Mesh ``/Face``) and ``camera.json``. A held-out folder
has the same form as an examples folder.

Every reader checks what it reads (point count, NaN, points inside the image
give or take ``tolerances.POINTS_OFF_IMAGE_FRACTION`` for a face cropped by
the frame, one image size for all) and raises an :class:`~usdexpr.errors.InputError`
(or a subclass) naming the file.
"""

import json
from pathlib import Path

import numpy as np

from ..errors import ImageReadError, InputError, LayoutError, PointsFormatError
from .images import IMAGE_EXTENSIONS, image_bits, image_size, read_image
from .layouts import complete_points
from .points import POINTS_EXTENSIONS, check_points, read_points
from .subject import read_mesh

__all__ = ["MESH_EXTENSIONS", "find_examples", "read_heldout", "read_layout_points", "check_in_image",
           "read_example_set", "read_training_points", "read_meshes"]

#: Mesh file extensions looked for in ``--meshes``.
MESH_EXTENSIONS = (".usdc", ".usda", ".usd")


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


def read_photo(path):
    """An example or held-out photo, (H, W, 3) float32; an ImageReadError naming it when a pixel is NaN
    or infinite (an EXR can hold them; synthesis would composite them as black blocks)."""
    img = read_image(path)
    bad = ~np.isfinite(img).all(axis=2)
    if bad.any():
        y, x = np.argwhere(bad)[0]
        raise ImageReadError(f"{path}: {int(bad.sum())} pixels are NaN or infinite (first at x={int(x)}, y={int(y)}); "
                             "photos need finite pixel values")
    return img


def read_heldout(folder, layout, size):
    """The photos and points of a held-out folder, each checked against the subject's photo size.

    Parameters
    ----------
    folder : str or Path
    layout : Layout
    size : (int, int)
        (width, height) of the subject's photos.

    Returns
    -------
    list of (name, image (H, W, 3) float32, points (n, 2) float64)
    """
    out = []
    for name, pts_path, img_path in find_examples(folder, images=True):
        pts, _ = read_points(pts_path)
        check_points(pts[:, :2], pts_path, layout.n, image_size=size)
        img = read_photo(img_path)
        if (img.shape[1], img.shape[0]) != tuple(size):
            raise ImageReadError(f"{img_path}: is {img.shape[1]}x{img.shape[0]}, the subject's photos are "
                                 f"{size[0]}x{size[1]}")
        out.append((name, img, pts[:, :2]))
    if not out:
        raise InputError(f"{folder}: no held-out images")
    return out


def read_layout_points(path, layout, size=None):
    """One points file as the layout's points, derived points completed.

    Parameters
    ----------
    path : str or Path
    layout : Layout
    size : (int, int) or None
        (width, height) of the image the points are on: when given, the
        points must lie in it (:func:`check_in_image`).

    Returns
    -------
    (n, 2) float64
    """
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
    """``img`` (H, W, C) float32 resampled to ``size`` (width, height) by OpenImageIO's resize."""
    import OpenImageIO as oiio
    from OpenImageIO import ImageBuf, ImageBufAlgo

    h, w, c = img.shape
    buf = ImageBuf(oiio.ImageSpec(w, h, c, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, w, 0, h), img)
    out = ImageBufAlgo.resize(buf, roi=oiio.ROI(0, int(size[0]), 0, int(size[1]), 0, 1, 0, c))
    return np.asarray(out.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(int(size[1]), int(size[0]), c)


def read_example_set(folder, layout, role, target_size=None, size_ref=None):
    """Read one folder of example photos and their points, all of one image size.

    Parameters
    ----------
    folder : str or Path
    layout : Layout
    role : {'face', 'teeth'}
        Recorded in each item.
    target_size : (int, int) or None
        Resample the photos to (width, height), points scaled alike.
    size_ref : ((int, int), Path) or None
        The image size every photo must have and the photo that has it (from
        an earlier set); None: the folder's first photo sets it.

    Returns
    -------
    items : list of dict
        Per example, sorted by name: ``name``, ``role``, ``points`` (n, 2)
        float64, ``image`` (H, W, 3) float32, ``points_path``, ``image_path``
        and ``bits`` (the photo's bit depth).
    size_ref : ((int, int), Path)
        The photos' size before resampling and the photo that set it.
    """
    items = []
    for name, ppath, ipath in find_examples(folder):
        isize = image_size(ipath)
        if size_ref is None:
            size_ref = (isize, ipath)
        elif isize != size_ref[0]:
            w0, h0 = size_ref[0]
            raise ImageReadError(f"{ipath}: image is {isize[0]}x{isize[1]}, but {size_ref[1]} is {w0}x{h0}; "
                                 "every example and teeth image must have the same size")
        pts = read_layout_points(ppath, layout, isize)
        img = read_photo(ipath)
        if target_size is not None and tuple(target_size) != tuple(isize):
            sx, sy = target_size[0] / isize[0], target_size[1] / isize[1]
            pts = pts * np.array([sx, sy])
            img = _resize(img, target_size)
        items.append({"name": name, "role": role, "points": pts, "image": img, "points_path": ppath,
                      "image_path": ipath, "bits": image_bits(ipath)})
    return items, size_ref


def read_training_points(folder, layout):
    """The points files of a points-only folder (``training/``), sorted by name: list of (n, 2) float64."""
    return [read_layout_points(ppath, layout) for _, ppath, _ in find_examples(folder, images=False)]


def read_meshes(meshes_dir, layout, names):
    """The 3D example meshes of a ``meshes/`` folder, one per example, and its ``camera.json``.

    Parameters
    ----------
    meshes_dir : str or Path
    layout : Layout
        Must have mesh vertex ids.
    names : list of str
        The examples' names; each needs ``NAME.usdc|usda|usd``, all of one topology.

    Returns
    -------
    dict
        ``points`` (name -> (V, 3) float32), ``face_vertex_counts`` and
        ``face_vertex_indices`` (int32), ``camera`` (the camera file's dict or None).
    """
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
        pts, counts, idx = read_mesh(path)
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

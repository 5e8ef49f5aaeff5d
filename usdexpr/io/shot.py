"""Shot stages: the mapped performance as time-sampled USD (``usdexpr map`` writes them).

Layout (the team's "Shot stage" contract; THREED's ``render/shot.py`` reads it)::

    (timeCodesPerSecond = driver fps, startTimeCode, endTimeCode, upAxis = "Y",
     metersPerUnit = 0.01, defaultPrim = "Shot")
    def Xform "Shot"                       expr:subject, expr:driver (asset paths), expr:chunk (int2)
        def Camera "Camera"                frontal; the subject's camera when known (ExprCameraAPI:
                                           expr:intrinsics, expr:imageSize, expr:worldToCamera)
        def Xform "Head"                   time-sampled xformOp:translate, xformOp:orient, xformOp:scale
                                           time-sampled float4 expr:similarity = (a, b, tx, ty)
            def Mesh "Face"                subject's neutral face mesh (cm), or a card; primvars:st;
                                           time-sampled points/normals in 3D cases
        def Scope "Looks"
            def Material "Face"
                def Shader "Surface"       UsdPreviewSurface
                def Shader "Texture"       UsdUVTexture, time-sampled inputs:file @textures/face.####.png@
                def Shader "st"            UsdPrimvarReader_float2
        def Scope "Expression"             ExprShotExpressionAPI; time-sampled expr:points (float2[] subject-image points),
                                           expr:weights:<region> (float[] over expr:exampleNames,
                                           all examples, zeros for the other role), expr:regionNames

Time codes are the driver's frame numbers. ``expr:similarity`` is the
performer's 2D head similarity (eq. 8: performer neutral -> frame, performer
pixels). Without a 3D head pose (THREED passes one per frame), the Head's
xformOps carry the same motion moved into the subject's image (conjugated by
the performer-to-subject similarity) and lifted to 3D as a rotation about the
camera's optical axis, a uniform scale and a translation at the face's depth.

Writing streams: :class:`ShotWriter` opens one in-memory layer, each
:meth:`ShotWriter.write_frame` writes that frame's texture file (atomic) and
time samples, :meth:`ShotWriter.close` writes the stage last, atomically. A
chunk (``usdexpr map --frames A-B``) is the same kind of stage named
``shot.A-B.usda``; :func:`stitch` merges chunks into one shot stage by copying
their time samples (sublayers cannot combine time samples of one attribute:
the strongest layer with any samples wins, so a merge is needed).
"""

import os
import re
from pathlib import Path

import numpy as np

from .. import tolerances
from ..errors import InputError, StageError
from .atomic import atomic_path
from .images import write_image
from .movie import write_movie  # noqa: F401  (part of this module's API)
from .stages import export_layer, open_stage, set_stage_units

__all__ = ["ShotWriter", "card_camera", "similarity_to_matrix", "stitch", "chunk_path", "parse_frames",
           "read_shot", "describe_shot", "check_shot", "write_movie", "read_movie", "map_shot", "TEXTURE_PATTERN"]

#: Per-frame texture file names, relative to the texture folder.
TEXTURE_PATTERN = "face.{frame:04d}.png"

#: Height of the face card (cm) when the subject has no mesh.
CARD_HEIGHT_CM = 25.0


def parse_frames(spec):
    """Parse ``A-B`` (or ``A``) into ``(A, B)`` ints; :class:`InputError` when empty or malformed."""
    m = re.fullmatch(r"\s*(-?\d+)\s*(?:-\s*(-?\d+)\s*)?", str(spec))
    if not m:
        raise InputError(f"--frames {spec!r}: expected A-B (e.g. 1-48) or a single frame A")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    if b < a:
        raise InputError(f"--frames {spec!r} is an empty frame range (end {b} before start {a})")
    return a, b


def chunk_path(out, first, last):
    """``shot.usda`` -> ``shot.A-B.usda``: where a chunk of frames A..B is written."""
    out = Path(out)
    return out.with_name(f"{out.stem}.{first}-{last}{out.suffix}")


def card_camera(size):
    """A frontal pinhole camera (OpenCV convention) seeing the card of a ``(W, H)`` image exactly.

    The card lies in the world plane z = 0, image pixel (u, v) at
    ``((u - W/2) k, (H/2 - v) k, 0)`` with ``k = CARD_HEIGHT_CM / H`` cm per pixel.

    Returns
    -------
    dict
        Like ``meshes/camera.json``: width, height, fx, fy, cx, cy,
        world_to_camera (4x4 row-major), convention.
    """
    w, h = (int(v) for v in size)
    k = CARD_HEIGHT_CM / h
    f = 2.0 * max(w, h)  # a long lens: nearly orthographic
    dist = f * k  # then one pixel of the image is one pixel of the card
    w2c = np.diag([1.0, -1.0, -1.0, 1.0])
    w2c[2, 3] = dist
    return {"width": w, "height": h, "fx": f, "fy": f, "cx": w / 2.0, "cy": h / 2.0,
            "world_to_camera": w2c.tolist(), "convention": "opencv: x right, y down, z forward"}


def _card_geometry(size):
    w, h = size
    k = CARD_HEIGHT_CM / h
    uv = np.array([[0, h], [w, h], [w, 0], [0, 0]], dtype=np.float64)  # pixel corners, counter-clockwise in 3D
    pts = np.stack([(uv[:, 0] - w / 2) * k, (h / 2 - uv[:, 1]) * k, np.zeros(4)], axis=1)
    return pts, np.array([4], np.int32), np.array([0, 1, 2, 3], np.int32)


def project(camera, points):
    """Pixel coordinates of world points (V, 3) through an OpenCV-convention camera dict -> (V, 2).

    :func:`usdexpr.core.pose.project` with the dict's ``world_to_camera`` and intrinsics.
    """
    from ..core.pose import project as project_pose

    return project_pose(np.asarray(points, dtype=np.float64), np.asarray(camera["world_to_camera"], np.float64),
                        camera)


def similarity_to_matrix(sim, camera, pivot):
    """Lift an image-plane similarity to a 4x4 world transform (column-vector convention).

    The similarity ``u -> s R u + t`` (subject-image pixels) becomes, in camera
    coordinates, a rotation about the optical axis and a uniform scale about
    ``pivot`` followed by the translation that moves ``pivot``'s image the same
    way at ``pivot``'s depth.

    Parameters
    ----------
    sim : (a, b, tx, ty)
    camera : dict (OpenCV convention, see :func:`card_camera`)
    pivot : (3,) float64
        World point (the face's centre).

    Returns
    -------
    (4, 4) float64
    """
    a, b, tx, ty = (float(v) for v in sim)
    w2c = np.asarray(camera["world_to_camera"], dtype=np.float64)
    pc = w2c[:3, :3] @ pivot + w2c[:3, 3]
    c = project(camera, pivot[None])[0]
    c2 = np.array([a * c[0] - b * c[1] + tx, b * c[0] + a * c[1] + ty])
    shift = np.array([(c2[0] - c[0]) * pc[2] / camera["fx"], (c2[1] - c[1]) * pc[2] / camera["fy"], 0.0])
    L = np.array([[a, -b, 0.0], [b, a, 0.0], [0.0, 0.0, np.hypot(a, b)]])
    mc = np.eye(4)
    mc[:3, :3] = L
    mc[:3, 3] = pc + shift - L @ pc
    return np.linalg.inv(w2c) @ mc @ w2c


def usd_camera_from_opencv(camera, focal_length=50.0):
    """USD camera attributes for an OpenCV pinhole camera (the sample's ``camera.json``).

    Parameters
    ----------
    camera : mapping
        ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy`` (pixels) and
        ``world_to_camera`` (4x4 row-major, OpenCV axes).
    focal_length : float
        The focal length to author; apertures are scaled to match (only ratios matter).

    Returns
    -------
    dict
        ``focalLength``, ``horizontalAperture``, ``verticalAperture``,
        ``horizontalApertureOffset``, ``verticalApertureOffset`` (floats) and
        ``transform`` : (4, 4) float64 camera-to-world (column vectors, USD camera axes).
        Author ``transform.T`` as the camera's ``xformOp:transform`` (USD matrices are row-vector).
    """
    w, h = float(camera["width"]), float(camera["height"])
    fx, fy, cx, cy = (float(camera[k]) for k in ("fx", "fy", "cx", "cy"))
    w2c = np.asarray(camera.get("world_to_camera", np.eye(4)), dtype=np.float64).reshape(4, 4)
    h_ap, v_ap = focal_length * w / fx, focal_length * h / fy
    return {
        "focalLength": float(focal_length),
        "horizontalAperture": h_ap,
        "verticalAperture": v_ap,
        "horizontalApertureOffset": (w / 2.0 - cx) / w * h_ap,
        "verticalApertureOffset": (cy - h / 2.0) / h * v_ap,
        "transform": np.linalg.inv(np.diag([1.0, -1.0, -1.0, 1.0]) @ w2c),
    }


def _usd_camera(stage, path, camera):
    from pxr import Gf, Sdf, UsdGeom

    cam = UsdGeom.Camera.Define(stage, path)
    w, h = camera["width"], camera["height"]
    attrs = usd_camera_from_opencv(camera)
    cam.CreateFocalLengthAttr(attrs["focalLength"])
    cam.CreateHorizontalApertureAttr(attrs["horizontalAperture"])
    cam.CreateVerticalApertureAttr(attrs["verticalAperture"])
    cam.CreateHorizontalApertureOffsetAttr(attrs["horizontalApertureOffset"])
    cam.CreateVerticalApertureOffsetAttr(attrs["verticalApertureOffset"])
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 10000.0))
    w2c = np.asarray(camera["world_to_camera"], dtype=np.float64)
    UsdGeom.Xformable(cam).AddTransformOp().Set(Gf.Matrix4d(attrs["transform"].T.tolist()))
    prim = cam.GetPrim()
    custom = not _apply(prim, "ExprCameraAPI")
    prim.CreateAttribute("expr:intrinsics", Sdf.ValueTypeNames.Double4, custom=custom).Set(
        Gf.Vec4d(float(camera["fx"]), float(camera["fy"]), float(camera["cx"]), float(camera["cy"])))
    prim.CreateAttribute("expr:imageSize", Sdf.ValueTypeNames.Int2, custom=custom).Set(Gf.Vec2i(int(w), int(h)))
    prim.CreateAttribute("expr:worldToCamera", Sdf.ValueTypeNames.Matrix4d, custom=custom).Set(
        Gf.Matrix4d(w2c.tolist()))
    return cam


def _apply(prim, api):
    """Apply a registered ``schemas/`` API schema; False when the plugin is not registered."""
    from pxr import Usd

    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(api) is None:
        return False
    prim.ApplyAPI(api)
    return True


class ShotWriter:
    """Stream a shot stage frame by frame; the stage file is written last, atomically.

    Parameters
    ----------
    path : str or Path
        The stage to write (``shot.usda`` or a chunk ``shot.A-B.usda``).
    size : (int, int)
        (width, height) of the subject's images.
    fps : float
    frames : (int, int)
        First and last time code this stage covers.
    region_names : list of str
    example_names : list of str
        The subject's examples (face and teeth, ``subject.examples`` order):
        the order of every region's weight array (zeros for the other role).
    texture_dir : str or Path or None
        Where per-frame textures go (default ``textures/`` beside ``path``).
        Asset paths in the stage are relative to the stage when possible.
    camera : dict or None
        OpenCV-convention camera of the subject (``meshes/camera.json``);
        None uses :func:`card_camera`.
    mesh : dict or None
        ``{"points": (V, 3), "face_vertex_counts": (f,), "face_vertex_indices": (c,)}``
        in cm (the subject's neutral face); None writes a card.
    subject, driver : str or None
        Recorded as asset paths on ``/Shot``.
    chunk : (int, int) or None
        Recorded as ``expr:chunk`` when the stage is one chunk of a shot.
    """

    def __init__(self, path, size, fps, frames, region_names, example_names,
                 texture_dir=None, camera=None, mesh=None, subject=None, driver=None, chunk=None):
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self.texture_dir = Path(texture_dir) if texture_dir is not None else self.path.parent / "textures"
        self.region_names = list(region_names)
        self.camera = camera if camera is not None else card_camera(self.size)
        self.written = []
        first, last = (int(v) for v in frames)
        _check_writable(self.path.parent)
        _check_writable(self.texture_dir)
        self.layer = Sdf.Layer.CreateAnonymous(".usda")
        st = self.stage = Usd.Stage.Open(self.layer)
        st.SetTimeCodesPerSecond(float(fps))
        st.SetFramesPerSecond(float(fps))
        st.SetStartTimeCode(first)
        st.SetEndTimeCode(last)
        set_stage_units(st)
        shot = UsdGeom.Xform.Define(st, "/Shot").GetPrim()
        st.SetDefaultPrim(shot)
        Usd.ModelAPI(shot).SetKind("assembly")
        for name, value in (("expr:subject", subject), ("expr:driver", driver)):
            if value is not None:
                shot.CreateAttribute(name, Sdf.ValueTypeNames.Asset, custom=True,
                                     variability=Sdf.VariabilityUniform).Set(Sdf.AssetPath(self._rel(value)))
        if chunk is not None:
            shot.CreateAttribute("expr:chunk", Sdf.ValueTypeNames.Int2, custom=True,
                                 variability=Sdf.VariabilityUniform).Set(Gf.Vec2i(int(chunk[0]), int(chunk[1])))
        _usd_camera(st, "/Shot/Camera", self.camera)

        head = UsdGeom.Xform.Define(st, "/Shot/Head")
        self.op_t = head.AddTranslateOp()
        self.op_r = head.AddOrientOp()
        self.op_s = head.AddScaleOp()
        self.sim_attr = head.GetPrim().CreateAttribute("expr:similarity", Sdf.ValueTypeNames.Float4, custom=True)

        face = UsdGeom.Mesh.Define(st, "/Shot/Head/Face")
        if mesh is None:
            pts, counts, idx = _card_geometry(self.size)
            self.is_card = True
        else:
            pts = np.asarray(mesh["points"], dtype=np.float64)
            counts = np.asarray(mesh["face_vertex_counts"], dtype=np.int32)
            idx = np.asarray(mesh["face_vertex_indices"], dtype=np.int32)
            self.is_card = False
        self.pivot = pts.mean(axis=0) if self.is_card else pts[np.unique(idx)].mean(axis=0)
        uv = project(self.camera, pts)
        stc = np.stack([uv[:, 0] / self.size[0], 1.0 - uv[:, 1] / self.size[1]], axis=1)
        face.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
        face.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
        face.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx))
        face.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        face.CreateDoubleSidedAttr(True)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        face.CreateExtentAttr(Vt.Vec3fArray([tuple(map(float, lo)), tuple(map(float, hi))]))
        pv = UsdGeom.PrimvarsAPI(face).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                    UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec2fArray.FromNumpy(stc.astype(np.float32)))
        self.face = face
        self.points_attr = face.GetPointsAttr()
        self.normals_attr = None

        mat = UsdShade.Material.Define(st, "/Shot/Looks/Face")
        surf = UsdShade.Shader.Define(st, "/Shot/Looks/Face/Surface")
        surf.CreateIdAttr("UsdPreviewSurface")
        surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
        surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
        reader = UsdShade.Shader.Define(st, "/Shot/Looks/Face/st")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        tex = UsdShade.Shader.Define(st, "/Shot/Looks/Face/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
        mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(face.GetPrim()).Bind(mat)
        self.file_attr = tex.CreateInput("file", Sdf.ValueTypeNames.Asset).GetAttr()

        expr = st.DefinePrim("/Shot/Expression", "Scope")
        U = Sdf.VariabilityUniform
        schema = _apply(expr, "ExprShotExpressionAPI")
        expr.CreateAttribute("expr:exampleNames", Sdf.ValueTypeNames.StringArray, custom=not schema).Set(
            Vt.StringArray(list(example_names)))
        if subject is not None:
            expr.CreateAttribute("expr:subject", Sdf.ValueTypeNames.String, custom=not schema).Set(
                self._rel(subject))
        expr.CreateAttribute("expr:regionNames", Sdf.ValueTypeNames.StringArray, custom=True,
                             variability=U).Set(Vt.StringArray(self.region_names))
        self.expr_points = expr.CreateAttribute("expr:points", Sdf.ValueTypeNames.Float2Array, custom=not schema)
        self.weight_attrs = {r: expr.CreateAttribute(f"expr:weights:{r}", Sdf.ValueTypeNames.FloatArray, custom=True)
                             for r in self.region_names}
        self.closed = False

    def _rel(self, p):
        p = Path(p).resolve()
        try:
            return Path(os.path.relpath(p, self.path.parent.resolve())).as_posix()
        except ValueError:
            return p.as_posix()

    def write_frame(self, frame, image, points, weights, similarity, head_xform=None, subject_similarity=None,
                    mesh_points=None, mesh_normals=None):
        """Write one frame: its texture file and its time samples.

        Parameters
        ----------
        frame : int
            Time code (driver frame number).
        image : (H, W, 3) float32
            The synthesized subject image (written to ``textures/face.####.png``).
        points : (n, 2) float64
            The frame's subject-image feature points.
        weights : dict str -> (m,) float64
            Per region name.
        similarity : (4,) float64
            The performer's 2D head similarity (a, b, tx, ty).
        head_xform : (4, 4) float64 or None
            A 3D head transform (column-vector convention, world units cm),
            e.g. THREED's head pose; overrides the 2D-derived xformOps.
        subject_similarity : (4,) float64 or None
            The head motion in subject-image pixels, lifted to the xformOps
            when ``head_xform`` is None (identity when both are None).
        mesh_points : (V, 3) float64 or None
            Per-frame face mesh points (3D synthesis); time-samples ``points``.
        mesh_normals : (V, 3) float64 or None
        """
        from pxr import Gf, Sdf, Usd, Vt

        if self.closed:
            raise StageError(f"{self.path}: shot already closed")
        t = Usd.TimeCode(int(frame))
        tex_path = self.texture_dir / TEXTURE_PATTERN.format(frame=int(frame))
        write_image(tex_path, image)
        self.written.append(tex_path)
        self.file_attr.Set(Sdf.AssetPath(self._rel(tex_path)), t)
        self.expr_points.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32)), t)
        for r in self.region_names:
            self.weight_attrs[r].Set(Vt.FloatArray.FromNumpy(np.asarray(weights[r], dtype=np.float32)), t)
        self.sim_attr.Set(Gf.Vec4f(*(float(v) for v in similarity)), t)
        if head_xform is None:
            sim = subject_similarity if subject_similarity is not None else (1.0, 0.0, 0.0, 0.0)
            head_xform = similarity_to_matrix(sim, self.camera, self.pivot)
        xf = Gf.Transform(Gf.Matrix4d(np.asarray(head_xform, dtype=np.float64).T.tolist()))
        self.op_t.Set(xf.GetTranslation(), t)
        q = xf.GetRotation().GetQuat()
        self.op_r.Set(Gf.Quatf(float(q.GetReal()), Gf.Vec3f(q.GetImaginary())), t)
        self.op_s.Set(Gf.Vec3f(xf.GetScale()), t)
        if mesh_points is not None:
            self.points_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(mesh_points, dtype=np.float32)), t)
        if mesh_normals is not None:
            if self.normals_attr is None:
                self.normals_attr = self.face.CreateNormalsAttr()
                self.face.SetNormalsInterpolation("vertex")
            self.normals_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(mesh_normals, dtype=np.float32)), t)

    def close(self):
        """Write the stage file (atomically, last)."""
        if self.closed:
            return self.path
        export_layer(self.layer, self.path, "shot stage")
        self.closed = True
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        self.closed = True
        return False


def _check_writable(folder):
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(folder / ".usdexpr-write-test") as tmp:
            tmp.write_bytes(b"")
        (folder / ".usdexpr-write-test").unlink()
    except OSError as exc:
        raise InputError(f"{folder}: output folder is not writable ({exc.strerror or exc})") from None


# ---------------------------------------------------------------- reading, stitching, checks


def _open(path):
    stage = open_stage(path, "shot stage")
    if not stage.GetPrimAtPath("/Shot/Expression"):
        raise StageError(f"{path}: not a shot stage (no /Shot/Expression); make one with `usdexpr map`")
    return stage


def read_shot(path):
    """Read a shot stage's time-sampled data.

    Returns
    -------
    dict
        ``frames`` (F,) int64 time codes, ``points`` (F, n, 2), ``similarity`` (F, 4),
        ``weights`` {region: (F, m)}, ``textures`` list of absolute paths,
        ``fps``, ``example_names``, ``region_names``, ``xforms`` (F, 4, 4) head transforms.
    """
    from pxr import Usd, UsdGeom

    path = Path(path)
    stage = _open(path)
    expr = stage.GetPrimAtPath("/Shot/Expression")
    pa = expr.GetAttribute("expr:points")
    times = [int(round(t)) for t in pa.GetTimeSamples()]
    regions = list(expr.GetAttribute("expr:regionNames").Get() or [])
    head = stage.GetPrimAtPath("/Shot/Head")
    sim = head.GetAttribute("expr:similarity")
    tex = stage.GetPrimAtPath("/Shot/Looks/Face/Texture").GetAttribute("inputs:file")
    xfc = UsdGeom.Xformable(head)
    out = {
        "frames": np.array(times, dtype=np.int64),
        "points": np.array([np.asarray(pa.Get(Usd.TimeCode(t)), dtype=np.float64) for t in times]),
        "similarity": np.array([tuple(sim.Get(Usd.TimeCode(t))) for t in times], dtype=np.float64).reshape(-1, 4),
        "weights": {r: np.array([np.asarray(expr.GetAttribute(f"expr:weights:{r}").Get(Usd.TimeCode(t)))
                                 for t in times]) for r in regions},
        "textures": [tex.Get(Usd.TimeCode(t)).resolvedPath or
                     str((path.parent / tex.Get(Usd.TimeCode(t)).path).resolve()) for t in times],
        "texture_paths": [tex.Get(Usd.TimeCode(t)).path for t in times],
        "xforms": np.array([np.array(xfc.ComputeLocalToWorldTransform(Usd.TimeCode(t))).T for t in times]),
        "fps": float(stage.GetTimeCodesPerSecond()),
        "start": stage.GetStartTimeCode(), "end": stage.GetEndTimeCode(),
        "region_names": regions,
        "example_names": list(expr.GetAttribute("expr:exampleNames").Get() or []),
    }
    return out


def stitch(chunks, out, allow_gaps=False):
    """Merge chunk stages (``usdexpr map --frames A-B``) into one shot stage, atomically.

    The first chunk gives the static scene; every time-sampled attribute of
    every chunk is copied into it. Chunks must share fps, regions and
    examples, and must not overlap; the result's start/end are the union.

    Parameters
    ----------
    chunks : list of str or Path
    out : str or Path

    Returns
    -------
    dict with ``frames`` (count), ``start``, ``end``, ``gaps`` (list of missing frames).
    """
    from pxr import Sdf

    chunks = [Path(c) for c in chunks]
    if not chunks:
        raise InputError(f"{out}: no chunks to stitch (expected files like {chunk_path(out, 1, 48).name})")
    out = Path(out)
    infos = []
    for c in chunks:
        _open(c)
        layer = Sdf.Layer.FindOrOpen(str(c))
        if c.resolve().parent != out.resolve().parent:
            raise InputError(f"{c}: chunks must be in the same folder as {out} so relative texture paths still "
                             "resolve")
        infos.append((layer.startTimeCode, layer.endTimeCode, c, layer))
    infos.sort(key=lambda x: (x[0], x[1]))
    for (s0, e0, c0, _), (s1, e1, c1, _) in zip(infos, infos[1:]):
        if s1 <= e0:
            raise InputError(f"chunks {c0.name} ({s0:g}-{e0:g}) and {c1.name} ({s1:g}-{e1:g}) overlap")
    base_layer = infos[0][3]
    ref = read_shot(infos[0][2])
    merged = Sdf.Layer.CreateAnonymous(".usda")
    merged.TransferContent(base_layer)
    for _, _, c, layer in infos[1:]:
        other = read_shot(c)
        for key in ("fps", "region_names", "example_names"):
            if other[key] != ref[key]:
                raise InputError(f"{c}: {key} {other[key]!r} differs from {infos[0][2].name}'s {ref[key]!r}; "
                                 "chunks of one shot must come from one subject and driver")
        _copy_time_samples(layer, merged)
    merged.startTimeCode = infos[0][0]
    merged.endTimeCode = max(i[1] for i in infos)
    prim = merged.GetPrimAtPath("/Shot")
    if prim and "expr:chunk" in prim.properties:
        prim.RemoveProperty(prim.properties["expr:chunk"])
    frames = sorted({int(t) for t in merged.ListAllTimeSamples()})
    gaps = sorted(set(range(int(merged.startTimeCode), int(merged.endTimeCode) + 1)) - set(frames))
    if gaps and not allow_gaps:
        raise InputError(f"{out}: frames {gaps[0]}..{gaps[-1]} ({len(gaps)} frames) are in no chunk; "
                         "map the missing range or pass --allow-gaps")
    export_layer(merged, out, "stitched shot stage")
    return {"frames": len(frames), "start": int(merged.startTimeCode), "end": int(merged.endTimeCode),
            "gaps": gaps, "chunks": [i[2].name for i in infos]}


def _copy_time_samples(src, dst):
    """Copy every time sample of every attribute of ``src`` into ``dst`` (which has the same prims)."""
    from pxr import Sdf

    def visit(path):
        if not path.IsPropertyPath():
            return
        spec = src.GetAttributeAtPath(path)
        if spec is None or src.GetNumTimeSamplesForPath(path) == 0:
            return
        if dst.GetAttributeAtPath(path) is None:
            raise StageError(f"{src.identifier}: attribute {path} is not in the first chunk")
        for t in src.ListTimeSamplesForPath(path):
            dst.SetTimeSample(path, t, src.QueryTimeSample(path, t))

    src.Traverse(Sdf.Path.absoluteRootPath, visit)


def describe_shot(path):
    """A short human description of a shot stage (list of str lines), for ``usdexpr inspect``."""
    s = read_shot(path)
    n = len(s["frames"])
    lines = [f"shot stage {path}",
             f"  frames: {n} ({s['start']:g}-{s['end']:g}) at {s['fps']:g} fps",
             f"  regions: {len(s['region_names'])} ({', '.join(s['region_names'])})",
             f"  examples: {len(s['example_names'])} ({', '.join(s['example_names'][:8])}"
             + (" ..." if len(s["example_names"]) > 8 else "") + ")",
             f"  points per frame: {s['points'].shape[1] if n else 0}",
             f"  textures: {s['texture_paths'][0] if n else '-'} .. {s['texture_paths'][-1] if n else '-'}"]
    if n:
        scale = np.hypot(s["similarity"][:, 0], s["similarity"][:, 1])
        ang = np.degrees(np.arctan2(s["similarity"][:, 1], s["similarity"][:, 0]))
        lines.append(f"  head similarity: scale {scale.min():.3f}..{scale.max():.3f}, "
                     f"rotation {ang.min():.1f}..{ang.max():.1f} deg")
    return lines


def check_shot(path, subject=None):
    """Validate a shot stage; collect every finding.

    Checks: frames sampled for every time code start..end, texture files
    exist, weights are convex (>= 0, sum 1 within 1e-4) per region and
    match the example counts, points are finite, and, with ``subject``, the
    point count and region names match it.

    Returns
    -------
    list of (severity, message)
    """
    try:
        s = read_shot(path)
    except StageError as exc:
        return [("error", str(exc))]
    out = []
    frames = s["frames"]
    if len(frames) == 0:
        return [("error", f"{path}: the shot has no frames")]
    missing = sorted(set(range(int(s["start"]), int(s["end"]) + 1)) - set(frames.tolist()))
    if missing:
        out.append(("error", f"{path}: {len(missing)} frames between start and end have no samples "
                             f"(first: {missing[0]}); stitch every chunk"))
    absent = [p for p in s["textures"] if not Path(p).is_file()]
    if absent:
        out.append(("error", f"{path}: {len(absent)} texture files are missing (first: {absent[0]})"))
    if not np.isfinite(s["points"]).all():
        out.append(("error", f"{path}: expr:points has NaN or infinite values"))
    for r, w in s["weights"].items():
        m = len(s["example_names"])
        if w.ndim != 2 or w.shape[1] != m:
            out.append(("error", f"{path}: expr:weights:{r} has {w.shape[-1] if w.ndim == 2 else '?'} weights, "
                                 f"expected {m} (one per example)"))
            continue
        if (w < -1e-6).any() or np.abs(w.sum(axis=1) - 1).max() > 1e-4:  # float32 samples
            out.append(("error", f"{path}: expr:weights:{r} are not convex (negative or not summing to 1)"))
    if subject is not None:
        if s["points"].shape[1] != subject.layout.n:
            out.append(("error", f"{path}: {s['points'].shape[1]} points per frame, the subject's layout has "
                                 f"{subject.layout.n}"))
        names = [r.name for r in subject.layout.regions]
        if sorted(names) != sorted(s["region_names"]):
            out.append(("error", f"{path}: regions {s['region_names']} differ from the subject's {names}"))
    return out


def read_movie(path):
    """Decode a movie to (F, H, W, 3) uint8 (for tests and measurements; small movies only)."""
    import subprocess

    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    probe = subprocess.run([exe, "-i", str(path)], capture_output=True, text=True)
    m = re.search(r"Video:.*?(\d{2,5})x(\d{2,5})", probe.stderr)
    if not m:
        raise StageError(f"{path}: not a readable movie")
    w, h = int(m.group(1)), int(m.group(2))
    raw = subprocess.run([exe, "-loglevel", "error", "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, h, w, 3)


# ---------------------------------------------------------------- the map pipeline


def subject_mesh(subject):
    """The subject's neutral face mesh and camera for the shot, or (None, None) for a card.

    Returns
    -------
    mesh : dict or None
        ``points`` (V, 3) cm, ``face_vertex_counts``, ``face_vertex_indices``.
    camera : dict or None
        OpenCV-convention camera (``meshes/camera.json``) when the subject records one.
    """
    meshes = subject.meshes
    camera = getattr(subject, "camera", None) or (meshes or {}).get("camera")
    if not meshes:
        return None, None
    pts = meshes.get("points", {}).get(subject.neutral)
    if pts is None or camera is None or "face_vertex_counts" not in meshes:
        return None, None
    return ({"points": np.asarray(pts, dtype=np.float64), "face_vertex_counts": meshes["face_vertex_counts"],
             "face_vertex_indices": meshes["face_vertex_indices"]}, camera)


def frame_selection(track, frames):
    """0-based indices of the driver frames in ``frames`` = (A, B) (all when None); errors when empty."""
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    if frames is None:
        return np.arange(len(nums))
    a, b = frames
    if b < a:
        raise InputError(f"--frames {a}-{b} is an empty frame range")
    sel = np.flatnonzero((nums >= a) & (nums <= b))
    if len(sel) == 0:
        raise InputError(f"--frames {a}-{b} selects no frame of the driver; valid: {int(nums[0])}-{int(nums[-1])}")
    if a < nums[0] or b > nums[-1]:
        raise InputError(f"--frames {a}-{b} reaches outside the driver's frames; valid: "
                         f"{int(nums[0])}-{int(nums[-1])}")
    return sel


def check_compatible(subject, track):
    """Raise :class:`LayoutError` unless the driver's layout and indices fit the subject."""
    from ..errors import LayoutError

    lay = subject.layout
    if track.layout and track.layout != lay.name:
        raise LayoutError(f"{track.source}: the driver drives layout {track.layout!r} but the subject's layout is "
                          f"{lay.name!r}; re-import the track with `usdexpr import-curves SOURCE --layout {lay.name}`")
    if len(track.indices) and (track.indices.min() < 0 or track.indices.max() >= lay.n):
        raise LayoutError(f"{track.source}: driver point index {int(track.indices.max())} is outside layout "
                          f"{lay.name!r} (valid: 0..{lay.n - 1})")
    if track.neutral_points is None:
        raise StageError(f"{track.source}: the driver has no performer neutral; re-import it with --neutral-frame K")


def map_shot(subject, track, out, frames=None, smooth=0.0, texture_dir=None, subject_path=None,
             driver_path=None, progress=None, frame_hook=None, method="usdexpr", max_iter=None, tol=None,
             repair=True, inference="hierarchical", prior_noise=tolerances.PRIOR_NOISE_PX2,
             locality=tolerances.QP_LOCALITY, interpolation="cubic"):
    """Map a driver onto a subject and write the shot stage (or one chunk of it).

    Per frame: motion compensation and expression mapping
    (:func:`usdexpr.core.mapping.map_expression`, computed for the whole
    driver so smoothing and results do not depend on chunking), motion
    propagation to all points (:func:`usdexpr.core.propagation.propagate`)
    when the driver tracks a subset, synthesis
    (:class:`usdexpr.core.synthesis.Synthesizer`), then the texture and time
    samples (:class:`ShotWriter`). Only one frame's image is held at a time.

    Parameters
    ----------
    subject : Subject
        With textures.
    track : usdexpr.io.trackers.Track
        From :func:`usdexpr.io.driver.read_driver`.
    out : str or Path
        The shot stage; with ``frames`` the chunk :func:`chunk_path` ``(out, A, B)``.
    frames : (int, int) or None
    smooth : float
        Gaussian sigma in frames (sec. 14.1); 0 = none.
    texture_dir : str or Path or None
    progress : callable or None
        Wraps the frame iterator (e.g. ``lambda it, n: tqdm(it, total=n)``).
    frame_hook : callable or None
        ``frame_hook(frame_number, points, synthesis_result, mapping_row) -> dict`` with any
        of ``head_xform`` (4, 4), ``mesh_points`` (V, 3), ``mesh_normals`` (V, 3)
        passed to :meth:`ShotWriter.write_frame` (THREED's 3D head pose and mesh).
    method : {'usdexpr', 'global', 'warp_only'}
        Synthesis method (baselines for comparisons).
    repair : bool
        Repair folded triangles of the mapped geometry (:func:`usdexpr.core.mapping.unfold`).
    inference : {'hierarchical', 'prior'}
        How a tracked subset is completed: the paper's propagation, or the
        subject's shape prior (:func:`usdexpr.core.propagation.prior_fit`, with
        ``prior_noise`` px^2 of observation noise).
    locality : float
        The convex weights' locality term (:class:`usdexpr.core.synthesis.Synthesizer`); 0 is eq. 2.
    interpolation : {'cubic', 'linear'}
        The warp's sampling (:class:`usdexpr.core.synthesis.Synthesizer`).

    Returns
    -------
    dict
        ``path``, ``frames`` (count), ``first``, ``last``, ``folded_frames``
        (frames whose mapped geometry had a folded non-collapsible triangle,
        before repair), ``left_folded`` (frames still folded as written),
        ``scale``, ``rotation_deg``, ``propagated`` (bool), ``seconds``.
    """
    import time

    from ..core.mapping import map_expression, unfold
    from ..core.similarity import compose_similarity, invert_similarity, similarity
    from ..core.synthesis import Synthesizer
    from ..core.warp import folded_triangles

    t0 = time.perf_counter()
    check_compatible(subject, track)
    sel = frame_selection(track, frames)
    lay = subject.layout
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    first, last = int(nums[sel[0]]), int(nums[sel[-1]])
    path = chunk_path(out, first, last) if frames is not None else Path(out)
    neutral = np.asarray(subject.example(subject.neutral).points, dtype=np.float64)
    res = map_expression(track.frames, track.indices, track.neutral_points, neutral, lay.stable, smooth)
    # performer -> subject similarity A (on the rows used), to carry the head motion into the subject's image
    A = similarity(np.asarray(track.neutral_points)[res.rows, :2], neutral[track.indices[res.rows]])
    A_inv = invert_similarity(A)
    full_set = len(track.indices) == lay.n and np.array_equal(np.sort(track.indices), np.arange(lay.n))
    if not full_set and inference == "prior":
        from ..core.propagation import prior_fit
        from .subject import require_prior

        require_prior(subject, subject_path or "the subject")
    elif not full_set:
        from ..core.propagation import MotionPropagation

        propagator = MotionPropagation(lay, subject.bases)
        kw = {}
        if max_iter is not None:
            kw["max_iter"] = max_iter
        if tol is not None:
            kw["tol"] = tol
    syn = Synthesizer(subject, locality=locality, interpolation=interpolation)
    mesh, camera = subject_mesh(subject)
    ref = lay.with_margin(np.asarray(subject.standard, dtype=np.float64))
    collapsible = set(np.asarray(lay.collapsible, dtype=np.int64).tolist())
    folded_frames = left_folded = 0
    writer = ShotWriter(path, subject.size, track.fps, (first, last), [r.name for r in lay.regions],
                        syn.example_names, texture_dir=texture_dir, camera=camera, mesh=mesh,
                        subject=subject_path, driver=driver_path,
                        chunk=(first, last) if frames is not None else None)
    it = progress(sel, len(sel)) if progress is not None else sel
    for f in it:
        pts = neutral.copy()
        if full_set:
            pts[track.indices] = res.points[f]
        elif inference == "prior":
            pts = neutral + prior_fit(track.indices, res.displacements[f], subject.prior, float(prior_noise))
            pts[track.indices] = res.points[f]
        else:
            pr = propagator.run(track.indices, res.displacements[f], **kw)
            pts = neutral + pr.disp
            pts[track.indices] = res.points[f]
        folded = set(folded_triangles(lay.with_margin(pts), lay.triangles, ref).tolist()) - collapsible
        folded_frames += bool(folded)
        if folded and repair:
            pts, _ = unfold(pts, neutral, lay, ref)
            folded = set(folded_triangles(lay.with_margin(pts), lay.triangles, ref).tolist()) - collapsible
        left_folded += bool(folded)
        out_res = syn.synthesize(pts, method=method)
        extra = frame_hook(int(nums[f]), pts, out_res, f) if frame_hook is not None else None
        subj_sim = compose_similarity(compose_similarity(A_inv, res.similarity[f]), A)
        writer.write_frame(int(nums[f]), out_res.image, pts, out_res.weights, res.similarity[f],
                           subject_similarity=subj_sim, **(extra or {}))
        del out_res
    writer.close()
    return {"path": path, "frames": len(sel), "first": first, "last": last, "folded_frames": folded_frames,
            "left_folded": left_folded,
            "scale": res.scale, "rotation_deg": float(np.degrees(res.rotation)), "propagated": not full_set,
            "seconds": time.perf_counter() - t0}

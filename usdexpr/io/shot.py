"""Shot stages: the mapped performance as time-sampled USD (``usdexpr map`` writes them).

Layout (the shot stage contract; ``usdexpr.render.shot`` reads it). ``shot.usda``
is a readable text layer without a single time sample or large array; it
sublayers ``shot.frames.usdc`` (crate: every time sample of its frames) and,
when there is one-off bulk, ``shot.data.usdc`` (crate: the UsdSkel rig, a face
the subject does not provide; the chunks of one shot share it)::

    (timeCodesPerSecond = driver fps, startTimeCode, endTimeCode, upAxis = "Y",
     metersPerUnit = 0.01, defaultPrim = "Shot", subLayers = [shot.frames.usdc, shot.data.usdc])
    def Xform "Shot"                       kind assembly, assetInfo (name, identifier, version);
                                           expr:driver (asset path), expr:textureFormat, expr:chunk (int2)
        def Camera "Camera"                frontal; the subject's camera when known (ExprCameraAPI:
                                           expr:intrinsics, expr:imageSize, expr:worldToCamera)
        def Xform "Head"                   references @subject.usda@</Subject/Geom> (the face's topology,
                                           rest points, normals, st); time-sampled xformOp:translate,
                                           xformOp:orient, xformOp:scale, float4 expr:similarity = (a, b, tx, ty)
            over "Face"                    bound to /Shot/Looks/Face (a subject without /Subject/Geom:
                                           the mesh or card itself, in shot.data.usdc)
        (with ``map --mesh``, "Head" is a SkelRoot: Skeleton, SkelAnimation with time-sampled
         blendShapeWeights, and "Face" bound to one sparse BlendShape per region and example,
         see usdexpr.io.skel)
        def Scope "Looks"
            def Material "Face"            usdexpr.io.facegeom.define_material
                def Shader "Surface"       UsdPreviewSurface
                def Shader "Texture"       UsdUVTexture, time-sampled inputs:file @textures/face.####.png@
                                           (or .exr: half-float linear, sourceColorSpace raw)
                def Shader "st"            UsdPrimvarReader_float2
        def Scope "Expression"             ExprShotExpressionAPI; time-sampled expr:points (float2[] subject-image points),
                                           expr:weights:<region> (float[] over expr:exampleNames,
                                           all examples, zeros for the other role), expr:regionNames

On a 3D face the per-frame texture is the rest mesh's
(:class:`usdexpr.core.texturespace.TextureSpace`): read where the frame's
(deformed) mesh projects, the texels the subject's camera does not see
filled with the skin around them, so neither the backdrop nor a second pair
of lips shows when the head turns or the face deforms.

Time codes are the driver's frame numbers. ``expr:similarity`` is the
performer's 2D head similarity (eq. 8: performer neutral -> frame, performer
pixels). Without a 3D head pose (``map --head-pose 3d`` gives one per frame),
the Head's xformOps carry the same motion moved into the subject's image
(conjugated by the performer-to-subject similarity) and lifted to 3D as a
rotation about the camera's optical axis, a uniform scale and a translation at
the face's depth (:func:`usdexpr.core.camera.similarity_to_matrix`).

Writing streams, as one transaction (:class:`usdexpr.io.transaction.Transaction`):
:class:`ShotWriter` opens in-memory layers, each :meth:`ShotWriter.write_frame`
writes that frame's texture into a hidden staging folder and its time samples,
and :meth:`ShotWriter.close` writes the layers under staging names and switches
everything in (the textures' folder, the crate layers, the stage last), then
removes the files the previous stage at that path used and the new one does
not (never a file another stage in the folder uses). Given a ``run`` (what
``usdexpr map`` writes: :func:`usdexpr.pipeline.map.run_id`, a hash of its
inputs), a stage's textures are a folder of their own,
``textures/STEM.RUN/face.####.png``, so a run that is interrupted or fails
leaves the previous stage and its textures whole, the chunks of one shot never
share a texture file, and the same inputs give the same names and bytes. A
chunk (``usdexpr map --frames SPEC``) is the same kind of stage named
``shot.A-B.usda`` after its first and last frame; it holds exactly the frames
SPEC lists (``1-48x2`` gives ``shot.1-47.usda`` with 24 frames) in its own
``shot.A-B.frames.usdc``.

:func:`stitch` makes one shot of the chunks in one of two ways:

* value clips (the default): ``shot.usda`` sublayers ``shot.topology.usda``
  (the first chunk's text layer without its frames layer) and carries, on ``/Shot``, the
  ``clips`` metadata naming every chunk's frames layer as a clip, which frames each one
  answers for (``active``, one entry per run of consecutive frames from one
  chunk), an identity time mapping and ``shot.manifest.usda`` (the
  time-sampled attributes). The time samples stay in the chunks, so a chunk
  that is mapped again is seen by the shot without stitching again.
* ``flatten=True``: a stage independent of the chunks, every chunk's time
  samples copied into its own frames layer (sublayers cannot combine time
  samples of one attribute: the strongest layer with any samples wins, so a
  merge is needed).

Both give the same value for every attribute at every frame.
"""

import os
import re
from pathlib import Path

import numpy as np

from ..core.blendshapes import apply_blend_shapes
from ..core.camera import card_camera, project, similarity_to_matrix, usd_camera_from_opencv
from ..core.texturespace import srgb_to_linear
from ..errors import InputError, OutputError, StageError
from .atomic import atomic_path
from .crate import content_version, move_bulk, set_asset_info, timed_like
from .facegeom import COLOR_SPACES, author_face_mesh, card_face, define_material, face_texture_space
from .images import BackgroundWriter, write_image
from .skel import BlendShapeRig
from .stages import export_layer, open_stage, set_stage_units
from .subject import GEOM_PATH
from .transaction import Transaction, collect, sibling_stage_files, stage_files

__all__ = ["ShotWriter", "stitch", "chunk_path", "clip_files", "find_chunks", "parse_frames", "parse_frame_list",
           "FRAME_LIST_FORMS", "chunk_frames", "read_shot", "describe_shot", "shot_summary", "check_shot",
           "TEXTURE_PATTERN", "TEXTURE_FORMATS", "TEXTURE_PNG_COMPRESSION", "texture_pattern", "shot_frames_path",
           "shot_data_path"]

#: Per-frame texture file names, relative to the texture folder (PNG, the default format).
TEXTURE_PATTERN = "face.{frame:04d}.png"

#: The per-frame texture formats: 8-bit sRGB PNG for review, half-float linear EXR for compositing.
TEXTURE_FORMATS = ("png", "exr")

#: The per-frame PNG textures' compression (:func:`usdexpr.io.images.write_image`): zlib's run-length
#: strategy with the Average row filter on every row, 0.6x the encode time of libpng's adaptive filters
#: for 4% more bytes on the 600x800 sample (``docs/measurements.md``); the pixels are the same.
TEXTURE_PNG_COMPRESSION = "rle-avg"


def texture_pattern(texture_format="png"):
    """The per-frame texture file name pattern of a format (``face.{frame:04d}.png`` / ``.exr``)."""
    if texture_format not in TEXTURE_FORMATS:
        raise InputError(f"--texture-format {texture_format!r}; valid: {', '.join(TEXTURE_FORMATS)}")
    return f"face.{{frame:04d}}.{texture_format}"


def shot_frames_path(path):
    """``shot.usda`` -> ``shot.frames.usdc``: the crate layer with a shot's (or chunk's) time samples."""
    path = Path(path)
    return path.with_name(f"{path.stem}.frames.usdc")


def shot_data_path(path):
    """``shot.usda`` -> ``shot.data.usdc``: a shot's one-off bulk (the UsdSkel rig), shared by its chunks."""
    path = Path(path)
    return path.with_name(f"{path.stem}.data.usdc")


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


#: The forms :func:`parse_frame_list` accepts, for messages.
FRAME_LIST_FORMS = ("A, A-B, A-BxN, A:B, A:BxN (N: every Nth frame), and lists of these joined by commas "
                    "(1-48x2,50,60:72)")

_FRAME_ITEM = re.compile(r"\s*(-?\d+)\s*(?:([-:])\s*(-?\d+)\s*(?:[x:]\s*(\d+)\s*)?)?")


def parse_frame_list(spec):
    """Parse a render farm's frame list into the sorted, unique frame numbers it names.

    Items are joined by commas; each is ``A`` (one frame), ``A-B`` or ``A:B``
    (A..B inclusive) or ``A-BxN`` / ``A:BxN`` (every Nth frame from A up to B;
    ``A-B:N``, Open Job Description's spelling, is the same). ``1-48x2,50``
    is 1, 3, ..., 47, 50.

    Parameters
    ----------
    spec : str

    Returns
    -------
    list of int
        Sorted, without repeats, at least one frame.

    Raises
    ------
    InputError
        ``spec`` is empty or malformed, a range ends before it starts, or a step is 0; the
        message names the item and :data:`FRAME_LIST_FORMS`.
    """
    text = str(spec)
    frames = set()
    for item in text.split(","):
        m = _FRAME_ITEM.fullmatch(item)
        if not m:
            raise InputError(f"--frames {text!r}: {item.strip()!r} is not a frame list item; valid: {FRAME_LIST_FORMS}")
        a = int(m.group(1))
        b = int(m.group(3)) if m.group(3) is not None else a
        step = int(m.group(4)) if m.group(4) is not None else 1
        if b < a:
            raise InputError(f"--frames {text!r}: {item.strip()!r} is an empty range (end {b} before start {a}); "
                             f"valid: {FRAME_LIST_FORMS}")
        if step < 1:
            raise InputError(f"--frames {text!r}: {item.strip()!r} has step {step}; valid: a step N >= 1 "
                             f"({FRAME_LIST_FORMS})")
        frames.update(range(a, b + 1, step))
    return sorted(frames)


def chunk_path(out, first, last):
    """``shot.usda`` -> ``shot.A-B.usda``: where a chunk of frames A..B is written."""
    out = Path(out)
    return out.with_name(f"{out.stem}.{first}-{last}{out.suffix}")


def clip_files(out):
    """The two files a value-clip shot ``out`` writes beside it: ``(OUT.topology.usda, OUT.manifest.usda)``."""
    out = Path(out)
    return out.with_name(f"{out.stem}.topology{out.suffix}"), out.with_name(f"{out.stem}.manifest{out.suffix}")


def find_chunks(out):
    """The chunk stages ``OUT.A-B.usda`` beside ``out``, ordered by their first frame (list of Path)."""
    out = Path(out)
    pat = re.compile(re.escape(out.stem) + r"\.(-?\d+)-(-?\d+)" + re.escape(out.suffix) + "$")
    found = [p for p in out.parent.glob(f"{out.stem}.*{out.suffix}") if pat.match(p.name)]
    return sorted(found, key=lambda p: int(pat.match(p.name).group(1)))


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
    """Stream a shot stage frame by frame; the stage's files are written last, atomically.

    The stage is a readable text layer over two crate layers (see the module
    docstring): ``<stage>.frames.usdc`` holds every time sample of its frames,
    the shared ``data_path`` the one-off bulk (the UsdSkel rig, a face not
    referenced from the subject).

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
    subject : str or Path or None
        The subject asset. When it has the viewable face (``/Subject/Geom``,
        :data:`usdexpr.io.subject.GEOM_PATH`), ``/Shot/Head`` references it
        for the face's topology, rest points, normals and ``st``; otherwise
        the face is written into the shot's data layer.
    driver : str or Path or None
        Recorded as the asset path ``expr:driver`` on ``/Shot``.
    chunk : (int, int) or None
        Recorded as ``expr:chunk`` when the stage is one chunk of a shot.
    blend_shapes : list of usdexpr.core.blendshapes.BlendShape or None
        With ``mesh``: ``/Shot/Head`` becomes a SkelRoot and the face mesh is
        bound to these blend shapes (:class:`usdexpr.io.skel.BlendShapeRig`),
        driven by each frame's ``blend_shape_weights``.
    data_path : str or Path or None
        The shared crate layer (default :func:`shot_data_path` of ``path``);
        the chunks of one shot share their shot's.
    texture_format : {'png', 'exr'}
        Per-frame textures as 8-bit sRGB PNG (review) or half-float linear
        EXR (compositing); recorded as the texture's ``inputs:sourceColorSpace``
        (``sRGB`` / ``raw``) and ``expr:textureFormat`` on ``/Shot``.
    name : str or None
        ``assetInfo`` name of the shot (default: the stage's stem up to its first dot).
    run : str or None
        Put the textures in a folder of this run's own, ``texture_dir / STEM.RUN``
        (see the module docstring); None names them ``texture_dir / face.####.png``.
    texture_workers : int
        Threads that make and encode the frames' textures (:class:`usdexpr.io.images.BackgroundWriter`);
        at most ``texture_workers + 1`` frames are queued. The files do not depend on the count.

    Nothing is written where the previous result lies until :meth:`close`;
    :meth:`abort` (or leaving a ``with`` block by an exception) removes what
    was staged.
    """

    def __init__(self, path, size, fps, frames, region_names, example_names,
                 texture_dir=None, camera=None, mesh=None, subject=None, driver=None, chunk=None,
                 blend_shapes=None, data_path=None, texture_format="png", name=None, run=None,
                 texture_workers=1):
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

        if texture_format not in TEXTURE_FORMATS:
            raise InputError(f"--texture-format {texture_format!r}; valid: {', '.join(TEXTURE_FORMATS)}")
        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self.texture_dir = Path(texture_dir) if texture_dir is not None else self.path.parent / "textures"
        self.texture_format = texture_format
        self.region_names = list(region_names)
        self.camera = camera if camera is not None else card_camera(self.size)
        self.name = name or self.path.name.split(".")[0]
        self.written = []
        # textures are made and written on worker threads, at most texture_workers + 1 frames behind
        workers = max(1, int(texture_workers))
        self._textures = BackgroundWriter(workers=workers, max_pending=workers + 1)
        if run is not None and not re.fullmatch(r"[0-9A-Za-z_-]+", str(run)):
            raise InputError(f"{self.path}: run {run!r}; valid: letters, digits, '_' and '-'")
        self.run = None if run is None else str(run)
        first, last = (int(v) for v in frames)
        self.tx = Transaction("shot stage")
        try:
            _check_writable(self.path.parent, self.tx)
            _check_writable(self.texture_dir, self.tx)
            self._staging = self.tx.stage_folder(self.texture_dir, self.path.stem)
        except BaseException:
            self.tx.rollback()
            raise
        if blend_shapes is not None and mesh is None:
            raise StageError(f"{self.path}: blend shapes need the subject's face mesh")
        self.layer = Sdf.Layer.CreateAnonymous(".usda")
        self.frames_layer = Sdf.Layer.CreateAnonymous(".usdc")
        self.data_layer = Sdf.Layer.CreateAnonymous(".usdc")
        self.layer.subLayerPaths.append(self.frames_layer.identifier)
        self.layer.subLayerPaths.append(self.data_layer.identifier)
        self.data_path = Path(data_path) if data_path is not None else shot_data_path(self.path)
        st = self.stage = Usd.Stage.Open(self.layer)
        st.SetEditTarget(self.layer)
        st.SetTimeCodesPerSecond(float(fps))
        st.SetFramesPerSecond(float(fps))
        for layer in (self.frames_layer, self.data_layer):   # sublayers of another rate would be retimed
            timed_like(layer, self.layer)
        st.SetStartTimeCode(first)
        st.SetEndTimeCode(last)
        set_stage_units(st)
        shot = UsdGeom.Xform.Define(st, "/Shot").GetPrim()
        st.SetDefaultPrim(shot)
        Usd.ModelAPI(shot).SetKind("assembly")
        if driver is not None:
            shot.CreateAttribute("expr:driver", Sdf.ValueTypeNames.Asset, custom=True,
                                 variability=Sdf.VariabilityUniform).Set(Sdf.AssetPath(self._rel(driver)))
        shot.CreateAttribute("expr:textureFormat", Sdf.ValueTypeNames.Token, custom=True,
                             variability=Sdf.VariabilityUniform).Set(texture_format)
        if chunk is not None:
            shot.CreateAttribute("expr:chunk", Sdf.ValueTypeNames.Int2, custom=True,
                                 variability=Sdf.VariabilityUniform).Set(Gf.Vec2i(int(chunk[0]), int(chunk[1])))
        _usd_camera(st, "/Shot/Camera", self.camera)

        head = (UsdSkel.Root if blend_shapes is not None else UsdGeom.Xform).Define(st, "/Shot/Head")
        self.op_t = head.AddTranslateOp()
        self.op_r = head.AddOrientOp()
        self.op_s = head.AddScaleOp()
        self.sim_attr = head.GetPrim().CreateAttribute("expr:similarity", Sdf.ValueTypeNames.Float4, custom=True)

        if mesh is None:
            pts, counts, idx, stc, normals = card_face(self.size)
            self.space = None
        else:
            pts = np.asarray(mesh["points"], dtype=np.float64)
            counts = np.asarray(mesh["face_vertex_counts"], dtype=np.int32)
            idx = np.asarray(mesh["face_vertex_indices"], dtype=np.int32)
            self.space, stc, normals = face_texture_space(pts, counts, idx, self.camera, self.size)
        self.is_card = mesh is None
        self.rest = pts
        self.pivot = pts.mean(axis=0) if self.is_card else pts[np.unique(idx)].mean(axis=0)
        self.subject_ref = _subject_face_reference(subject, self.rest) if subject is not None else None
        if self.subject_ref is not None:
            face = UsdGeom.Mesh(st.OverridePrim("/Shot/Head/Face"))
        else:
            face = UsdGeom.Mesh.Define(st, "/Shot/Head/Face")
            with Usd.EditContext(st, self.data_layer):
                author_face_mesh(face, pts, counts, idx, stc, normals)
        self.face = face
        self.points_attr = face.GetPointsAttr()
        self.normals_attr = None
        self.rig = None
        self.shapes = blend_shapes
        if blend_shapes:
            with Usd.EditContext(st, self.data_layer):
                self.rig = BlendShapeRig(st, "/Shot/Head", "/Shot/Head/Face", blend_shapes)

        UsdGeom.Scope.Define(st, "/Shot/Looks")
        mat, self.file_attr = define_material(st, "/Shot/Looks/Face", COLOR_SPACES[f".{texture_format}"])
        UsdShade.MaterialBindingAPI.Apply(face.GetPrim()).Bind(mat)

        expr = UsdGeom.Scope.Define(st, "/Shot/Expression").GetPrim()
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

    def run_folder(self):
        """Where the textures are once :meth:`close` has committed them: ``texture_dir``, or with a ``run``
        ``texture_dir / STEM.RUN``."""
        if self.run is None:
            return self.texture_dir
        return self.texture_dir / f"{self.path.stem}.{self.run}"

    def texture_path(self, frame):
        """Where frame ``frame``'s texture is once the stage is committed (``.../face.####.png`` or ``.exr``)."""
        return self.run_folder() / texture_pattern(self.texture_format).format(frame=int(frame))

    def write_frame(self, frame, image, points, weights, similarity, head_xform=None, subject_similarity=None,
                    mesh_points=None, mesh_normals=None, blend_shape_weights=None):
        """Write one frame: its texture file and its time samples (into the frames layer).

        Parameters
        ----------
        frame : int
            Time code (driver frame number).
        image : (H, W, 3) float32
            The synthesized subject image. On a 3D face it is written as the
            rest mesh's texture (:meth:`usdexpr.core.texturespace.TextureSpace.apply`):
            read where the frame's deformed mesh projects, skin beyond the face.
        points : (n, 2) float64
            The frame's subject-image feature points.
        weights : dict str -> (m,) float64
            Per region name.
        similarity : (4,) float64
            The performer's 2D head similarity (a, b, tx, ty).
        head_xform : (4, 4) float64 or None
            A 3D head transform (column-vector convention, world units cm),
            e.g. the estimated 3D head pose; overrides the 2D-derived xformOps.
        subject_similarity : (4,) float64 or None
            The head motion in subject-image pixels, lifted to the xformOps
            when ``head_xform`` is None (identity when both are None).
        mesh_points : (V, 3) float64 or None
            Per-frame face mesh points (a point cache); time-samples ``points``.
        mesh_normals : (V, 3) float64 or None
        blend_shape_weights : (K,) float64 or None
            The frame's weight of each blend shape (with ``blend_shapes``).
        """
        from pxr import Gf, Sdf, Usd, Vt

        if self.closed:
            raise StageError(f"{self.path}: shot already closed")
        if blend_shape_weights is not None and self.rig is None:
            raise StageError(f"{self.path}: blend-shape weights for a shot written without blend shapes")
        t = Usd.TimeCode(int(frame))
        tex_path = self.texture_path(frame)
        deformed = None
        if mesh_points is not None:
            deformed = np.asarray(mesh_points, dtype=np.float64)
        elif blend_shape_weights is not None:
            deformed = apply_blend_shapes(self.rest, self.shapes, blend_shape_weights)
        # the texture is made and encoded on the writer's thread while the caller synthesizes the next frame
        self._textures.submit(self._write_texture, self._staging / tex_path.name, image, deformed)
        self.written.append(tex_path)
        with Usd.EditContext(self.stage, self.frames_layer):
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
            if blend_shape_weights is not None:
                self.rig.write_frame(int(frame), blend_shape_weights)
            if mesh_normals is not None:
                if self.normals_attr is None:
                    self.normals_attr = self.face.CreateNormalsAttr()
                    self.face.SetNormalsInterpolation("vertex")
                self.normals_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(mesh_normals, dtype=np.float32)),
                                      t)

    def _write_texture(self, path, image, deformed):
        """Make one frame's texture file (run on the background writer's thread; see :meth:`write_frame`)."""
        if self.space is not None:
            image = self.space.apply(image, None if deformed is None else project(self.camera, deformed))
        if self.texture_format == "exr":
            write_image(path, srgb_to_linear(image))
        else:
            write_image(path, image, compression=TEXTURE_PNG_COMPRESSION)

    def close(self):
        """Write the stage's files as one transaction and switch them in; returns the stage's path.

        The textures' folder, the data layer, the frames layer and the stage
        (last) are committed together (:meth:`usdexpr.io.transaction.Transaction.commit`);
        then the files the previous stage at ``path`` used that the new one does
        not are removed (not those another stage in the folder uses).
        ``written`` lists the texture files (where they are once committed).
        """
        if self.closed:
            return self.path
        try:
            with self.tx:
                self._textures.close()   # every frame's texture written; the first error is raised
                self._commit()
        finally:
            self._textures.close(abort=True)
            self.closed = True
            self.stage = None
        return self.path

    def abort(self):
        """Give up the stage: remove everything staged; the previous stage and its files stay as they were."""
        if not self.closed:
            self.closed = True
            self.stage = None
            self._textures.close(abort=True)   # no texture is written into the staging folder after this
            self.tx.rollback()

    def _commit(self):
        from pxr import Sdf

        self.tx.place(self._staging, self.run_folder())
        self.stage = None
        layer = self.layer
        move_bulk(layer, self.data_layer)
        if self.subject_ref is not None:
            layer.GetPrimAtPath("/Shot/Head").referenceList.Prepend(
                Sdf.Reference(self._rel(self.subject_ref), GEOM_PATH))
        frames_path = shot_frames_path(self.path)
        subs = [f"./{frames_path.name}"]
        if self.data_layer.pseudoRoot.nameChildren:
            export_layer(self.data_layer, self.tx.stage(self.data_path), "shot's data layer", shown=self.data_path)
            subs.append(self._rel(self.data_path) if self.data_path.parent != self.path.parent
                        else f"./{self.data_path.name}")
        export_layer(self.frames_layer, self.tx.stage(frames_path), "shot's frames layer", shown=frames_path)
        layer.subLayerPaths.clear()
        for s in subs:
            layer.subLayerPaths.append(s)
        set_asset_info(layer, self.name, f"./{self.path.name}", content_version(layer, self.frames_layer))
        export_layer(layer, self.tx.stage(self.path), "shot stage", shown=self.path)
        commit_stage(self.tx, self.path, owned=_shot_owned(self.path, self.texture_dir))

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def _shot_owned(path, texture_dir=None):
    """Which files a shot stage at ``path`` owns: its own layers (``STEM.*`` beside it) and texture files
    (in ``texture_dir``, default ``textures/`` beside it, and the folders in it)."""
    path = Path(os.path.abspath(path))
    tex = Path(os.path.abspath(texture_dir if texture_dir is not None else path.parent / "textures"))
    stem = path.stem

    def owned(p):
        p = Path(p)
        if p.parent == path.parent:
            return p.name.startswith(f"{stem}.") and p.suffix in (".usda", ".usdc", ".usd")
        return p.parent == tex or p.parent.parent == tex

    return owned


def commit_stage(tx, path, owned, shared=None):
    """Commit ``tx`` whose last staged file is the stage ``path``, then remove what the previous stage used
    and the new one does not.

    Parameters
    ----------
    tx : usdexpr.io.transaction.Transaction
    path : Path
    owned : callable Path -> bool
        The files this stage may remove (its own).
    shared : Path or None
        A folder of other stages whose files are kept (default: ``path``'s folder).

    Returns
    -------
    list of Path
        The files removed.
    """
    path = Path(path)
    old = stage_files(path)
    tx.commit()
    if not old:
        return []
    gone = {p for p in old - stage_files(path) if owned(p)}
    if not gone:
        return []
    # another stage in the folder may use them (a flattened shot uses its chunks' textures); the
    # previous stage's own layers are not such stages
    keep = sibling_stage_files(shared if shared is not None else path.parent, exclude=old | {path})
    return collect(gone, set(), owned, keep)


def _subject_face_reference(subject, rest):
    """The subject asset to reference for the face, when it has one matching ``rest``; else None."""
    path = Path(subject)
    if not path.is_file():
        return None
    try:
        stage = open_stage(path, "subject asset")
    except StageError:
        return None
    prim = stage.GetPrimAtPath(f"{GEOM_PATH}/Face")
    if not prim:
        return None
    pts = prim.GetAttribute("points").Get()
    if pts is None or len(pts) != len(rest) or not np.allclose(np.asarray(pts, np.float64), rest, atol=1e-5):
        return None
    return path


def _check_writable(folder, tx=None):
    folder = Path(folder)
    try:
        if tx is not None:
            try:
                tx.mkdir(folder)
            except OutputError:
                raise NotADirectoryError(f"cannot create {folder}") from None
        else:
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


#: The attribute whose time samples are a chunk's frames.
_FRAMES_ATTR = "/Shot/Expression.expr:points"


def _frames_layer(layer):
    """The layer holding a shot stage's time samples: its ``*.frames.usdc`` sublayer, else the layer itself."""
    from pxr import Sdf

    for sub in layer.subLayerPaths:
        if sub.endswith(".frames.usdc"):
            found = Sdf.Layer.FindOrOpenRelativeToLayer(layer, sub)
            if found is not None:
                return found
    return layer


def chunk_frames(layer):
    """The frames (sorted list of int) a shot or chunk layer (``Sdf.Layer``) has samples for.

    The samples are looked up in the layer's frames layer (:func:`shot_frames_path`) when it has one.
    """
    from pxr import Sdf

    layer = _frames_layer(layer)
    return [int(round(t)) for t in layer.ListTimeSamplesForPath(Sdf.Path(_FRAMES_ATTR))]


def _names(stage, attr):
    a = stage.GetPrimAtPath("/Shot/Expression").GetAttribute(attr)
    v = a.Get() if a else None
    return None if v is None else list(v)


def _chunk_infos(chunks, out):
    """Open and check the chunks of one shot; [(frames, path, layer, frames layer)] ordered by first frame."""
    from pxr import Sdf

    out = Path(out)
    infos = []
    for c in chunks:
        stage = _open(c)
        if c.resolve().parent != out.resolve().parent:
            raise InputError(f"{c}: chunks must be in the same folder as {out} so relative texture paths still "
                             "resolve")
        layer = Sdf.Layer.FindOrOpen(str(c))
        frames = chunk_frames(layer)
        if not frames:
            raise InputError(f"{c}: the chunk has no frames (no samples of expr:points); map it again")
        infos.append((frames, c, layer, _frames_layer(layer),
                      (_names(stage, "expr:regionNames"), _names(stage, "expr:exampleNames"))))
    infos.sort(key=lambda x: (x[0][0], x[0][-1]))
    seen = {}
    for frames, c, *_ in infos:
        for f in frames:
            if f in seen:
                raise InputError(f"chunks {seen[f].name} and {c.name} overlap: both hold frame {f}; "
                                 "valid: chunks with no frame in common")
            seen[f] = c
    first = infos[0]
    for frames, c, layer, _, names in infos[1:]:
        checks = (("fps", layer.timeCodesPerSecond, first[2].timeCodesPerSecond),
                  ("region_names", names[0], first[4][0]), ("example_names", names[1], first[4][1]))
        for key, value, ref in checks:
            if value != ref:
                raise InputError(f"{c}: {key} {value!r} differs from {first[1].name}'s {ref!r}; "
                                 "chunks of one shot must come from one subject and driver")
    return [info[:4] for info in infos]


def _strip_chunk(layer):
    prim = layer.GetPrimAtPath("/Shot")
    if prim and "expr:chunk" in prim.properties:
        prim.RemoveProperty(prim.properties["expr:chunk"])


def _clip_runs(infos):
    """``[(first frame of a run, clip index)]``: where the chunk that answers for the frames changes."""
    owner = sorted((f, k) for k, (frames, *_) in enumerate(infos) for f in frames)
    runs = []
    for f, k in owner:
        if not runs or runs[-1][1] != k:
            runs.append((f, k))
    return runs


def _top_copy(base, out, frames_name, start, end):
    """A copy of a chunk's top layer for the shot ``out``: its frames sublayer swapped (or dropped when
    ``frames_name`` is None), no ``expr:chunk``, the shot's frame range and assetInfo identifier."""
    from pxr import Sdf

    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(base)
    subs = [s for s in layer.subLayerPaths if not s.endswith(".frames.usdc")]
    layer.subLayerPaths.clear()
    for s in ([f"./{frames_name}"] if frames_name else []) + subs:
        layer.subLayerPaths.append(s)
    _clear_time_samples(layer)
    _strip_chunk(layer)
    layer.startTimeCode, layer.endTimeCode = start, end
    spec = layer.GetPrimAtPath("/Shot")
    if spec is not None and spec.assetInfo:
        info = dict(spec.assetInfo)
        info["identifier"] = Sdf.AssetPath(f"./{Path(out).name}")
        spec.assetInfo = info
    return layer


def stitch(chunks, out, allow_gaps=False, flatten=False):
    """Assemble chunk stages (``usdexpr map --frames SPEC``) into one shot stage.

    Chunks must share fps, regions and examples and hold no frame in common
    (interleaved chunks such as ``1-47x2`` and ``2-48x2`` are fine); the
    shot's start/end are the first and last frame of any chunk. The files
    are one transaction (:func:`commit_stage`): staged, switched in with the
    shot stage last, then the files the previous ``out`` used and this one
    does not are removed (never a chunk's).

    Parameters
    ----------
    chunks : list of str or Path
        In the folder of ``out`` (their texture paths are relative to it).
    out : str or Path
    allow_gaps : bool
        Accept frames between start and end that no chunk holds.
    flatten : bool
        Write a stage independent of the chunks, every time sample copied
        into its own frames layer (see the module docstring), instead of a
        value-clip stage.

    Returns
    -------
    dict
        ``frames`` (count), ``start``, ``end``, ``gaps`` (list of missing frames),
        ``chunks`` (file names, by first frame), ``mode`` ('clips' or 'flatten'),
        ``written`` (the files written, shot stage last).
    """
    from pxr import Sdf, Usd, Vt

    chunks = [Path(c) for c in chunks]
    out = Path(out)
    if not chunks:
        raise InputError(f"{out}: no chunks to stitch (expected files like {chunk_path(out, 1, 48).name})")
    if out.resolve() in {c.resolve() for c in chunks}:
        raise InputError(f"{out}: the shot stage to write is one of the chunks; valid: another file name")
    infos = _chunk_infos(chunks, out)
    frames = sorted(f for fr, *_ in infos for f in fr)
    start, end = frames[0], frames[-1]
    gaps = sorted(set(range(start, end + 1)) - set(frames))
    if gaps and not allow_gaps:
        raise InputError(f"{out}: frames {gaps[0]}..{gaps[-1]} ({len(gaps)} frames) are in no chunk; "
                         "map the missing frames or pass --allow-gaps")
    base = infos[0][2]
    result = {"frames": len(frames), "start": start, "end": end, "gaps": gaps,
              "chunks": [c.name for _, c, *_ in infos], "mode": "flatten" if flatten else "clips"}
    if flatten:
        frames_path = shot_frames_path(out)
        merged = Sdf.Layer.CreateAnonymous(".usdc")
        merged.TransferContent(infos[0][3])
        timed_like(merged, base)
        for *_, flayer in infos[1:]:
            _copy_time_samples(flayer, merged)
        top = _top_copy(base, out, frames_path.name, start, end)
        with Transaction("stitched shot stage") as tx:
            export_layer(merged, tx.stage(frames_path), "stitched shot's frames layer", shown=frames_path)
            export_layer(top, tx.stage(out), "stitched shot stage", shown=out)
            commit_stage(tx, out, owned=_stitch_owned(out))
        result["written"] = [frames_path, out]
        return result
    topo_path, manifest_path = clip_files(out)
    topology = _top_copy(base, out, None, start, end)
    manifest = Usd.ClipsAPI.GenerateClipManifestFromLayers([flayer for *_, flayer in infos], Sdf.Path("/Shot"))
    root = Sdf.Layer.CreateAnonymous(".usda")
    for key in ("defaultPrim", "timeCodesPerSecond", "framesPerSecond"):
        setattr(root, key, getattr(base, key))
    for key in ("upAxis", "metersPerUnit"):
        if base.pseudoRoot.HasInfo(key):
            root.pseudoRoot.SetInfo(key, base.pseudoRoot.GetInfo(key))
    root.startTimeCode, root.endTimeCode = start, end
    root.subLayerPaths.append(f"./{topo_path.name}")
    # The clips metadata (UsdClipsAPI's "default" clip set), authored on the layer: a stage opened on an
    # anonymous layer could not resolve the relative paths. The clips are the chunks' frames layers.
    shot = Sdf.CreatePrimInLayer(root, "/Shot")
    shot.specifier = Sdf.SpecifierOver
    shot.SetInfo("clips", {"default": {
        "assetPaths": Sdf.AssetPathArray([f"./{Path(flayer.realPath).name}" for *_, flayer in infos]),
        "primPath": "/Shot",
        "active": Vt.Vec2dArray([(float(f), float(k)) for f, k in _clip_runs(infos)]),
        "times": Vt.Vec2dArray([(float(start), float(start)), (float(end), float(end))]),
        "manifestAssetPath": Sdf.AssetPath(f"./{manifest_path.name}"),
    }})
    with Transaction("stitched shot stage") as tx:
        export_layer(topology, tx.stage(topo_path), "shot topology layer", shown=topo_path)
        export_layer(manifest, tx.stage(manifest_path), "shot clip manifest", shown=manifest_path)
        export_layer(root, tx.stage(out), "stitched shot stage", shown=out)
        commit_stage(tx, out, owned=_stitch_owned(out))
    result["written"] = [topo_path, manifest_path, out]
    return result


def _stitch_owned(out):
    """The files a stitched shot may remove when it replaces a previous ``out``: its own layers and the
    textures a previous ``map`` to ``out`` wrote (another stage's files are kept by the sibling check)."""
    return _shot_owned(out)


def _clear_time_samples(layer):
    """Erase every time sample of ``layer`` (what is left is its topology and static values)."""
    from pxr import Sdf

    paths = []
    layer.Traverse(Sdf.Path.absoluteRootPath,
                   lambda p: paths.append(p) if p.IsPropertyPath() and layer.GetNumTimeSamplesForPath(p) else None)
    for path in paths:
        for t in layer.ListTimeSamplesForPath(path):
            layer.EraseTimeSample(path, t)


def _copy_time_samples(src, dst):
    """Copy every time sample of every attribute of ``src`` into ``dst`` (declaring attributes it lacks)."""
    from pxr import Sdf

    def visit(path):
        if not path.IsPropertyPath():
            return
        spec = src.GetAttributeAtPath(path)
        if spec is None or src.GetNumTimeSamplesForPath(path) == 0:
            return
        if dst.GetAttributeAtPath(path) is None:
            owner = dst.GetPrimAtPath(path.GetPrimPath()) or Sdf.CreatePrimInLayer(dst, path.GetPrimPath())
            Sdf.AttributeSpec(owner, spec.name, spec.typeName, spec.variability, spec.custom)
        for t in src.ListTimeSamplesForPath(path):
            dst.SetTimeSample(path, t, src.QueryTimeSample(path, t))

    src.Traverse(Sdf.Path.absoluteRootPath, visit)


def shot_summary(path):
    """The facts of a shot stage as plain data, for ``usdexpr inspect --json``.

    Returns
    -------
    dict
        ``frames`` (count), ``frame_range`` [start, end], ``fps``, ``sampled``
        (the frames with samples, as a farm frame list ``A-B,C``), ``regions``,
        ``region_names``, ``examples``, ``example_names``, ``points`` (per
        frame), ``textures`` {``first``, ``last``, ``missing``},
        ``head_scale`` and ``head_rotation_deg`` [min, max] of the
        performer's head similarity (None without frames), ``clips``: the
        chunk layers a value-clip shot reads its samples from (empty for a
        self-contained stage), ``chunk`` [A, B] when the stage is one chunk.
    """
    from pxr import Usd

    s = read_shot(path)
    n = len(s["frames"])
    frames = s["frames"].tolist()
    runs = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    stage = _open(path)
    shot = stage.GetPrimAtPath("/Shot")
    clips = [a.path for c in Usd.ClipsAPI(shot).GetClips().values() for a in c.get("assetPaths", [])]
    chunk = shot.GetAttribute("expr:chunk").Get() if shot.GetAttribute("expr:chunk") else None
    head_scale = head_rot = None
    if n:
        scale = np.hypot(s["similarity"][:, 0], s["similarity"][:, 1])
        ang = np.degrees(np.arctan2(s["similarity"][:, 1], s["similarity"][:, 0]))
        head_scale, head_rot = [float(scale.min()), float(scale.max())], [float(ang.min()), float(ang.max())]
    return {"frames": n, "frame_range": [float(s["start"]), float(s["end"])], "fps": s["fps"],
            "sampled": ",".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs),
            "regions": len(s["region_names"]), "region_names": s["region_names"],
            "examples": len(s["example_names"]), "example_names": s["example_names"],
            "points": int(s["points"].shape[1]) if n else 0,
            "textures": {"first": s["texture_paths"][0] if n else None, "last": s["texture_paths"][-1] if n else None,
                         "missing": sum(not Path(p).is_file() for p in s["textures"])},
            "head_scale": head_scale, "head_rotation_deg": head_rot, "clips": clips,
            "chunk": None if chunk is None else [int(chunk[0]), int(chunk[1])]}


def describe_shot(path):
    """A short human description of a shot stage (list of str lines), for ``usdexpr inspect``."""
    s = shot_summary(path)
    ex = s["example_names"]
    lines = [f"shot stage {path}",
             f"  frames: {s['frames']} ({s['frame_range'][0]:g}-{s['frame_range'][1]:g}) at {s['fps']:g} fps",
             f"  regions: {s['regions']} ({', '.join(s['region_names'])})",
             f"  examples: {s['examples']} ({', '.join(ex[:8])}" + (" ..." if len(ex) > 8 else "") + ")",
             f"  points per frame: {s['points']}",
             f"  textures: {s['textures']['first'] or '-'} .. {s['textures']['last'] or '-'}"]
    if s["head_scale"] is not None:
        lines.append(f"  head similarity: scale {s['head_scale'][0]:.3f}..{s['head_scale'][1]:.3f}, "
                     f"rotation {s['head_rotation_deg'][0]:.1f}..{s['head_rotation_deg'][1]:.1f} deg")
    if s["clips"]:
        lines.append(f"  value clips: {len(s['clips'])} chunks ({', '.join(s['clips'][:4])}"
                     + (" ..." if len(s["clips"]) > 4 else "") + ")")
    if s["chunk"] is not None:
        lines.append(f"  chunk: {s['chunk'][0]}-{s['chunk'][1]}, frames {s['sampled']}")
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

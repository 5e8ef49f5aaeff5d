"""Render shot stages with pyrender, headless: the textured face mesh, the head motion, the camera.

Reads only the stage (the shot stage :mod:`usdexpr.io.shot` writes): every visible
``Mesh`` under the default prim, with its world transform at each time (so
``/Shot/Head``'s time-sampled xformOps move the face), its time-sampled
``points`` / ``normals`` or, under a ``SkelRoot`` whose animation drives its
blend shapes, the points UsdSkel's own blend-shape evaluation gives (normals
then follow the deformed points), its ``primvars:st`` (vertex or face-varying,
indexed or not, possibly time-sampled) and the ``UsdUVTexture`` of its bound
``UsdPreviewSurface``, whose ``inputs:file`` may be time-sampled (one texture
per frame, resolved relative to the layer that authored it). Meshes without
a texture use the surface's ``inputs:diffuseColor`` or ``primvars:displayColor``.

Camera: ``--camera PATH``, else ``/Shot/Camera``, else the first camera in
the stage, else a default frontal one (on the world +Z axis, looking down -Z
at the meshes' bounds at the first frame, 30 degree vertical field of view).
USD cameras look down their local -Z with +Y up, as pyrender's do; the
vertical aperture is fitted to the output height and pixels are square.

Lighting is fixed (:data:`LIGHTS`): a soft frontal light, a key from the
upper left and a fill from the right, all from the camera's side, so the
texture (a photo with its own shading) keeps its look where the face turns
to the camera. The same stage renders the same pixels on the same machine:
no randomness, one renderer per run, meshes uploaded in a fixed order.

Frames are written as ``DIR/<stage stem>.####.png`` (#### = the time code),
the names :func:`frame_path` gives and render-comparison checks look for.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.camera import usd_camera_from_opencv  # noqa: F401  (re-exported: the shot camera's contract)
from ..errors import InputError, StageError
from ..io.movie import MovieWriter, write_movie  # noqa: F401  (re-exported)
from ..io.stages import open_stage
from ..io.shot import parse_frames  # noqa: F401  (re-exported: the same --frames rule as map)

#: Vertical field of view of the default frontal camera, degrees.
DEFAULT_CAMERA_YFOV_DEG = 30.0
#: Default output height when the stage's textures do not give one.
DEFAULT_HEIGHT = 800
#: Background colour (linear RGB).
BACKGROUND = (0.16, 0.16, 0.17)
#: Directional lights, (direction towards the light in camera axes, intensity): a soft
#: frontal light, a key from the upper left and a fill from the right. pyrender's
#: Lambert term is albedo / pi * intensity * cos, so these sum to about 0.95 * pi
#: on a surface facing the camera: a texture renders at nearly its own values there
#: and darkens gently where the surface turns away.
LIGHTS = (((0.0, 0.0, 1.0), 1.1), ((-0.5, 0.6, 1.0), 1.75), ((0.8, 0.1, 0.8), 0.67))


def frame_path(out_dir, stem, time):
    """``out_dir / f"{stem}.{time:04d}.png"``, the frame name of time code ``time``."""
    return Path(out_dir) / f"{stem}.{int(round(time)):04d}.png"


def _gf_to_np(m):
    """Gf.Matrix4d (row-vector convention) -> (4, 4) float64 acting on column vectors."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T


_STABLE_NODE = []


def _add_node(scene, key, **kw):
    """Add a pyrender node whose hash is ``key``.

    pyrender keeps nodes in sets and sums the lights in set order; with the
    default identity hashes that order (and so the last bit of some pixels)
    changes from run to run. Fixed small-integer hashes fix the order.
    """
    if not _STABLE_NODE:
        from .offscreen import import_pyrender

        class StableNode(import_pyrender().Node):
            def __init__(self, key, **kw):
                super().__init__(**kw)
                self._key = int(key)

            def __hash__(self):
                return self._key

        _STABLE_NODE.append(StableNode)
    node = _STABLE_NODE[0](key, **kw)
    scene.add_node(node)
    return node


@dataclass
class _CameraSpec:
    pose: np.ndarray      # (4, 4) camera to world, USD/GL camera axes
    fy_per_height: float  # focal / vertical aperture
    offset: tuple         # (h offset / h aperture, v offset / v aperture)
    znear: float
    zfar: float


class ShotRenderer:
    """Renders one shot stage, frame by frame.

    Parameters
    ----------
    stage_path : path
    size : (int, int), optional
        (width, height); default: the first texture's height (else 800) and the camera's aspect.
    camera : str, optional
        Camera prim path; default ``/Shot/Camera``, else the first camera, else a frontal one.
    """

    def __init__(self, stage_path, size=None, camera=None):
        from pxr import Sdf, Usd, UsdGeom

        self.path = Path(stage_path)
        self.stage = open_stage(self.path, "shot stage")
        self.fps = float(self.stage.GetTimeCodesPerSecond() or 24.0)
        root = self.stage.GetDefaultPrim() or self.stage.GetPseudoRoot()
        self.meshes = [UsdGeom.Mesh(p) for p in Usd.PrimRange(root)
                       if p.IsA(UsdGeom.Mesh) and UsdGeom.Imageable(p).ComputePurpose() in
                       (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)]
        if not self.meshes:
            raise StageError(f"{self.path}: no Mesh prim under {root.GetPath()}; a shot stage needs "
                             "/Shot/Head/Face")
        self._cam_prim = None
        if camera is not None:
            prim = self.stage.GetPrimAtPath(Sdf.Path(camera)) if Sdf.Path.IsValidPathString(camera) else None
            if not prim or not prim.IsA(UsdGeom.Camera):
                cams = [str(p.GetPath()) for p in self.stage.Traverse() if p.IsA(UsdGeom.Camera)]
                raise StageError(f"{self.path}: --camera {camera!r} is not a camera prim; cameras: {cams or 'none'}")
            self._cam_prim = prim
        else:
            prim = self.stage.GetPrimAtPath("/Shot/Camera")
            if prim and prim.IsA(UsdGeom.Camera):
                self._cam_prim = prim
            else:
                self._cam_prim = next((p for p in self.stage.Traverse() if p.IsA(UsdGeom.Camera)), None)
        self._tex_cache = {}
        first = self.frames()[0]
        if size is None:
            height = DEFAULT_HEIGHT
            for mesh in self.meshes:
                tex = self._texture_file(mesh, first)
                if tex is not None:
                    height = self._load_texture(tex).shape[0]
                    break
            aspect = self._aspect(first)
            size = (int(round(height * aspect)), int(height))
        self.width, self.height = int(size[0]), int(size[1])
        self._renderer = None
        self._pr_scene = None
        self._topology = {}
        self._skinning = {}

    # -- stage queries -------------------------------------------------

    def frames(self, frame_range=None):
        """Integer time codes to render: the stage's start..end, limited to ``frame_range``.

        ``frame_range`` is None (all), a tuple ``(A, B)`` (the range A..B) or any
        other iterable of frame numbers (a farm's frame list,
        :func:`usdexpr.io.shot.parse_frame_list`); the frames of it inside
        start..end are rendered, and none inside is an :class:`InputError`.
        """
        st = self.stage
        if st.HasAuthoredTimeCodeRange():
            a, b = int(np.floor(st.GetStartTimeCode())), int(np.ceil(st.GetEndTimeCode()))
        else:
            a = b = 0
        if frame_range is None:
            return list(range(a, b + 1))
        if isinstance(frame_range, tuple) and len(frame_range) == 2:
            wanted = range(int(frame_range[0]), int(frame_range[1]) + 1)
        else:
            wanted = sorted({int(f) for f in frame_range})
        times = [t for t in wanted if a <= t <= b]
        if not times:
            spec = f"{wanted[0]}-{wanted[-1]}" if len(wanted) else "(none)"
            raise InputError(f"--frames {spec} is outside the stage's frame range {a}-{b} ({self.path})")
        return times

    def _aspect(self, time):
        from pxr import UsdGeom

        if self._cam_prim is None:
            return 0.75
        cam = UsdGeom.Camera(self._cam_prim)
        h = cam.GetHorizontalApertureAttr().Get(time)
        v = cam.GetVerticalApertureAttr().Get(time)
        return float(h) / float(v) if h and v else 0.75

    def _camera(self, time, bounds):
        from pxr import UsdGeom

        if self._cam_prim is not None:
            cam = UsdGeom.Camera(self._cam_prim)
            g = cam.GetCamera(time)
            pose = _gf_to_np(g.transform)
            focal, v_ap, h_ap = g.focalLength, g.verticalAperture, g.horizontalAperture
            if not (focal > 0 and v_ap > 0 and h_ap > 0):
                raise StageError(f"{self.path}: camera {self._cam_prim.GetPath()} needs positive focalLength "
                                 f"and apertures, got {focal}, {h_ap}, {v_ap}")
            clip = g.clippingRange
            return _CameraSpec(pose, focal / v_ap, (g.horizontalApertureOffset / h_ap,
                                                    g.verticalApertureOffset / v_ap),
                               max(float(clip.min), 1e-3), float(clip.max))
        lo, hi = bounds
        centre = 0.5 * (lo + hi)
        half = 0.5 * float(max(hi[1] - lo[1], (hi[0] - lo[0]) * self.height / self.width))
        yfov = np.radians(DEFAULT_CAMERA_YFOV_DEG)
        dist = half / 0.8 / np.tan(yfov / 2.0) + 0.5 * float(hi[2] - lo[2])
        pose = np.eye(4)
        pose[:3, 3] = [centre[0], centre[1], hi[2] + dist]
        return _CameraSpec(pose, 0.5 / np.tan(yfov / 2.0), (0.0, 0.0), dist * 0.05, dist * 20.0 + 1e4)

    def _material_inputs(self, mesh, time):
        """(texture file or None, constant colour (3,)) of a mesh's bound surface."""
        from pxr import Usd, UsdShade

        mat, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
        color = None
        tex = None
        if mat:
            for prim in Usd.PrimRange(mat.GetPrim()):
                if not prim.IsA(UsdShade.Shader):
                    continue
                sh = UsdShade.Shader(prim)
                sid = sh.GetIdAttr().Get()
                if sid == "UsdUVTexture" and tex is None:
                    inp = sh.GetInput("file")
                    if inp:
                        val = inp.Get(time)
                        if val is not None and val.path:
                            tex = val.resolvedPath or str((Path(prim.GetStage().GetRootLayer().realPath).parent
                                                           / val.path))
                elif sid == "UsdPreviewSurface" and color is None:
                    inp = sh.GetInput("diffuseColor")
                    if inp and inp.Get(time) is not None and not inp.HasConnectedSource():
                        color = np.array(inp.Get(time), dtype=np.float64)
        if color is None:
            dc = mesh.GetDisplayColorPrimvar()
            val = dc.Get(time) if dc else None
            color = np.array(val[0], dtype=np.float64) if val is not None and len(val) else np.full(3, 0.7)
        return tex, color

    def _texture_file(self, mesh, time):
        return self._material_inputs(mesh, time)[0]

    def _load_texture(self, path):
        from ..io.images import read_image

        img = self._tex_cache.get(path)
        if img is None:
            if not Path(path).is_file():
                raise StageError(f"{self.path}: texture {path} does not exist")
            rgb = read_image(path)
            if Path(path).suffix.lower() in (".exr", ".hdr"):
                # linear data: encode to sRGB, which is what pyrender decodes base colour textures from
                rgb = np.clip(rgb, 0.0, None)
                rgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
            # RGBA: 4-byte texels keep every row 4-byte aligned (GL's default unpack
            # alignment), whatever the width; RGB rows of odd widths would shear.
            img = np.full(rgb.shape[:2] + (4,), 255, dtype=np.uint8)
            img[..., :3] = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
            if len(self._tex_cache) > 4:
                self._tex_cache.clear()
            self._tex_cache[path] = img
        return img

    def _mesh_arrays(self, mesh, time):
        """World-space triangle arrays of one mesh at ``time``: positions, normals, uv or None, faces."""
        from pxr import UsdGeom

        from ..core.mesh_synthesis import triangulate, vertex_normals

        name = mesh.GetPath()
        pts = mesh.GetPointsAttr().Get(time)
        if pts is None:
            raise StageError(f"{self.path}: mesh {name} has no points")
        pts = np.asarray(pts, dtype=np.float64)
        deformed = self._blend_shapes(mesh, time, pts)
        if deformed is not None:
            pts = deformed
        topo = self._topology.get(name)
        if topo is None:
            ca, ia = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
            counts, idx = ca.Get(time), ia.Get(time)
            if counts is None or idx is None:
                raise StageError(f"{self.path}: mesh {name} lacks faceVertexCounts or faceVertexIndices")
            counts = np.asarray(counts, dtype=np.int64)
            idx = np.asarray(idx, dtype=np.int64)
            if counts.sum() != len(idx) or (len(idx) and (idx.min() < 0 or idx.max() >= len(pts))):
                raise StageError(f"{self.path}: mesh {name} has inconsistent topology "
                                 f"({counts.sum()} corners counted, {len(idx)} indices, {len(pts)} points)")
            # corner ids of the fan triangulation: triangulate over corner numbers, then map to vertices
            corners = triangulate(counts, np.arange(len(idx)))
            if mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded:
                corners = corners[:, ::-1]
            topo = (idx, corners, idx[corners])
            if ca.GetNumTimeSamples() == 0 and ia.GetNumTimeSamples() == 0:
                self._topology[name] = topo
        idx, corners, tris_v = topo
        if len(idx) and idx.max() >= len(pts):
            raise StageError(f"{self.path}: mesh {name} has {len(pts)} points at time {time} but its faces "
                             f"index vertex {int(idx.max())}")
        xf = _gf_to_np(UsdGeom.Xformable(mesh.GetPrim()).ComputeLocalToWorldTransform(time))
        world = pts @ xf[:3, :3].T + xf[:3, 3]
        normals = None
        nattr = mesh.GetNormalsAttr()
        if deformed is None and nattr and nattr.HasValue():
            n = nattr.Get(time)
            if n is not None and len(n) == len(pts) and mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex:
                normals = np.asarray(n, dtype=np.float64) @ np.linalg.inv(xf[:3, :3])
                normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        if normals is None:
            normals = vertex_normals(world, tris_v)
        st = None
        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("st")
        if pv and pv.HasValue():
            vals = pv.ComputeFlattened(time)
            if vals is not None:
                st = np.asarray(vals, dtype=np.float64).reshape(-1, 2)
                interp = pv.GetInterpolation()
                if interp == UsdGeom.Tokens.faceVarying and len(st) == len(idx):
                    # one render vertex per face corner
                    return world[idx], normals[idx], st, corners
                if interp not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) or len(st) != len(pts):
                    raise StageError(f"{self.path}: {name}.primvars:st has {len(st)} values with {interp!r} "
                                     f"interpolation; valid: vertex ({len(pts)}) or faceVarying ({len(idx)})")
        return world, normals, st, tris_v

    def _blend_shapes(self, mesh, time, points):
        """UsdSkel's blend-shape evaluation of a mesh's ``points`` at ``time``: (V, 3) float64, or None
        when no skeleton animation drives blend shapes on it."""
        from pxr import Usd, UsdSkel, Vt

        path = mesh.GetPath()
        if path not in self._skinning:
            query = None
            root = UsdSkel.Root.Find(mesh.GetPrim())
            if root:
                cache = UsdSkel.Cache()
                cache.Populate(root, Usd.PrimDefaultPredicate)
                skinning = cache.GetSkinningQuery(mesh.GetPrim())
                if skinning and skinning.HasBlendShapes():
                    skel = UsdSkel.BindingAPI(mesh.GetPrim()).GetInheritedSkeleton()
                    skel_query = cache.GetSkelQuery(skel) if skel else None
                    if skel_query and skel_query.GetAnimQuery():
                        shapes = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(mesh.GetPrim()))
                        query = (cache, skel_query, skinning, shapes, shapes.ComputeBlendShapePointIndices(),
                                 shapes.ComputeSubShapePointOffsets())
            self._skinning[path] = query
        query = self._skinning[path]
        if query is None:
            return None
        _, skel_query, skinning, shapes, indices, offsets = query
        weights = skel_query.GetAnimQuery().ComputeBlendShapeWeights(time)
        mapper = skinning.GetBlendShapeMapper()
        if mapper:
            weights = mapper.Remap(weights)
        sub_weights, shape_idx, sub_idx = shapes.ComputeSubShapeWeights(weights)
        out = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32))
        if not shapes.ComputeDeformedPoints(sub_weights, shape_idx, sub_idx, indices, offsets, out):
            raise StageError(f"{self.path}: UsdSkel could not apply the blend shapes of {path} at time {time}")
        return np.asarray(out, dtype=np.float64)

    def _bounds(self, time, arrays=None):
        """World bounds (lo, hi) of every mesh at ``time``; ``arrays`` holds :meth:`_mesh_arrays` already made."""
        arrays = arrays or {}
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for mesh in self.meshes:
            w = (arrays.get(mesh.GetPath()) or self._mesh_arrays(mesh, time))[0]
            lo, hi = np.minimum(lo, w.min(axis=0)), np.maximum(hi, w.max(axis=0))
        return lo, hi

    # -- rendering -----------------------------------------------------

    def scene(self, time):
        """The pyrender scene at ``time``: one scene per renderer, its meshes replaced each frame.

        Camera and lights are re-added only when the camera changes, so a
        static camera costs nothing per frame.
        """
        from pxr import UsdGeom

        from .offscreen import import_pyrender

        pyrender = import_pyrender()
        if self._pr_scene is None:
            self._pr_scene = pyrender.Scene(bg_color=[*BACKGROUND, 1.0], ambient_light=[0.0, 0.0, 0.0])
            self._mesh_nodes, self._view_nodes, self._view_key = [], [], None
        scene = self._pr_scene
        for node in self._mesh_nodes:
            scene.remove_node(node)
        self._mesh_nodes = []
        arrays = {}
        for mesh in self.meshes:
            if UsdGeom.Imageable(mesh.GetPrim()).ComputeVisibility(time) == UsdGeom.Tokens.invisible:
                continue
            pos, nrm, st, faces = arrays[mesh.GetPath()] = self._mesh_arrays(mesh, time)
            tex, color = self._material_inputs(mesh, time)
            kw = {}
            if tex is not None and st is not None:
                kw["baseColorTexture"] = pyrender.Texture(
                    source=self._load_texture(tex), source_channels="RGBA",
                    sampler=pyrender.Sampler(magFilter=9729, minFilter=9987, wrapS=33071, wrapT=33071))
                base = [1.0, 1.0, 1.0, 1.0]
            else:
                base = [*np.clip(color, 0, 1).tolist(), 1.0]
            material = pyrender.MetallicRoughnessMaterial(baseColorFactor=base, metallicFactor=0.0,
                                                          roughnessFactor=1.0, doubleSided=True, **kw)
            prim = pyrender.Primitive(positions=pos.astype(np.float32), normals=nrm.astype(np.float32),
                                      texcoord_0=None if st is None or not kw else st.astype(np.float32),
                                      indices=faces.astype(np.uint32), material=material)
            self._mesh_nodes.append(_add_node(scene, 100 + len(self._mesh_nodes), mesh=pyrender.Mesh([prim])))
        cam = self._camera(time, self._bounds(time, arrays) if self._cam_prim is None else None)
        fy = cam.fy_per_height * self.height
        cx = self.width / 2.0 - cam.offset[0] * self.width
        cy = self.height / 2.0 + cam.offset[1] * self.height
        key = (cam.pose.tobytes(), fy, cx, cy, cam.znear, cam.zfar)
        if key != self._view_key:
            for node in self._view_nodes:
                scene.remove_node(node)
            camera = pyrender.IntrinsicsCamera(fx=fy, fy=fy, cx=cx, cy=cy, znear=cam.znear, zfar=cam.zfar)
            self._view_nodes = [_add_node(scene, 1, camera=camera, matrix=cam.pose)]
            for k, (direction, intensity) in enumerate(LIGHTS):
                # a directional light shines along -z of its pose: point +z from the scene towards it
                z = np.asarray(direction, dtype=np.float64)
                z = z / np.linalg.norm(z)
                x = np.cross([0.0, 1.0, 0.0], z)
                x /= np.linalg.norm(x)
                light_cam = np.eye(4)
                light_cam[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
                light = pyrender.DirectionalLight(color=np.ones(3), intensity=intensity)
                self._view_nodes.append(_add_node(scene, 2 + k, light=light, matrix=cam.pose @ light_cam))
            self._view_key = key
        return scene

    def render(self, time):
        """Render time code ``time``; returns (H, W, 3) uint8."""
        from .offscreen import OffscreenRenderer

        if self._renderer is None:
            self._renderer = OffscreenRenderer(self.width, self.height)
        color, _ = self._renderer.render(self.scene(time))
        return np.ascontiguousarray(color[:, :, :3])

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def render_shot(stage_path, out_dir, frame_range=None, size=None, movie=None, camera=None, progress=None):
    """Render a shot stage to numbered PNG frames (and optionally a movie).

    Parameters
    ----------
    stage_path : path
    out_dir : path
    frame_range : (int, int) tuple or iterable of int, optional
        See :meth:`ShotRenderer.frames`.
    size : (int, int), optional
    movie : path, optional
    camera : str, optional
    progress : callable(iterable, total) -> iterable, optional
        Wraps the loop over time codes (the CLI passes a bar or JSON lines); an item
        is finished, its frame file written, when the loop asks for the next.

    Returns
    -------
    list of Path
        The frames written, in time order.
    """
    import contextlib

    from ..io.images import write_image

    out_dir = Path(out_dir)
    stem = Path(stage_path).stem
    written = []
    with ShotRenderer(stage_path, size=size, camera=camera) as r:
        times = r.frames(frame_range)
        it = progress(times, len(times)) if progress else times
        with (MovieWriter(movie, r.fps) if movie is not None else contextlib.nullcontext()) as mw:
            for t in it:
                img = r.render(t)
                p = frame_path(out_dir, stem, t)
                write_image(p, img.astype(np.float32) / 255.0)
                written.append(p)
                if mw is not None:
                    mw.append(img)
    return written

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
to the camera. The shading is pyrender's metallic-roughness BRDF (metallic 0,
roughness 1) in :mod:`usdexpr.render.shading`'s copy of pyrender's shader
without the light loops these scenes leave empty. The same stage renders the
same pixels on the same machine: no randomness, one renderer per run, meshes
uploaded in a fixed order.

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


class _MeshState:
    """What :class:`ShotRenderer` keeps of one mesh between frames."""

    def __init__(self):
        self.arrays = None          # (positions, normals, st, faces) of _mesh_arrays, local space
        self.varies = True          # whether the arrays may change in time
        self.node = None            # the pyrender node (its pose: the mesh's world transform)
        self.material = None        # the pyrender material, kept across frames
        self.textured = False       # whether the material samples a texture
        self.texture_file = None    # the texture file the material's texture holds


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
        self._pending = {}          # texture path -> Future of _read_texture (prefetch)
        self._reader = None         # the prefetch thread, made on first use
        self._looks = {}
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

    def _look(self, mesh):
        """The shading inputs of a mesh's bound material, found once (bindings are not time-varying).

        Returns ``(texture file inputs [(UsdShade.Input, shader prim)], unconnected
        UsdPreviewSurface diffuseColor inputs, displayColor primvar)``, each list in the
        material's prim order.
        """
        from pxr import Usd, UsdShade

        look = self._looks.get(mesh.GetPath())
        if look is None:
            mat, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
            files, colors = [], []
            if mat:
                for prim in Usd.PrimRange(mat.GetPrim()):
                    if not prim.IsA(UsdShade.Shader):
                        continue
                    sh = UsdShade.Shader(prim)
                    sid = sh.GetIdAttr().Get()
                    inp = sh.GetInput("file" if sid == "UsdUVTexture" else "diffuseColor")
                    if not inp:
                        continue
                    if sid == "UsdUVTexture":
                        files.append((inp, prim))
                    elif sid == "UsdPreviewSurface" and not inp.HasConnectedSource():
                        colors.append(inp)
            look = self._looks[mesh.GetPath()] = (files, colors, mesh.GetDisplayColorPrimvar())
        return look

    def _material_inputs(self, mesh, time):
        """(texture file or None, constant colour (3,)) of a mesh's bound surface at ``time``."""
        files, colors, display = self._look(mesh)
        tex = None
        for inp, prim in files:
            val = inp.Get(time)
            if val is not None and val.path:
                tex = val.resolvedPath or str(Path(prim.GetStage().GetRootLayer().realPath).parent / val.path)
                break
        color = None
        for inp in colors:
            val = inp.Get(time)
            if val is not None:
                color = np.array(val, dtype=np.float64)
                break
        if color is None:
            val = display.Get(time) if display else None
            color = np.array(val[0], dtype=np.float64) if val is not None and len(val) else np.full(3, 0.7)
        return tex, color

    def _texture_file(self, mesh, time):
        return self._material_inputs(mesh, time)[0]

    def _load_texture(self, path):
        """A texture file as (H, W, 4) uint8 sRGB (linear EXR/HDR encoded to sRGB), cached by path.

        A file :meth:`prefetch` is reading is taken from its reader (its errors raised here)."""
        img = self._tex_cache.get(path)
        if img is None:
            pending = self._pending.pop(path, None)
            img = pending.result() if pending is not None else self._read_texture(path)
            if len(self._tex_cache) > 4:
                self._tex_cache.clear()
            self._tex_cache[path] = img
        return img

    def _read_texture(self, path):
        """Read a texture file: (H, W, 4) uint8 sRGB (linear EXR/HDR encoded to sRGB). Safe on any thread."""
        from ..io.images import read_image

        if not Path(path).is_file():
            raise StageError(f"{self.path}: texture {path} does not exist")
        # RGBA: 4-byte texels keep every row 4-byte aligned (GL's default unpack
        # alignment), whatever the width; RGB rows of odd widths would shear.
        if Path(path).suffix.lower() in (".exr", ".hdr"):
            # linear data: encode to sRGB, which is what pyrender decodes base colour textures from
            rgb = np.clip(read_image(path), 0.0, None)
            rgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
            img = np.full(rgb.shape[:2] + (4,), 255, dtype=np.uint8)
            img[..., :3] = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        else:
            rgb = read_image(path, dtype=np.uint8)   # an 8-bit file's own values; others rounded
            img = np.full(rgb.shape[:2] + (4,), 255, dtype=np.uint8)
            img[..., :3] = rgb
        return img

    def prefetch(self, time):
        """Start reading the texture files of time code ``time`` on a reader thread.

        The files (one per visible textured mesh) are decoded while the caller
        renders another frame; :meth:`render` of ``time`` then takes them from
        the reader. Nothing else changes: the same files give the same texels.
        """
        from concurrent.futures import ThreadPoolExecutor

        from pxr import UsdGeom

        for mesh in self.meshes:
            if UsdGeom.Imageable(mesh.GetPrim()).ComputeVisibility(time) == UsdGeom.Tokens.invisible:
                continue
            tex = self._material_inputs(mesh, time)[0]
            if tex is None or tex in self._tex_cache or tex in self._pending:
                continue
            if self._reader is None:
                self._reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="usdexpr-texture")
            self._pending[tex] = self._reader.submit(self._read_texture, tex)

    def _varies(self, mesh):
        """Whether a mesh's render geometry (points, blend shapes, normals, st, topology) may change in time."""
        from pxr import UsdGeom

        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("st")
        attrs = (mesh.GetPointsAttr(), mesh.GetNormalsAttr(), mesh.GetFaceVertexCountsAttr(),
                 mesh.GetFaceVertexIndicesAttr())
        return (any(a and a.ValueMightBeTimeVarying() for a in attrs)
                or bool(pv and pv.ValueMightBeTimeVarying())
                or self._skinning.get(mesh.GetPath()) is not None)

    def _mesh_arrays(self, mesh, time):
        """Triangle arrays of one mesh at ``time`` in its local space: positions, normals, uv or None, faces.

        Positions (P, 3) float64 (the points, after UsdSkel's blend shapes), unit normals (P, 3)
        float64 (authored vertex normals, else area-weighted ones of the triangles), uv (P, 2)
        float64 or None, faces (F, 3) int64; P is the point count, or the corner count for
        face-varying ``st``. The mesh's world transform is applied by the renderer.
        """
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
        normals = None
        nattr = mesh.GetNormalsAttr()
        if deformed is None and nattr and nattr.HasValue():
            n = nattr.Get(time)
            if n is not None and len(n) == len(pts) and mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex:
                normals = np.asarray(n, dtype=np.float64)
                normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        if normals is None:
            normals = vertex_normals(pts, tris_v)
        st = None
        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("st")
        if pv and pv.HasValue():
            vals = pv.ComputeFlattened(time)
            if vals is not None:
                st = np.asarray(vals, dtype=np.float64).reshape(-1, 2)
                interp = pv.GetInterpolation()
                if interp == UsdGeom.Tokens.faceVarying and len(st) == len(idx):
                    # one render vertex per face corner
                    return pts[idx], normals[idx], st, corners
                if interp not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) or len(st) != len(pts):
                    raise StageError(f"{self.path}: {name}.primvars:st has {len(st)} values with {interp!r} "
                                     f"interpolation; valid: vertex ({len(pts)}) or faceVarying ({len(idx)})")
        return pts, normals, st, tris_v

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

    # -- rendering -----------------------------------------------------

    def scene(self, time):
        """The pyrender scene at ``time``: one scene for the whole shot, updated in place.

        Built at the first call; after that, per frame and per mesh, only what
        changes is updated: the node's pose (the mesh's world transform), its
        visibility, its texture (uploaded again only when the file changes) or
        constant colour, and, for meshes whose points, blend shapes, normals,
        ``st`` or topology vary in time, its vertex arrays (a new primitive over
        the same material). Camera and lights are re-added only when the camera
        changes, so a static camera costs nothing per frame.
        """
        from pxr import UsdGeom

        from .offscreen import import_pyrender

        pyrender = import_pyrender()
        if self._pr_scene is None:
            self._pr_scene = pyrender.Scene(bg_color=[*BACKGROUND, 1.0], ambient_light=[0.0, 0.0, 0.0])
            self._states = [_MeshState() for _ in self.meshes]
            self._view_nodes, self._view_key = [], None
        scene = self._pr_scene
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for k, (mesh, state) in enumerate(zip(self.meshes, self._states)):
            rebuild = state.node is None
            if state.arrays is None or state.varies:
                state.arrays = self._mesh_arrays(mesh, time)
                state.varies = self._varies(mesh)
                rebuild = True
            pos, nrm, st, faces = state.arrays
            xf = _gf_to_np(UsdGeom.Xformable(mesh.GetPrim()).ComputeLocalToWorldTransform(time))
            if self._cam_prim is None:   # the default camera frames every mesh's world bounds
                world = pos @ xf[:3, :3].T + xf[:3, 3]
                lo, hi = np.minimum(lo, world.min(axis=0)), np.maximum(hi, world.max(axis=0))
            visible = UsdGeom.Imageable(mesh.GetPrim()).ComputeVisibility(time) != UsdGeom.Tokens.invisible
            if visible:
                tex, color = self._material_inputs(mesh, time)
                textured = tex is not None and st is not None
                if state.material is None or textured != state.textured:
                    state.material = pyrender.MetallicRoughnessMaterial(
                        baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=1.0,
                        doubleSided=True)
                    state.textured, state.texture_file = textured, None
                    rebuild = True
                if textured and tex != state.texture_file:
                    state.material.baseColorTexture = pyrender.Texture(
                        source=self._load_texture(tex), source_channels="RGBA",
                        sampler=pyrender.Sampler(magFilter=9729, minFilter=9987, wrapS=33071, wrapT=33071))
                    state.texture_file = tex
                elif not textured:
                    state.material.baseColorFactor = [*np.clip(color, 0, 1).tolist(), 1.0]
            if rebuild and state.material is not None:
                prim = pyrender.Primitive(positions=pos.astype(np.float32), normals=nrm.astype(np.float32),
                                          texcoord_0=st.astype(np.float32) if state.textured else None,
                                          indices=faces.astype(np.uint32), material=state.material)
                if state.node is not None:
                    scene.remove_node(state.node)
                state.node = _add_node(scene, 100 + k, mesh=pyrender.Mesh([prim]), matrix=xf)
            elif state.node is not None:
                scene.set_pose(state.node, xf)
            if state.node is not None:
                state.node.mesh.is_visible = visible
        cam = self._camera(time, (lo, hi) if self._cam_prim is None else None)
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
        from .shading import face_program_cache

        if self._renderer is None:
            self._renderer = OffscreenRenderer(self.width, self.height,
                                               program_cache=face_program_cache(len(LIGHTS)))
        return np.ascontiguousarray(self._renderer.render_color(self.scene(time)))

    def close(self):
        """Free the GL context and stop the texture reader (reads in flight are waited for, unused)."""
        if self._reader is not None:
            self._reader.shutdown(wait=True, cancel_futures=True)
            self._reader = None
            self._pending.clear()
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

    from ..io.images import BackgroundWriter

    from ..io.transaction import Transaction

    out_dir = Path(out_dir)
    stem = Path(stage_path).stem
    written = []
    # one transaction: frames and movie are staged under hidden names and switched in together at the end,
    # so a failed or interrupted render leaves the frames and movie of the previous one as they were
    with ShotRenderer(stage_path, size=size, camera=camera) as r, Transaction("rendered frames") as tx:
        times = r.frames(frame_range)
        with (MovieWriter(tx.stage(movie), r.fps) if movie is not None else contextlib.nullcontext()) as mw, \
                BackgroundWriter(max_pending=2) as writer:
            done = _rendered(r, times, writer, lambda t: tx.stage(frame_path(out_dir, stem, t)), mw)
            for t in (progress(done, len(times)) if progress else done):
                written.append(frame_path(out_dir, stem, t))
        tx.commit()
    return written


def _rendered(renderer, times, writer, path_of, movie=None):
    """Render ``times`` in order; yield each time code once its frame (and movie frame) is written.

    The PNG encoding and the movie frame of one time code run on ``writer``'s
    thread (:class:`usdexpr.io.images.BackgroundWriter`, one worker: in order)
    while the next one renders, and the texture of the next time code is read
    on the renderer's reader thread (:meth:`ShotRenderer.prefetch`) meanwhile.
    """
    from collections import deque

    from ..io.images import write_image

    def write(path, img):
        write_image(path, img)
        if movie is not None:
            movie.append(img)

    queue = deque()
    for k, t in enumerate(times):
        if k + 1 < len(times):
            renderer.prefetch(times[k + 1])   # the next frame's texture decodes while this one renders
        queue.append((t, writer.submit(write, path_of(t), renderer.render(t))))
        while queue and (len(queue) > 1 or queue[0][1].done()):
            t0, job = queue.popleft()
            job.result()
            yield t0
    while queue:
        t0, job = queue.popleft()
        job.result()
        yield t0

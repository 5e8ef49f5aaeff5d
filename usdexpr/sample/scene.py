"""The pyrender scene of the sample subject: materials, lights, camera, per-frame geometry.

World coordinates are the model's (cm, +y up, +z toward the camera). The
camera looks down -z; :meth:`Camera.as_dict` gives it in the OpenCV convention
of ``meshes/camera.json`` (x right, y down, z forward).
"""

import numpy as np

from ..core.mesh_synthesis import vertex_normals
from ..render.offscreen import OffscreenRenderer, import_pyrender

#: Camera distance from the face (cm) and vertical aim point (cm, model y).
CAMERA_DISTANCE = 62.0
CAMERA_AIM_Y = 2.2
#: Focal length as a multiple of the image height (frames the face at ~70% of the height).
FOCAL_PER_HEIGHT = 2.25
BACKDROP = (0.46, 0.50, 0.54)
#: Distance (cm) of the fill and rim lights: far enough to light the head almost evenly.
FILL_DISTANCE = 400.0

#: Flat materials: name -> (sRGB base colour, roughness).
FLAT = {
    "mouth_socket": ((0.16, 0.04, 0.04), 0.7),
    "eye_sockets": ((0.20, 0.10, 0.09), 0.8),
    "gums": ((0.58, 0.22, 0.24), 0.45),
    "teeth": ((0.93, 0.90, 0.82), 0.35),
}


def _linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


class Camera:
    """Pinhole camera. ``pose`` is camera-to-world (OpenGL: looks down -z, y up)."""

    def __init__(self, width, height):
        self.width, self.height = int(width), int(height)
        self.fx = self.fy = FOCAL_PER_HEIGHT * self.height
        self.cx, self.cy = self.width / 2.0, self.height / 2.0
        self.pose = np.eye(4)
        self.pose[:3, 3] = [0.0, CAMERA_AIM_Y, CAMERA_DISTANCE]

    @property
    def world_to_camera(self):
        """4x4, OpenCV convention (x right, y down, z forward)."""
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        return flip @ np.linalg.inv(self.pose)

    def project(self, points):
        """(n, 3) world cm -> (n, 2) pixels (corner origin) and depth (n,)."""
        m = self.world_to_camera
        pc = points @ m[:3, :3].T + m[:3, 3]
        z = pc[:, 2]
        return np.stack([self.fx * pc[:, 0] / z + self.cx, self.fy * pc[:, 1] / z + self.cy], axis=1), z

    def as_dict(self):
        return {
            "width": self.width, "height": self.height,
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "world_to_camera": [[float(v) for v in row] for row in self.world_to_camera],
            "convention": "opencv: x right, y down, z forward",
        }


def _light_pose(direction):
    """Pose of a directional light shining along ``direction`` (from light to scene)."""
    d = np.asarray(direction, float)
    z = -d / np.linalg.norm(d)
    x = np.cross([0.0, 1.0, 0.0], z)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    return pose


class FaceRenderer:
    """Renders face-model geometry with fixed textures; reuses the GL context and scene.

    Parameters
    ----------
    groups : dict name -> mesh.Group
    textures : dict name -> (size, size, 3) float32 sRGB albedo for the textured groups
        (``skin``, ``head``, ``eyes``)
    camera : Camera
    """

    def __init__(self, groups, textures, camera):
        self.pr = import_pyrender()
        pr = self.pr
        self.groups = groups
        self.camera = camera
        self.renderer = OffscreenRenderer(camera.width, camera.height)
        self.scene = pr.Scene(bg_color=[*BACKDROP, 1.0], ambient_light=[0.10, 0.10, 0.11])
        cam = pr.IntrinsicsCamera(camera.fx, camera.fy, camera.cx, camera.cy, znear=5.0, zfar=200.0)
        self.scene.add(cam, pose=camera.pose)
        # Soft key light from the upper left-front, fill from the right, faint rim from above-behind.
        # One light of each pyrender type: pyrender keeps lights in a set whose order changes from
        # one process to the next, and the shader's sum over several lights of one type would then
        # round differently (an odd pixel off by one code value).
        self.scene.add(pr.DirectionalLight(color=[1.0, 0.97, 0.92], intensity=3.2),
                       pose=_light_pose([0.45, -0.55, -0.70]))
        fill = np.array([-0.65, -0.10, -0.75])
        fill_pose = np.eye(4)
        fill_pose[:3, 3] = -FILL_DISTANCE * fill / np.linalg.norm(fill)
        self.scene.add(pr.PointLight(color=[0.92, 0.95, 1.0], intensity=1.5 * FILL_DISTANCE ** 2),
                       pose=fill_pose)
        rim_pose = _light_pose([0.0, -0.3, 0.95])
        rim_pose[:3, 3] = -FILL_DISTANCE * np.array([0.0, -0.3, 0.95]) / np.linalg.norm([0.0, -0.3, 0.95])
        self.scene.add(pr.SpotLight(color=[1.0, 1.0, 1.0], intensity=0.5 * FILL_DISTANCE ** 2,
                                    innerConeAngle=0.3, outerConeAngle=0.6), pose=rim_pose)
        self.materials = {}
        for name, (col, rough) in FLAT.items():
            self.materials[name] = pr.MetallicRoughnessMaterial(
                baseColorFactor=[*_linear(col), 1.0], metallicFactor=0.0, roughnessFactor=rough)
        self.textures = {k: self._texture(v) for k, v in textures.items()}
        self.materials["head"] = pr.MetallicRoughnessMaterial(
            baseColorTexture=self.textures["head"], metallicFactor=0.0, roughnessFactor=0.6)
        self.materials["eyes"] = pr.MetallicRoughnessMaterial(
            baseColorTexture=self.textures["eyes"], metallicFactor=0.0, roughnessFactor=0.08)
        self._node = None

    def _texture(self, img, srgb=True):
        arr = np.asarray(img)
        if arr.dtype != np.uint8:
            arr = np.clip(np.rint(arr * 255), 0, 255).astype(np.uint8)
        sampler = self.pr.Sampler(magFilter=0x2601, minFilter=0x2703)  # LINEAR, LINEAR_MIPMAP_LINEAR
        return self.pr.Texture(source=arr, source_channels="R" if arr.ndim == 2 else "RGB", sampler=sampler)

    def render(self, positions, normal_map, pose=None, occlusion=None):
        """Render one frame.

        Parameters
        ----------
        positions : (V, 3) float32   all model vertices (cm)
        normal_map : (size, size, 3) uint8 (or float in [0, 1]) tangent-space normals of the skin
        occlusion : (size, size) float32 in [0, 1] or None   skin cavity term (multiplies the shading)
        pose : (4, 4) or None        head-to-world rigid transform

        Returns
        -------
        color : (H, W, 3) uint8
        depth : (H, W) float32   camera distance along the view axis (0 = background)
        """
        pr = self.pr
        # Each group reads only the normals of its own vertices (rows of vertices no face uses are +z).
        normals = vertex_normals(positions, np.concatenate(
            [self.groups[g].vfaces for g in ("skin", "head")])).astype(np.float32)
        other = {g: vertex_normals(positions, self.groups[g].vfaces).astype(np.float32)
                 for g in self.groups if g not in ("skin", "head")}
        occ = None
        if occlusion is not None:
            occ = self._texture(occlusion)
        skin_mat = pr.MetallicRoughnessMaterial(
            baseColorTexture=self.textures["skin"], normalTexture=self._texture(normal_map, srgb=False),
            occlusionTexture=occ, metallicFactor=0.0, roughnessFactor=0.55)
        prims = []
        for name, g in self.groups.items():
            n = normals if name in ("skin", "head") else other[name]
            mat = skin_mat if name == "skin" else self.materials[name]
            # pyrender flips texture rows on upload; our rasters put t = 0 at row 0.
            kw = {"texcoord_0": np.stack([g.st[:, 0], 1.0 - g.st[:, 1]], axis=1)} if name in ("skin", "head", "eyes") else {}
            prims.append(pr.Primitive(positions=positions[g.vid], normals=n[g.vid], indices=g.faces,
                                      material=mat, **kw))
        if self._node is not None:
            self.scene.remove_node(self._node)
        self._node = self.scene.add(pr.Mesh(prims), pose=np.eye(4) if pose is None else pose)
        color, depth = self.renderer.render(self.scene)
        return color, depth

    def set_textures(self, textures):
        """Replace the albedo textures (another identity); the scene and GL context are kept."""
        self.textures = {k: self._texture(v) for k, v in textures.items()}
        self.materials["head"].baseColorTexture = self.textures["head"]
        self.materials["eyes"].baseColorTexture = self.textures["eyes"]

    def close(self):
        self.renderer.close()

"""pyrender renders headless through EGL with numpy 2, deterministically."""

import numpy as np
import pytest

from usdexpr.render.offscreen import OffscreenRenderer, import_pyrender

pytestmark = pytest.mark.renderer


def _scene():
    pyrender = import_pyrender()
    import trimesh

    scene = pyrender.Scene(bg_color=[0.1, 0.1, 0.1, 1.0], ambient_light=[0.1, 0.1, 0.1])
    scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=3)))
    pose = np.eye(4)
    pose[2, 3] = 3.0
    scene.add(pyrender.PerspectiveCamera(yfov=0.8), pose=pose)
    scene.add(pyrender.DirectionalLight(intensity=3.0), pose=pose)
    return scene


def test_renders_sphere_deterministically():
    with OffscreenRenderer(96, 64) as r:
        a, depth = r.render(_scene())
        b, _ = r.render(_scene())
        assert "llvmpipe" in r.renderer_string().lower() or r.renderer_string()
    assert a.shape == (64, 96, 3) and a.dtype == np.uint8
    centre, corner = a[32, 48].astype(int), a[0, 0].astype(int)
    assert centre.sum() > corner.sum() + 60  # the lit sphere is there
    assert depth[32, 48] > 0 and depth[0, 0] == 0
    assert np.array_equal(a, b)


def _textured_scene(pyrender, lights):
    """A lit, textured, curved patch (a hemisphere's front, sRGB gradient texture) seen by a camera."""
    import trimesh

    sphere = trimesh.creation.uv_sphere(radius=1.0, count=[24, 24])
    v = np.asarray(sphere.vertices, dtype=np.float32)
    front = sphere.faces[(v[sphere.faces][:, :, 2] > 0).all(axis=1)]
    uv = (0.5 + 0.5 * v[:, :2]).astype(np.float32)
    rng = np.random.default_rng(7)
    tex = np.empty((32, 32, 4), np.uint8)
    tex[..., 0] = np.linspace(0, 255, 32, dtype=np.uint8)[None, :]
    tex[..., 1] = np.linspace(255, 0, 32, dtype=np.uint8)[:, None]
    tex[..., 2] = rng.integers(0, 256, (32, 32), dtype=np.uint8)
    tex[..., 3] = 255
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0,
                                                  roughnessFactor=1.0, doubleSided=True,
                                                  baseColorTexture=pyrender.Texture(source=tex,
                                                                                    source_channels="RGBA"))
    prim = pyrender.Primitive(positions=v, normals=np.asarray(sphere.vertex_normals, np.float32), texcoord_0=uv,
                              indices=front.astype(np.uint32), material=material)
    scene = pyrender.Scene(bg_color=[0.1, 0.1, 0.1, 1.0], ambient_light=[0.0, 0.0, 0.0])
    scene.add(pyrender.Mesh([prim]))
    pose = np.eye(4)
    pose[2, 3] = 3.0
    scene.add(pyrender.PerspectiveCamera(yfov=0.9), pose=pose)
    for direction, intensity in lights:
        z = np.asarray(direction, float) / np.linalg.norm(direction)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        light_pose = np.eye(4)
        light_pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=intensity), pose=light_pose)
    return scene


def test_face_shader_renders_pyrenders_pixels():
    """The face program gives pyrender's lit shader's bytes on a textured, curved, three-light scene."""
    from usdexpr.render.shading import face_program_cache
    from usdexpr.render.shot import LIGHTS

    pyrender = import_pyrender()
    with OffscreenRenderer(96, 72) as plain:
        want, _ = plain.render(_textured_scene(pyrender, LIGHTS))
    cache = face_program_cache(len(LIGHTS))
    with OffscreenRenderer(96, 72, program_cache=cache) as face:
        got, _ = face.render(_textured_scene(pyrender, LIGHTS))
        keys = [k for k in cache._program_cache if "face.frag" in k]
    assert len(keys) == 1   # the face program drew the mesh
    assert (want[36, 48].astype(int) - 26).min() > 0 and want.std() > 10   # lit and textured, not background
    assert np.array_equal(got, want)


def test_face_shader_fits_only_what_it_implements():
    from usdexpr.render.shading import fits_face_shader

    base = {"NORMAL_LOC": 1, "TEXCOORD_0_LOC": 2, "INST_M_LOC": 3, "USE_METALLIC_MATERIAL": 1,
            "HAS_BASE_COLOR_TEX": 1, "MAX_DIRECTIONAL_LIGHTS": 4}
    assert fits_face_shader("mesh.vert", "mesh.frag", None, base)
    assert fits_face_shader("mesh.vert", "mesh.frag", None, {k: v for k, v in base.items()
                                                             if k not in ("HAS_BASE_COLOR_TEX", "TEXCOORD_0_LOC")})
    assert not fits_face_shader("mesh_depth.vert", "mesh_depth.frag", None, base)
    for extra in ("HAS_NORMAL_TEX", "HAS_EMISSIVE_TEX", "COLOR_0_LOC", "DIRECTIONAL_LIGHT_SHADOWS", "TANGENT_LOC"):
        assert not fits_face_shader("mesh.vert", "mesh.frag", None, {**base, extra: 1})
    assert not fits_face_shader("mesh.vert", "mesh.frag", None, {k: v for k, v in base.items() if k != "NORMAL_LOC"})
    glossy = {k: v for k, v in base.items() if k != "USE_METALLIC_MATERIAL"} | {"USE_GLOSSY_MATERIAL": 1}
    assert not fits_face_shader("mesh.vert", "mesh.frag", None, glossy)

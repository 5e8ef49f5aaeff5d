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

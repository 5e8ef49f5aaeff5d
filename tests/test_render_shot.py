"""usdexpr render: shot stages render headless, deterministically, from the stage alone.

``write_card_shot`` writes a small shot stage with pxr following the team's
shot-stage layout exactly (/Shot, /Shot/Camera, /Shot/Head with time-sampled
xformOps and expr:similarity, /Shot/Head/Face with primvars:st bound to
/Shot/Looks/Face whose UsdUVTexture has a time-sampled inputs:file, /Shot/Expression):
it documents the contract the renderer reads.
"""

import subprocess
import sys

import numpy as np
import pytest

from usdexpr.cli.main import main
from usdexpr.io.images import read_image, write_image
from usdexpr.render.shot import ShotRenderer, frame_path, render_shot, usd_camera_from_opencv

pytestmark = pytest.mark.renderer

W, H = 45, 64   # an odd width: texture rows not 4-byte aligned in RGB
FX = 1.2 * H
DEPTH = 60.0


def write_card_shot(d, frames=3, with_camera=True, facevarying=False):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    (d / "textures").mkdir(parents=True, exist_ok=True)
    for f in range(1, frames + 1):
        img = np.zeros((H, W, 3), np.float32)
        img[: H // 2] = [0.9, 0.1, 0.1]          # top half red
        img[H // 2:] = [0.1, 0.1, 0.9]           # bottom half blue
        img[:, : W // 4] = [0.1, 0.9, 0.1]       # image-left quarter green
        img[8 * f: 8 * f + 6, 28:34] = 1.0       # a white square moving down frame by frame
        write_image(d / "textures" / f"face.{f:04d}.png", img)
    stage = Usd.Stage.CreateNew(str(d / "shot.usda"))
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Shot").GetPrim())
    if with_camera:  # the subject's camera: frontal, DEPTH cm in front of the model origin
        w2c = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, DEPTH], [0, 0, 0, 1]]
        c = usd_camera_from_opencv({"width": W, "height": H, "fx": FX, "fy": FX, "cx": W / 2, "cy": H / 2,
                                    "world_to_camera": w2c})
        cam = UsdGeom.Camera.Define(stage, "/Shot/Camera")
        for k in ("focalLength", "horizontalAperture", "verticalAperture", "horizontalApertureOffset",
                  "verticalApertureOffset"):
            cam.GetPrim().GetAttribute(k).Set(c[k])
        cam.GetClippingRangeAttr().Set(Gf.Vec2f(1, 1000))
        cam.AddTransformOp().Set(Gf.Matrix4d(c["transform"].T.tolist()))
    head = UsdGeom.Xform.Define(stage, "/Shot/Head")
    translate, orient = head.AddTranslateOp(), head.AddOrientOp()
    sim = head.GetPrim().CreateAttribute("expr:similarity", Sdf.ValueTypeNames.Float4)
    hw, hh = W / 2 / FX * DEPTH, H / 2 / FX * DEPTH  # a card filling the camera's view
    face = UsdGeom.Mesh.Define(stage, "/Shot/Head/Face")
    face.GetPointsAttr().Set(Vt.Vec3fArray([(-hw, -hh, 0), (hw, -hh, 0), (hw, hh, 0), (-hw, hh, 0)]))
    face.GetFaceVertexCountsAttr().Set([4])
    face.GetFaceVertexIndicesAttr().Set([0, 1, 2, 3])
    interp = UsdGeom.Tokens.faceVarying if facevarying else UsdGeom.Tokens.vertex
    pv = UsdGeom.PrimvarsAPI(face).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interp)
    pv.Set(Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    mat = UsdShade.Material.Define(stage, "/Shot/Looks/Face")
    surf = UsdShade.Shader.Define(stage, "/Shot/Looks/Face/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    reader = UsdShade.Shader.Define(stage, "/Shot/Looks/Face/st")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(stage, "/Shot/Looks/Face/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    file_in = tex.CreateInput("file", Sdf.ValueTypeNames.Asset)
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(face.GetPrim()).Bind(mat)
    for f in range(1, frames + 1):
        file_in.Set(Sdf.AssetPath(f"textures/face.{f:04d}.png"), f)
        translate.Set(Gf.Vec3d(0.0 if f < 3 else 2.0, 0, 0), f)   # frame 3: the head moves 2 cm right
        orient.Set(Gf.Quatf(1, 0, 0, 0), f)
        sim.Set(Gf.Vec4f(1, 0, 0, 0), f)
    UsdGeom.Scope.Define(stage, "/Shot/Expression")
    stage.GetRootLayer().Save()
    return d / "shot.usda"


@pytest.fixture(scope="module")
def card(tmp_path_factory):
    return write_card_shot(tmp_path_factory.mktemp("card"))


def test_renders_texture_upright_and_deterministic(card, tmp_path):
    out = render_shot(card, tmp_path / "a")
    assert [p.name for p in out] == ["shot.0001.png", "shot.0002.png", "shot.0003.png"]
    assert out[0] == frame_path(tmp_path / "a", "shot", 1)
    again = render_shot(card, tmp_path / "b")
    for p, q in zip(out, again):
        assert p.read_bytes() == q.read_bytes()
    img = read_image(out[0])
    assert img.shape == (H, W, 3)
    r, b, g = img[4, 30], img[60, 30], img[30, 4]
    assert r[0] > 0.8 > 0.3 > r[1] and b[2] > 0.8 > 0.3 > b[0] and g[1] > 0.8 > 0.3 > g[0]


def test_time_samples_drive_texture_and_head(card, tmp_path):
    f1, f2, f3 = (read_image(p) for p in render_shot(card, tmp_path))
    white = [np.argwhere(f.min(axis=2) > 0.85) for f in (f1, f2)]
    assert white[1][:, 0].mean() - white[0][:, 0].mean() == pytest.approx(8.0, abs=1.0)  # texture per frame
    green = [np.argwhere((f[..., 1] > 0.8) & (f[..., 0] < 0.3))[:, 1].min() for f in (f2, f3)]
    shift_px = 2.0 * FX / DEPTH
    assert green[1] - green[0] == pytest.approx(shift_px, abs=1.0)                        # head xformOps


def test_facevarying_st_matches_vertex_st(tmp_path):
    a = read_image(render_shot(write_card_shot(tmp_path / "v", 1), tmp_path / "rv")[0])
    b = read_image(render_shot(write_card_shot(tmp_path / "f", 1, facevarying=True), tmp_path / "rf")[0])
    assert np.abs(a - b).max() <= 1.5 / 255


def test_default_frontal_camera(tmp_path):
    stage = write_card_shot(tmp_path / "nocam", 1, with_camera=False)
    with ShotRenderer(stage, size=(40, 40)) as r:
        img = r.render(1).astype(np.float32) / 255
    assert (img[20, 20] > 0.5).any() and img[0, 0].max() < 0.25  # card in the middle, backdrop around


def test_shot_writer_stage_renders(tmp_path):
    """A stage from ShotWriter (card case, 3D head transform) renders."""
    from usdexpr.io.shot import ShotWriter

    img = np.zeros((H, W, 3), np.float32)
    img[:, :, 1] = 0.8
    with ShotWriter(tmp_path / "shot.usda", (W, H), 24, (1, 2), ["a"], ["neutral"]) as w:
        for f in (1, 2):
            xf = np.eye(4)
            xf[0, 3] = 3.0 * (f - 1)
            w.write_frame(f, img, np.zeros((3, 2)), {"a": [1.0]}, (1, 0, 0, 0), head_xform=xf)
    f1, f2 = (read_image(p) for p in render_shot(tmp_path / "shot.usda", tmp_path / "r"))
    assert f1[H // 2, W // 2, 1] > 0.6 and f1[H // 2, W // 2, 0] < 0.2
    assert not np.array_equal(f1, f2)


def test_cli_frames_size_movie(card, tmp_path):
    movie = tmp_path / "m.mp4"
    rc = main(["render", str(card), "--out", str(tmp_path / "fr"), "--frames", "2-3", "--size", "31x41",
               "--movie", str(movie)])
    assert rc == 0
    names = sorted(p.name for p in (tmp_path / "fr").iterdir())
    assert names == ["shot.0002.png", "shot.0003.png"]
    assert read_image(tmp_path / "fr" / names[0]).shape == (41, 31, 3)
    assert movie.stat().st_size > 0 and not list(tmp_path.glob(".m.*"))
    again = tmp_path / "again.mp4"
    assert main(["render", str(card), "--out", str(tmp_path / "fr2"), "--frames", "2-3", "--size", "31x41",
                 "--movie", str(again)]) == 0
    assert again.read_bytes() == movie.read_bytes()  # bit-exact encoding


def test_cli_errors(card, tmp_path, capsys):
    assert main(["render", str(card), "--out", str(tmp_path), "--frames", "7-9"]) == 1
    assert "outside the stage's frame range 1-3" in capsys.readouterr().err
    assert main(["render", str(card), "--out", str(tmp_path), "--camera", "/Shot/Nope"]) == 1
    assert "/Shot/Camera" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "missing.usda"), "--out", str(tmp_path)]) == 1
    with pytest.raises(SystemExit) as exc:
        main(["render", str(card), "--out", str(tmp_path), "--movie", "x.gif"])
    assert exc.value.code == 2


def test_installed_script(card, tmp_path):
    r = subprocess.run([sys.executable, "-m", "usdexpr", "render", str(card), "--out", str(tmp_path),
                        "--frames", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    in_process = render_shot(card, tmp_path / "here", frame_range=(1, 1))[0]
    assert (tmp_path / "shot.0001.png").read_bytes() == in_process.read_bytes()  # same pixels across processes


def test_a_frame_renders_the_same_alone_or_in_sequence(card, tmp_path):
    """Frames don't depend on what was rendered before (chunked farm renders match a full one)."""
    full = render_shot(card, tmp_path / "full")
    alone = render_shot(card, tmp_path / "alone", frame_range=(3, 3))
    assert alone[0].read_bytes() == full[2].read_bytes()


def test_lights_are_summed_in_a_fixed_order(card):
    """pyrender sums lights in set order; the renderer's nodes hash to fixed keys so that order is fixed."""
    from usdexpr.render.shot import LIGHTS

    with ShotRenderer(card) as r:
        scene = r.scene(1)
        order = [n.light.intensity for n in scene.light_nodes]
    assert order == [i for _, i in LIGHTS]


def test_one_scene_for_the_shot_only_what_changes_is_updated(card, tmp_path):
    """The scene and the face's node persist across frames; the head's pose follows the xformOps; the
    texture is replaced only when the stage's texture file changes; a frame renders as it does alone."""
    with ShotRenderer(card) as r:
        scene = r.scene(1)
        node = r._states[0].node
        tex1 = node.mesh.primitives[0].material.baseColorTexture
        assert r.scene(2) is scene and r._states[0].node is node            # static geometry: same node
        tex2 = node.mesh.primitives[0].material.baseColorTexture
        assert tex2 is not tex1                                              # face.0002.png replaces face.0001
        assert r.scene(2) is scene and node.mesh.primitives[0].material.baseColorTexture is tex2  # same file
        r.scene(3)
        assert scene.get_pose(node)[0, 3] == pytest.approx(2.0)              # frame 3: the head moves 2 cm right
        seq = [r.render(t) for t in (1, 2, 3)]
    with ShotRenderer(card) as r:
        assert np.array_equal(r.render(2), seq[1])


def test_deforming_points_update_the_mesh(tmp_path):
    """Time-sampled points (a point cache) give a new primitive per frame over the same material."""
    from pxr import Usd, UsdGeom, Vt

    stage_path = write_card_shot(tmp_path / "d", 2)
    stage = Usd.Stage.Open(str(stage_path))
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Shot/Head/Face")).GetPointsAttr().Get(), np.float32)
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Shot/Head/Face")).GetPointsAttr()
    attr.Set(Vt.Vec3fArray.FromNumpy(pts), 1)
    attr.Set(Vt.Vec3fArray.FromNumpy(pts * np.float32(0.5)), 2)   # frame 2: the card shrinks to half
    stage.GetRootLayer().Save()
    with ShotRenderer(stage_path) as r:
        r.scene(1)
        first = r._states[0].node
        material = first.mesh.primitives[0].material
        a = r.render(1)
        b = r.render(2)
        second = r._states[0].node
        assert second is not first and second.mesh.primitives[0].material is material
        assert np.allclose(second.mesh.primitives[0].positions, pts * 0.5)
    from usdexpr.render.shot import BACKGROUND

    backdrop = np.round(np.asarray(BACKGROUND) * 255)
    card_area = [(np.abs(img - backdrop).sum(axis=2) > 6).mean() for img in (a, b)]
    assert card_area[0] > 0.95 and card_area[1] == pytest.approx(0.25, abs=0.05)   # half size: a quarter


def test_prefetched_textures_render_the_same_and_fail_at_their_frame(tmp_path):
    """prefetch(t) reads t's texture ahead on the reader thread: the frames are the same, and a texture
    that cannot be read is the error of the frame that needs it, not of the one being rendered."""
    from usdexpr.errors import StageError

    stage = write_card_shot(tmp_path / "p", 3)
    with ShotRenderer(stage) as r:
        plain = [r.render(t) for t in (1, 2, 3)]
    with ShotRenderer(stage) as r:
        ahead = []
        for t in (1, 2, 3):
            r.prefetch(t + 1 if t < 3 else t)
            ahead.append(r.render(t))
    assert all(np.array_equal(a, b) for a, b in zip(plain, ahead))
    (tmp_path / "p" / "textures" / "face.0003.png").unlink()
    with ShotRenderer(stage) as r:
        r.prefetch(3)
        assert np.array_equal(r.render(2), plain[1])
        with pytest.raises(StageError, match=r"face\.0003\.png does not exist"):
            r.render(3)


def test_face_program_draws_the_shot(card):
    """The shot's mesh is drawn by the face program (usdexpr.render.shading), not pyrender's mesh.frag."""
    with ShotRenderer(card) as r:
        r.render(1)
        keys = list(r._renderer._r._renderer._program_cache._program_cache)
    assert any("face.frag" in k for k in keys) and not any(("mesh.frag", 1) in k for k in keys)

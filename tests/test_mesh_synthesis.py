"""3D expression synthesis (sec. 9) on meshes of the shipped ICT sample model."""

import numpy as np
import pytest

from usdexpr.core import mesh_synthesis as MS
from usdexpr.io.layouts import load_layout


@pytest.fixture(scope="module")
def setup():
    from usdexpr.sample.model import USD_VERTEX_COUNT, load_model

    lay = load_layout("ict134")
    m = load_model()
    nv = USD_VERTEX_COUNT
    starts = np.concatenate([[0], np.cumsum(m.counts)])
    keep = np.maximum.reduceat(m.indices, starts[:-1]) < nv
    counts = m.counts[keep]
    indices = np.concatenate([m.indices[starts[i]:starts[i + 1]] for i in np.flatnonzero(keep)])
    rng = np.random.default_rng(0)

    def expr(w):
        return m.shape(m.neutral, w)[:nv].astype(np.float64)

    # Examples that differ on every region (dense random blendshape weights), so
    # each example's region geometry is a vertex of the hull of the others.
    ws = [np.zeros(55)] + [rng.uniform(0.0, 0.6, 55) for _ in range(8)]
    # Two mouth-only expressions: they coincide with the neutral on the upper-face
    # regions' points (ties that eq. 2 alone cannot break).
    for name in ("jawOpen", "mouthSmile_L"):
        w = np.zeros(55)
        w[m.expression_names.index(name)] = 0.8
        ws.append(w)
    names = ["neutral"] + [f"ex{i}" for i in range(8)] + ["jaw", "smile"]
    meshes = np.array([expr(w) for w in ws])
    synth = MS.build_mesh_synthesizer(lay, names, None, meshes, counts, indices, neutral="neutral")
    held = [expr(rng.uniform(0.0, 0.6, 55) * (rng.random(55) < 0.5)) for _ in range(4)]
    return lay, synth, meshes, held


def test_example_points_give_example_mesh(setup):
    lay, synth, meshes, _ = setup
    for i in range(len(meshes)):
        pts, normals = synth(meshes[i][lay.vertex_ids])
        assert np.abs(pts - meshes[i]).max() < 1e-6
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_region_weights_convex(setup):
    lay, synth, _, held = setup
    for h in held:
        for c in synth.weights(h[lay.vertex_ids]):
            assert (c >= 0).all() and abs(c.sum() - 1.0) < 1e-12


def test_vertex_region_weights_blend_except_natural_edges(setup):
    lay, synth, _, _ = setup
    w = synth.vertex_weights
    assert np.allclose(w.sum(axis=1), 1.0) and (w >= 0).all()
    names = [r.name for r in lay.regions]
    label = np.argmax(w, axis=1)
    eye, brow = names.index("eye_r"), names.index("brow_r")
    forehead, glabella = names.index("forehead_r"), names.index("glabella")
    assert (w[label == eye, brow] == 0).all() and (w[label == brow, eye] == 0).all()  # sharp
    fore = w[label == forehead, glabella]
    assert ((fore > 0.05) & (fore < 0.95)).any()                                       # blended


def test_beats_global_and_neutral_on_heldout(setup):
    lay, synth, meshes, held = setup
    face = np.arange(9409)  # the ICT face part

    def err(a, b):
        return np.linalg.norm(a - b, axis=1)[face].mean()

    e_ours = np.mean([err(synth(h[lay.vertex_ids])[0], h) for h in held])
    e_glob = np.mean([err(MS.global_mesh(h[lay.vertex_ids], meshes[:, lay.vertex_ids], meshes), h) for h in held])
    e_neut = np.mean([err(meshes[0], h) for h in held])
    assert e_ours < e_glob < e_neut


def test_triangulate_and_normals():
    tris = MS.triangulate([4, 3], [0, 1, 2, 3, 2, 1, 4])
    assert sorted(map(tuple, tris.tolist())) == [(0, 1, 2), (0, 2, 3), (2, 1, 4)]
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0.0]])
    n = MS.vertex_normals(pts, MS.triangulate([4], [0, 1, 2, 3]))
    assert np.allclose(n[:4], [0, 0, 1]) and np.allclose(n[4], [0, 0, 1])


def test_bad_points(setup):
    from usdexpr.errors import InputError

    lay, synth, _, _ = setup
    with pytest.raises(InputError, match="finite"):
        synth(np.full((lay.n, 3), np.nan))


def test_synth_cli_writes_a_mesh_from_3d_points(small_subject, tmp_path):
    """`usdexpr synth` with 3D points: an example's own 3D points give back its mesh."""
    import json

    from pxr import Usd, UsdGeom

    from usdexpr.cli.main import main
    from usdexpr.io.subject import read_subject

    subject = read_subject(small_subject, load_textures=False)
    ex = next(e for e in subject.face_examples() if e.name != subject.neutral)
    pts = tmp_path / "p3.json"
    pts.write_text(json.dumps({"layout": "ict134", "points": ex.points3d.tolist()}))
    out, wout = tmp_path / "mesh.usdc", tmp_path / "w.json"
    assert main(["synth", str(small_subject), str(pts), "--out", str(out), "--weights-out", str(wout)]) == 0
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face"))
    got = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    assert np.abs(got - subject.meshes["points"][ex.name]).max() < 1e-4
    assert len(mesh.GetNormalsAttr().Get()) == len(got)
    w = json.loads(wout.read_text())
    for row in w["weights"].values():
        assert min(row) >= 0 and abs(sum(row) - 1) < 1e-9
    assert main(["synth", str(small_subject), str(pts), "--out", str(tmp_path / "mesh.png")]) == 1

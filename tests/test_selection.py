"""Example selection by region cover (paper sec. 14 per subregion)."""

import numpy as np
import pytest

from usdexpr.core.selection import hull_sq_distances, select_examples


def test_hull_distances_are_exact():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    q = np.array([[0.5, 0.5], [2.0, 0.5], [-1.0, -1.0], [1.0, 1.0], [0.5, 3.0]])
    np.testing.assert_allclose(hull_sq_distances(square, q), [0.0, 1.0, 2.0, 0.0, 4.0], atol=1e-9)
    # one point and a segment have closed forms
    np.testing.assert_allclose(hull_sq_distances(square[:1], q[:2]), [0.5, 4.25])
    np.testing.assert_allclose(hull_sq_distances(square[:2], q), [0.25, 1.25, 2.0, 1.0, 9.0], atol=1e-12)


def test_selection_covers_the_hull_vertices_first():
    rng = np.random.default_rng(3)
    corners = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * 10
    inside = rng.uniform(-7, 7, (30, 2))
    pts = np.concatenate([[[0.0, 0.0]], inside[:15], corners, inside[15:]])[:, None, :]   # (N, 1 point, 2)
    sel = select_examples(pts, [[0]], 5, start=0)
    assert sel[0] == 0
    assert sorted(sel[1:]) == [16, 17, 18, 19]            # the four corners, whatever the order
    assert hull_sq_distances(pts[sel, 0], pts[:, 0]).max() < 1e-9


def test_every_region_counts_not_only_the_one_that_moves_most():
    # point 0 (region A) moves a lot in three expressions, point 1 (region B) a little in one.
    pts = np.zeros((5, 2, 2))
    pts[1, 0] = [10.0, 0.0]
    pts[2, 0] = [-10.0, 0.0]
    pts[3, 1] = [0.0, 1.0]
    pts[4, 0] = [5.0, 0.0]
    sel = select_examples(pts, [[0], [1]], 4, start=0)
    assert sel == [0, 3, 1, 2]                            # B's only motion first: it is all of B's cover
    # whole-face farthest points would take the big movers first
    from usdexpr.sample.expressions import farthest_points
    assert 3 not in farthest_points(pts.reshape(5, -1), 3, 0).tolist()


def test_selection_is_deterministic_and_checks_k():
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 1, (40, 6, 3))
    regions = [[0, 1, 2], [2, 3], [4, 5]]
    a = select_examples(pts, regions, 8, start=5)
    assert a == select_examples(pts, regions, 8, start=5)
    assert a[0] == 5 and len(set(a)) == 8
    with pytest.raises(ValueError, match="cannot select 41"):
        select_examples(pts, regions, 41)


def _capture(small_sample, tmp_path):
    import shutil

    cap = tmp_path / "capture"
    cap.mkdir()
    for folder in ("examples", "heldout"):
        for f in (small_sample / folder).iterdir():
            shutil.copy2(f, cap / f.name)
    return cap


def test_select_examples_cli_splits_a_capture(small_sample, tmp_path, capsys):
    import json

    from usdexpr.cli.main import main

    cap = _capture(small_sample, tmp_path)
    names = sorted(p.stem for p in cap.glob("*.json"))
    assert main(["select-examples", str(cap), "--count", "6", "--teeth", "2", "--json", "--out",
                 str(tmp_path / "s")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["layout"] == "ict134" and res["examples"][0] == "neutral" and len(res["examples"]) == 6
    assert len(res["teeth"]) == 2 and not set(res["teeth"]) & set(res["examples"])
    assert sorted(res["examples"] + res["teeth"] + res["heldout"]) == names
    assert all(a >= b for a, b in zip(res["uncovered"], res["uncovered"][1:])) and res["uncovered"][0] == 1.0
    for folder in ("examples", "teeth", "heldout"):
        got = sorted(p.name for p in (tmp_path / "s" / folder).iterdir())
        assert got == sorted([f"{n}.json" for n in res[folder]] + [f"{n}.png" for n in res[folder]])
    assert (tmp_path / "s" / "examples" / "neutral.png").read_bytes() == (cap / "neutral.png").read_bytes()
    # the teeth examples have open mouths: the inner lips apart by more than the neutral's
    from usdexpr.io.points import read_points

    gap = [np.linalg.norm(np.subtract(*read_points(cap / f"{n}.json")[0][[62, 66], :2])) for n in res["teeth"]]
    assert min(gap) > 2 * np.linalg.norm(np.subtract(*read_points(cap / "neutral.json")[0][[62, 66], :2]))
    # the split builds: the chosen examples are a subject
    assert main(["build", str(tmp_path / "s" / "examples"), "--teeth", str(tmp_path / "s" / "teeth"),
                 "--out", str(tmp_path / "subj.usda")]) == 0


def test_select_examples_cli_covers_a_performance(small_sample, tmp_path, capsys):
    """--cover: expressions that are not candidates pull the captured one that covers them forward."""
    import json

    from usdexpr.cli.main import main
    from usdexpr.io.points import read_points, write_points

    cap = _capture(small_sample, tmp_path)
    assert main(["select-examples", str(cap), "--count", "3", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)["examples"]
    neutral = read_points(cap / "neutral.json")[0][:, :2]
    rest = sorted(set(p.stem for p in cap.glob("*.json")) - set(plain) - {"neutral"})
    motion = {n: np.abs(read_points(cap / f"{n}.json")[0][:, :2] - neutral).sum() for n in rest}
    last = max(rest, key=motion.get)
    perf = tmp_path / "performance"
    perf.mkdir()
    target = read_points(cap / f"{last}.json")[0][:, :2]
    for k, a in enumerate(np.linspace(0.9, 1.1, 60)):        # a performance that keeps making that expression
        write_points(perf / f"f{k:02d}.json", neutral + a * (target - neutral), layout="ict134")
    assert main(["select-examples", str(cap), "--count", "3", "--cover", str(perf), "--json"]) == 0
    covered = json.loads(capsys.readouterr().out)
    assert last in covered["examples"] and last not in plain
    assert all(n in [p.stem for p in cap.glob("*.json")] for n in covered["examples"])   # candidates: the capture
    assert main(["select-examples", str(cap), "--cover", str(tmp_path / "none")]) == 1
    assert "not a folder" in capsys.readouterr().err


def test_select_examples_cli_errors(small_sample, tmp_path, capsys):
    from usdexpr.cli.main import main

    cap = _capture(small_sample, tmp_path)
    assert main(["select-examples", str(cap), "--neutral", "rest"]) == 1
    assert "no neutral expression 'rest'" in capsys.readouterr().err
    n = len(list(cap.glob("*.json")))
    assert main(["select-examples", str(cap), "--count", str(n + 1)]) == 1
    assert f"valid: 2..{n}" in capsys.readouterr().err
    assert main(["select-examples", str(cap), "--count", "3", "--teeth", str(n)]) == 1
    assert "open-mouth expressions besides the chosen examples" in capsys.readouterr().err
    (tmp_path / "taken").mkdir()
    assert main(["select-examples", str(cap), "--count", "3", "--out", str(tmp_path / "taken")]) == 1
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["capture", "taken"]     # nothing half-written


def test_frame_specs_and_sequences(tmp_path):
    from usdexpr.errors import InputError
    from usdexpr.pipeline.select import frame_numbers, parse_frames, spread_heldout

    assert parse_frames("64-66,300") == {64, 65, 66, 300}
    assert parse_frames(None) == set() and parse_frames("7") == {7}
    (tmp_path / "hands.txt").write_text("# hands over the face\n64-65\n70 72\n")
    assert parse_frames(f"@{tmp_path / 'hands.txt'}") == {64, 65, 70, 72}
    for bad in ("5-3", "a", "1-2-3", f"@{tmp_path / 'missing.txt'}"):
        with pytest.raises(InputError, match="--exclude"):
            parse_frames(bad)
    np.testing.assert_array_equal(frame_numbers(["frame.0002", "frame.0010"]), [2, 10])
    assert frame_numbers(["neutral", "h01_smile"]) is None          # a capture of named expressions
    assert frame_numbers(["a.0001", "b.0002"]) is None              # two prefixes: not one sequence
    assert spread_heldout(list(range(10)), 3) == [0, 4, 9] and spread_heldout([1, 2], None) == [1, 2]


def test_select_examples_cli_excludes_frames_and_keeps_the_gap(small_sample, tmp_path, capsys):
    """The sample's expressions renamed to a frame sequence: --exclude, the automatic neutral and the gap."""
    import json
    import shutil

    from usdexpr.cli.main import main

    cap = _capture(small_sample, tmp_path)
    seq = tmp_path / "seq"
    seq.mkdir()
    for k, p in enumerate(sorted(cap.glob("*.json"))):
        for f in (p, p.with_suffix(".png")):
            shutil.copy2(f, seq / f"frame.{k:04d}{f.suffix}")
    n = len(list(seq.glob("*.json")))
    assert main(["select-examples", str(seq), "--count", "4", "--exclude", "1-2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["excluded"] == ["frame.0001", "frame.0002"] and res["neutral"] == res["examples"][0]
    num = {name: int(name.split(".")[1]) for name in res["examples"] + res["heldout"] + res["training"]}
    used = [num[e] for e in res["examples"]]
    assert all(min(abs(num[h] - u) for u in used) > 2 for h in res["heldout"])
    assert len(res["examples"]) + len(res["heldout"]) + len(res["training"]) <= n - 2
    assert main(["select-examples", str(cap), "--count", "4", "--exclude", "3"]) == 1
    assert "not a frame sequence" in capsys.readouterr().err

"""Farm work: frame lists, chunks as value clips, JSON progress and output, the Open Job Description job."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _synthetic_subject import write_tiny_inputs
from usdexpr.cli.main import main
from usdexpr.io.shot import parse_frame_list, read_shot


def test_parse_frame_list_forms():
    assert parse_frame_list("1-5") == [1, 2, 3, 4, 5]
    assert parse_frame_list("7") == [7]
    assert parse_frame_list("1-9x2") == [1, 3, 5, 7, 9]
    assert parse_frame_list("1-10x3") == [1, 4, 7, 10]
    assert parse_frame_list("1:4") == [1, 2, 3, 4]
    assert parse_frame_list("1-8:4") == [1, 5]  # Open Job Description's step
    assert parse_frame_list("10,1,5,5") == [1, 5, 10]
    assert parse_frame_list("1-3, 8:9 ,20-24x2") == [1, 2, 3, 8, 9, 20, 22, 24]
    assert parse_frame_list("-2-1") == [-2, -1, 0, 1]


@pytest.mark.parametrize("bad", ["6-1", "a-b", "", "1-", "1-4x0", "1,,2", "1-4y2", "1.5"])
def test_bad_frame_lists_are_usage_errors(bad, capsys):
    for argv in (["map", "--subject", "s.usda", "--driver", "d.usda", "--out", "o.usda"], ["render", "s.usda",
                                                                                            "--out", "frames"]):
        with pytest.raises(SystemExit) as exc:
            main(argv + ["--frames", bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--frames" in err and "A-BxN" in err and "A:B" in err, err


@pytest.mark.parametrize("argv", [["map", "--subject", "s.usda", "--driver", "d.usda", "--out", "-"],
                                  ["stitch", "-"], ["render", "s.usda", "--out", "-"], ["inspect", "-"],
                                  ["validate", "-"], ["job", "--subject", "-", "--driver", "d", "--out", "o"]])
def test_dash_is_refused_not_written(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and "standard input or output" in capsys.readouterr().err
    assert not (tmp_path / "-").exists()


@pytest.fixture
def inputs(tmp_path):
    """The tiny subject and a 10-frame driver as files."""
    return write_tiny_inputs(tmp_path)


def _map(inputs, out, *extra, capsys=None):
    argv = ["map", "--subject", str(inputs / "subject" / "subject.usda"), "--driver", str(inputs / "driver.usda"),
            "--out", str(out), "--head-pose", "2d", "--progress", "none", *extra]
    assert main(argv) == 0


def _values(path):
    """{(attribute path, frame): value as text} of every attribute at every frame start..end of a stage."""
    from pxr import Usd

    st = Usd.Stage.Open(str(path))
    start, end = int(st.GetStartTimeCode()), int(st.GetEndTimeCode())
    out = {}
    for prim in st.Traverse():
        for a in prim.GetAttributes():
            for t in range(start, end + 1):
                v = a.Get(t)
                out[(str(a.GetPath()), t)] = (str(v), getattr(v, "resolvedPath", None))
    return (start, end), out


def test_chunks_of_frame_lists_stitch_as_value_clips(inputs, capsys):
    full, chunked = inputs / "full" / "shot.usda", inputs / "chunked" / "shot.usda"
    _map(inputs, full)
    # interleaved chunks: every other frame each, named by their first and last frame
    _map(inputs, chunked, "--frames", "1-9x2")
    capsys.readouterr()
    _map(inputs, chunked, "--frames", "2-10x2", "--json")
    obj = json.loads(capsys.readouterr().out)
    assert obj["stage"].endswith("shot.2-10.usda") and obj["frames"] == 5 and obj["frame_list"] == [2, 4, 6, 8, 10]
    assert read_shot(chunked.with_name("shot.1-9.usda"))["frames"].tolist() == [1, 3, 5, 7, 9]
    assert main(["stitch", str(chunked), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["mode"] == "clips" and st["frames"] == 10 and st["gaps"] == []
    assert [Path(p).name for p in st["written"]] == ["shot.topology.usda", "shot.manifest.usda", "shot.usda"]
    flat = inputs / "chunked" / "flat.usda"
    assert main(["stitch", str(flat), str(chunked.with_name("shot.1-9.usda")), str(chunked.with_name("shot.2-10.usda")),
                 "--flatten"]) == 0
    capsys.readouterr()
    # the clip stage holds no time sample itself: it is small, and the samples stay in the chunks
    assert chunked.stat().st_size < 2000 and "timeSamples" not in chunked.read_text()
    clips, flattened, whole = _values(chunked), _values(flat), _values(full)
    assert clips[0] == flattened[0] == whole[0] == (1, 10)
    assert clips[1] == flattened[1]  # every attribute, every frame
    # and both equal one map over all frames (asset paths resolve into each shot's own folder)
    # (but the textures: each stage's are in a folder of its own run, compared by their bytes below)
    tex = "/Shot/Looks/Face/Texture.inputs:file"
    strip = {k: v[0] for k, v in clips[1].items() if k[0] != tex}
    assert strip == {k: v[0] for k, v in whole[1].items() if k[0] != tex}
    a, b = read_shot(chunked), read_shot(full)
    assert [Path(p).read_bytes() for p in a["textures"]] == [Path(p).read_bytes() for p in b["textures"]]
    assert main(["validate", str(chunked)]) == 0
    # a chunk mapped again is what the clip shot shows at once; the flattened one keeps its copy
    before = read_shot(chunked)["weights"]
    _map(inputs, chunked, "--frames", "1-9x2", "--locality", "0")
    again, kept = read_shot(chunked)["weights"], read_shot(flat)["weights"]
    redone = read_shot(chunked.with_name("shot.1-9.usda"))["weights"]
    assert any(not np.array_equal(again[r][0::2], before[r][0::2]) for r in again)
    for r in again:
        np.testing.assert_array_equal(again[r][0::2], redone[r])
        np.testing.assert_array_equal(again[r][1::2], before[r][1::2])
        np.testing.assert_array_equal(kept[r], before[r])


def test_stitch_refuses_chunks_sharing_a_frame(inputs, capsys):
    out = inputs / "shot.usda"
    _map(inputs, out, "--frames", "1-5x2")
    _map(inputs, out, "--frames", "5-6")
    assert main(["stitch", str(out)]) == 1
    assert "both hold frame 5" in capsys.readouterr().err and not out.exists()


def test_json_progress_lines_per_frame(inputs, capsys):
    out = inputs / "shot.usda"
    assert main(["map", "--subject", str(inputs / "subject" / "subject.usda"), "--driver",
                 str(inputs / "driver.usda"), "--out", str(out), "--head-pose", "2d", "--frames", "3-5,8",
                 "--progress", "json"]) == 0
    lines = [json.loads(s) for s in capsys.readouterr().err.splitlines() if s.startswith("{")]
    assert [r["frame"] for r in lines] == [3, 4, 5, 8] and [r["done"] for r in lines] == [1, 2, 3, 4]
    assert all(r["what"] == "map" and r["total"] == 4 and r["seconds"] >= 0 for r in lines)
    assert all(Path(r["output"]).name == f"face.{r['frame']:04d}.png" and Path(r["output"]).is_file()
               for r in lines)
    # openjd: the progress lines Open Job Description runtimes read
    assert main(["map", "--subject", str(inputs / "subject" / "subject.usda"), "--driver",
                 str(inputs / "driver.usda"), "--out", str(out), "--head-pose", "2d", "--frames", "1-2",
                 "--progress", "openjd"]) == 0
    err = capsys.readouterr().err
    assert "openjd_progress: 50.0\n" in err and "openjd_progress: 100.0\n" in err


@pytest.mark.renderer
def test_render_clip_and_flattened_shots_alike(inputs, capsys):
    out = inputs / "shot.usda"
    _map(inputs, out, "--frames", "1-4")
    _map(inputs, out, "--frames", "5-10")
    assert main(["stitch", str(out)]) == 0
    assert main(["stitch", "--flatten", str(inputs / "flat.usda"), *map(str, sorted(inputs.glob("shot.*-*.usda")))]) \
        == 0
    capsys.readouterr()
    assert main(["render", str(out), "--out", str(inputs / "a"), "--frames", "2-10x4,5", "--progress", "json",
                 "--json"]) == 0
    cap = capsys.readouterr()
    obj = json.loads(cap.out)
    assert obj["frames"] == 4 and [Path(p).name for p in obj["written"]] == [
        "shot.0002.png", "shot.0005.png", "shot.0006.png", "shot.0010.png"]
    assert [json.loads(s)["frame"] for s in cap.err.splitlines() if s.startswith("{")] == [2, 5, 6, 10]
    assert main(["render", str(inputs / "flat.usda"), "--out", str(inputs / "b"), "--frames", "2-10x4,5"]) == 0
    for name in ("0002", "0005", "0006", "0010"):
        assert (inputs / "a" / f"shot.{name}.png").read_bytes() == (inputs / "b" / f"flat.{name}.png").read_bytes()


def test_inspect_json_is_structured_for_every_kind(inputs, capsys):
    out = inputs / "shot.usda"
    _map(inputs, out, "--frames", "1-5")
    _map(inputs, out, "--frames", "6-10")
    assert main(["stitch", str(out)]) == 0
    capsys.readouterr()
    for path, kind in ((inputs / "subject" / "subject.usda", "subject"), (inputs / "driver.usda", "driver"),
                       (out, "shot"), (inputs / "shot.1-5.usda", "shot")):
        assert main(["inspect", str(path), "--json"]) == 0
        d = json.loads(capsys.readouterr().out)
        assert d["kind"] == kind and "lines" not in d
        st = d["stage"]
        assert st["layers"][0]["role"] == "root" and st["prims"] and all("attributes" in p for p in st["prims"])
        assert st["assets"]["missing"] == []
        if kind == "driver":
            assert d["frames"] == 10 and d["frame_range"] == [1, 10] and d["tracked_points"] == 9
    shot = json.loads((main(["inspect", str(out), "--json"]), capsys.readouterr().out)[1])
    assert shot["frames"] == 10 and shot["sampled"] == "1-10" and shot["clips"] == ["./shot.1-5.frames.usdc",
                                                                                    "./shot.6-10.frames.usdc"]
    assert [layer["role"] for layer in shot["stage"]["layers"]] == ["root", "sublayer", "clip", "clip"]
    assert shot["stage"]["time"] == {"start": 1.0, "end": 10.0, "fps": 24.0}
    assert shot["stage"]["assets"]["count"] == 12  # 10 textures, the subject and the driver
    assert main(["validate", str(out), "--json"]) == 0
    v = json.loads(capsys.readouterr().out)
    assert v["passed"] is True and v["kind"] == "shot" and v["errors"] == 0


def test_job_template_is_valid(inputs, capsys):
    pytest.importorskip("openjd.model")
    from usdexpr.pipeline.job import chunk_ranges

    assert chunk_ranges([1, 2, 3, 4, 5, 7, 8], 2) == ["1-2", "3-4", "5", "7-8"]
    assert main(["job", "--subject", str(inputs / "subject" / "subject.usda"), "--driver", str(inputs / "driver.usda"),
                 "--out", str(inputs / "farm"), "--chunk", "4", "--render", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["validated"] is True and obj["chunks"] == ["1-4", "5-8", "9-10"] and obj["tasks"] == 7
    assert obj["steps"] == ["Map", "Stitch", "Render"]
    t = json.loads(Path(obj["template"]).read_text())
    assert t["specificationVersion"] == "jobtemplate-2023-09"
    assert [s.get("dependencies") for s in t["steps"]] == [None, [{"dependsOn": "Map"}], [{"dependsOn": "Stitch"}]]
    assert main(["job", "--subject", str(inputs / "subject" / "subject.usda"), "--driver", str(inputs / "driver.usda"),
                 "--out", str(inputs / "farm"), "--chunk", "4", "--template", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"][0]["name"] == "Map"


@pytest.mark.slow
def test_openjd_run_gives_the_shot_of_one_map(inputs, capsys):
    """`openjd run` of `usdexpr job`'s template: the same shot, value for value and byte for byte, as one map."""
    openjd = shutil.which("openjd")
    if openjd is None:
        pytest.skip("openjd-cli is not installed (pip install openjd-cli)")
    exe = Path(sys.executable).with_name("usdexpr")
    usdexpr = str(exe) if exe.is_file() else shutil.which("usdexpr")
    assert main(["job", "--subject", str(inputs / "subject" / "subject.usda"), "--driver", str(inputs / "driver.usda"),
                 "--out", str(inputs / "farm"), "--chunk", "4", "--head-pose", "2d", "--usdexpr", usdexpr,
                 "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    env = {k: v for k, v in os.environ.items()}
    r = subprocess.run([openjd, "run", str(obj["template"]), "--job-param", f"file://{obj['parameters']}",
                        "--step", "Stitch", "--run-dependencies"], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "openjd_progress" in r.stdout
    farm = inputs / "farm" / "shot.usda"
    assert sorted(p.name for p in farm.parent.glob("shot.*-*.usda")) == ["shot.1-4.usda", "shot.5-8.usda",
                                                                         "shot.9-10.usda"]
    _map(inputs, inputs / "one" / "shot.usda")
    a, b = _values(farm), _values(inputs / "one" / "shot.usda")
    tex = "/Shot/Looks/Face/Texture.inputs:file"   # each stage's own texture folder; bytes compared below
    assert a[0] == b[0] and {k: v[0] for k, v in a[1].items() if k[0] != tex} == \
        {k: v[0] for k, v in b[1].items() if k[0] != tex}
    sa, sb = read_shot(farm), read_shot(inputs / "one" / "shot.usda")
    assert len(sa["textures"]) == 10
    assert [Path(p).read_bytes() for p in sa["textures"]] == [Path(p).read_bytes() for p in sb["textures"]]

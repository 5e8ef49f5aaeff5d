"""usdexpr render-test: manifests (JSON/TOML), command and stage cases, --update, variants, HTML report."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usdexpr.cli import main as cli_main
from usdexpr.compare.frames import reference_files
from usdexpr.compare.manifest import load_manifest
from usdexpr.compare.rendertest import case_argv, current_renderer_key, renderer_key
from usdexpr.io.images import read_image

# A tiny image writer used as the "renderer": frames 1..N, a hot pixel of size DELTA in the last one.
WRITER = """\
import sys
import numpy as np
from usdexpr.io.images import write_image
out, n, delta = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
rng = np.random.default_rng(7)
for i in range(1, n + 1):
    img = rng.random((16, 20, 3)).astype(np.float32)
    if i == n:
        img[4, 9] = np.clip(img[4, 9] + delta, 0, 1)
    write_image(f"{out}/frame.{i:04d}.png", img)
"""


def _case(name, n=2, delta=0.0, **extra):
    return {"name": name, "command": ["{python}", "writer.py", "{out}", str(n), str(delta)], **extra}


def _manifest(folder, cases, thresholds=None, toml=False):
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "writer.py").write_text(WRITER)
    if toml:
        lines = []
        if thresholds:
            lines += ["[thresholds]"] + [f"{k} = {v!r}" for k, v in thresholds.items()]
        for c in cases:
            lines.append("[[cases]]")
            for k, v in c.items():
                lines.append(f"{k} = {json.dumps(v)}")
        (folder / "rendertest.toml").write_text("\n".join(lines) + "\n")
    else:
        data = {"cases": cases}
        if thresholds:
            data["thresholds"] = thresholds
        (folder / "rendertest.json").write_text(json.dumps(data))
    return folder


def _cli(argv, capsys):
    code = cli_main.main(["render-test", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_update_then_pass_then_fail_with_report(tmp_path, capsys):
    m = _manifest(tmp_path / "m", [_case("gen", n=3)])
    code, out, _ = _cli([m], capsys)
    assert code == 2 and "no reference folder" in out and out.count("EXTRA") == 3
    code, out, _ = _cli([m, "--update"], capsys)
    assert code == 0 and "references updated: 3 written, 0 removed" in out
    ref = m / "ref" / "gen"
    assert sorted(p.name for p in ref.iterdir()) == ["frame.0001.png", "frame.0002.png", "frame.0003.png"]
    code, out, _ = _cli([m], capsys)
    assert code == 0 and out.strip().splitlines()[-1] == "PASSED: 1 of 1 cases passed"
    # now the "renderer" changes one pixel of the last frame
    _manifest(m, [_case("gen", n=3, delta=0.5)])
    report = tmp_path / "report"
    code, out, _ = _cli([m, "--report", report], capsys)
    assert code == 2  # idiff's "failed"
    assert re.search(r"gen: FAIL +frame\.0003 .*@ \(9, 4, ", out), out
    assert "gen: PASS    frame.0001" in out
    html = (report / "index.html").read_text()
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert srcs == ["images/gen/frame.0003.reference.png", "images/gen/frame.0003.result.png",
                    "images/gen/frame.0003.diff.png"]
    assert all((report / s).is_file() for s in srcs)
    assert np.array_equal(read_image(report / srcs[0]), read_image(ref / "frame.0003.png"))
    rep = json.loads((report / "report.json").read_text())
    assert rep["passed"] is False and [c["status"] for c in rep["cases"]] == ["fail"]
    frames = rep["cases"][0]["frames"]
    assert [f["status"] for f in frames] == ["pass", "pass", "fail"]
    assert frames[2]["diff"] == str(report / "images/gen/frame.0003.diff.png")
    assert frames[0]["result"] is None  # temporary results are not referred to after the run


def test_update_rewrites_only_changes_and_removes_stale(tmp_path, capsys):
    m = _manifest(tmp_path / "m", [_case("gen", n=3)])
    assert _cli([m, "--update"], capsys)[0] == 0
    ref = m / "ref" / "gen"
    before = {p.name: p.stat().st_mtime_ns for p in ref.iterdir()}
    _manifest(m, [_case("gen", n=2, delta=0.3)])
    code, out, _ = _cli([m, "--update"], capsys)
    assert code == 0 and "1 written, 1 removed" in out  # frame 2 changed, frame 3 gone, frame 1 untouched
    assert sorted(p.name for p in ref.iterdir()) == ["frame.0001.png", "frame.0002.png"]
    assert (ref / "frame.0001.png").stat().st_mtime_ns == before["frame.0001.png"]
    assert _cli([m], capsys)[0] == 0


def test_missing_frames_and_thresholds_override(tmp_path, capsys):
    m = _manifest(tmp_path / "m", [_case("gen", n=3)])
    _cli([m, "--update"], capsys)
    _manifest(m, [_case("gen", n=2)])  # frame 3 no longer produced
    code, out, _ = _cli([m], capsys)
    assert code == 2 and "gen: MISSING frame.0003" in out and "1 missing" in out
    # a hot pixel of 0.5 passes when the case allows it (hardfail off, 1 pixel < 2%)
    _manifest(m, [_case("gen", n=3, delta=0.5, thresholds={"hardfail": "inf"})])
    code, out, _ = _cli([m], capsys)
    assert code == 1 and "WARN    frame.0003" in out  # idiff's "warning": the case passes with a note
    assert json.loads(_cli([m, "--json"], capsys)[1])["exit_status"] == 1
    # and fails again under manifest-wide strict thresholds overridden by nothing
    _manifest(m, [_case("gen", n=3, delta=0.5)], thresholds={"hardfail": "inf", "failpercent": 0})
    assert _cli([m], capsys)[0] == 2


def test_toml_manifest_and_reference_key(tmp_path, capsys):
    m = _manifest(tmp_path / "m", [_case("one", n=1), _case("two", n=2, reference="golden/shared")], toml=True)
    assert _cli([m, "--update"], capsys)[0] == 0
    assert (m / "ref" / "one" / "frame.0001.png").is_file()
    assert sorted(p.name for p in (m / "golden" / "shared").iterdir()) == ["frame.0001.png", "frame.0002.png"]
    code, out, _ = _cli([m / "rendertest.toml", "--case", "two"], capsys)
    assert code == 0 and "case one" not in out and "case two" in out


def test_renderer_variants(tmp_path, capsys):
    m = _manifest(tmp_path / "m", [_case("gen", n=2)])
    _cli([m, "--update"], capsys)
    ref = m / "ref" / "gen"
    # this "renderer" puts a hot pixel in frame 2: give it its own variant of that frame only
    _manifest(m, [_case("gen", n=2, delta=0.4)])
    assert _cli([m, "--renderer-key", "none"], capsys)[0] == 2
    (ref / "mesa-gpu").mkdir()
    assert _cli([m, "--renderer-key", "Mesa GPU (LLVM 15)", "--update"], capsys)[0] == 0
    assert sorted(p.name for p in (ref / "mesa-gpu").iterdir()) == ["frame.0001.png", "frame.0002.png"]
    (ref / "mesa-gpu" / "frame.0001.png").unlink()  # a variant may hold only the frames that differ
    code, out, _ = _cli([m, "--renderer-key", "mesa-gpu"], capsys)
    assert code == 0, out
    assert _cli([m, "--renderer-key", "llvmpipe"], capsys)[0] == 2  # no variant for that key: defaults
    refs = reference_files(ref, "mesa-gpu")
    assert refs["frame.0001"] == ref / "frame.0001.png" and refs["frame.0002"] == ref / "mesa-gpu/frame.0002.png"


def test_renderer_key_sanitised():
    assert renderer_key("llvmpipe (LLVM 15.0.6, 256 bits)") == "llvmpipe"
    assert renderer_key("NVIDIA GeForce RTX 3080/PCIe/SSE2") == "nvidia-geforce-rtx-3080-pcie-sse2"
    assert renderer_key("  ") is None
    key = current_renderer_key()  # this machine's headless GL, or None without EGL
    assert key is None or re.fullmatch(r"[a-z0-9]+(-[a-z0-9]+)*", key)


def test_command_failure_and_no_images(tmp_path, capsys):
    m = _manifest(tmp_path / "m", [
        {"name": "crash", "command": ["{python}", "-c", "import sys; print('boom', file=sys.stderr); sys.exit(3)"]},
        {"name": "empty", "command": ["{python}", "-c", "pass"]},
    ])
    code, out, _ = _cli([m, "--json"], capsys)
    obj = json.loads(out)
    assert code == 2 and obj["passed"] is False
    crash, empty = obj["cases"]
    assert crash["status"] == "error" and crash["returncode"] == 3 and "status 3" in crash["message"]
    assert empty["status"] == "error" and "no images" in empty["message"]
    code, out, _ = _cli([m], capsys)
    assert "boom" in out  # the command's stderr tail is shown


def test_usdexpr_command_runs_through_this_interpreter(tmp_path, capsys):
    """A leading `usdexpr` runs `python -m usdexpr`: here compare writes a diff image into {out}."""
    from usdexpr.io.images import write_image

    m = tmp_path / "m"
    write_image(m / "a.png", np.zeros((6, 8, 3)))
    write_image(m / "b.png", np.full((6, 8, 3), 0.5))
    (m / "rendertest.json").write_text(json.dumps({"cases": [
        {"name": "diff", "command": ["usdexpr", "compare", "a.png", "b.png", "--diff-out", "{out}"]}]}))
    code, out, _ = _cli([m, "--json"], capsys)
    case = json.loads(out)["cases"][0]
    # compare exits 2 (images differ: idiff's "failed"): the case is an error, its command python -m usdexpr
    assert case["command"][:3] == [sys.executable, "-m", "usdexpr"] and case["returncode"] == 2


@pytest.mark.parametrize("data, match", [
    ({"cases": []}, "non-empty list"),
    ({"cases": [{"name": "a", "command": ["x"], "stage": "s.usda"}]}, "exactly one of"),
    ({"cases": [{"name": "a", "command": ["x"]}, {"name": "a", "command": ["y"]}]}, "duplicate"),
    ({"cases": [{"name": "a b", "command": ["x"]}]}, "name 'a b' is invalid"),
    ({"cases": [{"name": "a", "command": "x y"}]}, "list of arguments"),
    ({"cases": [{"name": "a", "command": ["x"], "treshold": {}}]}, "unknown key"),
    ({"cases": [{"name": "a", "command": ["x"], "thresholds": {"hard": 1}}]}, "unknown threshold"),
    ({"cases": [{"name": "a", "command": ["x"], "thresholds": {"fail": -1}}]}, "fail = -1"),
    ({"cases": [{"name": "a", "command": ["x"], "frames": "1-2"}]}, "stage cases only"),
])
def test_bad_manifests_exit_4(tmp_path, capsys, data, match):
    """An unusable manifest is idiff's file error, 4."""
    (tmp_path / "rendertest.json").write_text(json.dumps(data))
    code, _, err = _cli([tmp_path], capsys)
    assert code == 4 and match in err and "rendertest.json" in err


def test_missing_or_ambiguous_manifest_exit_4_usage_64(tmp_path, capsys):
    code, _, err = _cli([tmp_path], capsys)
    assert code == 4 and "no render-test manifest" in err
    (tmp_path / "rendertest.json").write_text("{not json")
    code, _, err = _cli([tmp_path], capsys)
    assert code == 4 and "cannot parse" in err
    (tmp_path / "rendertest.toml").write_text("")
    code, _, err = _cli([tmp_path], capsys)
    assert code == 4 and "keep one" in err
    m = _manifest(tmp_path / "ok", [_case("gen")])
    code, _, err = _cli([m, "--case", "nope"], capsys)
    assert code == 4 and "no case nope" in err
    with pytest.raises(SystemExit) as exc:  # a bad flag: apart from every verdict
        cli_main.main(["render-test", str(m), "--no-such-flag"])
    assert exc.value.code == 64


def test_stage_case_command_line(tmp_path):
    (tmp_path / "rendertest.json").write_text(json.dumps({"cases": [
        {"name": "shot", "stage": "shot.usda", "frames": "1-3", "render": {"size": "150x200", "no_movie": True}}]}))
    case = load_manifest(tmp_path).cases[0]
    assert case.kind == "stage" and case.reference == tmp_path.resolve() / "ref" / "shot"
    argv = case_argv(case, tmp_path / "out", tmp_path)
    assert argv == [sys.executable, "-m", "usdexpr", "render", "shot.usda", "--out", str(tmp_path / "out"),
                    "--frames", "1-3", "--size", "150x200", "--no-movie"]


def test_subprocess_exit_codes(tmp_path):
    m = _manifest(tmp_path / "m", [_case("gen", n=1)])
    exe = [sys.executable, "-m", "usdexpr", "render-test", str(m)]
    env = dict(os.environ)
    assert subprocess.run(exe, capture_output=True, env=env).returncode == 2  # no references yet: every frame extra
    assert subprocess.run(exe + ["--update"], capture_output=True, env=env).returncode == 0
    r = subprocess.run(exe, capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "[1/1] gen: running" in r.stderr and r.stdout.strip().endswith("cases passed")


SHOT = """#usda 1.0
(
    defaultPrim = "Shot"
    startTimeCode = 1
    endTimeCode = 2
    timeCodesPerSecond = 24
    upAxis = "Y"
    metersPerUnit = 0.01
)

def Xform "Shot"
{
    def Camera "Camera"
    {
        double3 xformOp:translate = (0, 0, 60)
        uniform token[] xformOpOrder = ["xformOp:translate"]
        float focalLength = 50
        float horizontalAperture = 20.955
        float verticalAperture = 15.716
    }

    def Xform "Head"
    {
        double3 xformOp:translate.timeSamples = {1: (0, 0, 0), 2: (2, 1, 0)}
        uniform token[] xformOpOrder = ["xformOp:translate"]

        def Mesh "Face"
        {
            int[] faceVertexCounts = [4]
            int[] faceVertexIndices = [0, 1, 2, 3]
            point3f[] points = [(-6, -6, 0), (6, -6, 0), (6, 6, 0), (-6, 6, 0)]
            normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (interpolation = "vertex")
            color3f[] primvars:displayColor = [COLOR]
        }
    }
}
"""


@pytest.mark.renderer
def test_stage_case_renders_updates_and_catches_a_change(tmp_path, capsys):
    m = tmp_path / "m"
    m.mkdir()
    (m / "shot.usda").write_text(SHOT.replace("COLOR", "(0.7, 0.3, 0.2)"))
    (m / "rendertest.json").write_text(json.dumps({"cases": [
        {"name": "shot", "stage": "shot.usda", "frames": "1-2", "render": {"size": "40x30"}, "timeout": 300}]}))
    code, out, _ = _cli([m, "--update", "--renderer-key", "none"], capsys)
    assert code == 0, out
    refs = sorted(p.name for p in (m / "ref" / "shot").iterdir())
    assert len(refs) == 2, refs
    assert _cli([m, "--renderer-key", "none"], capsys)[0] == 0  # same stage, same pixels
    (m / "shot.usda").write_text(SHOT.replace("COLOR", "(0.7, 0.5, 0.2)"))
    code, out, _ = _cli([m, "--renderer-key", "none"], capsys)
    assert code == 2 and out.count("shot: FAIL") == 2, out

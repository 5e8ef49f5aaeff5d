"""usdexpr compare: statistics and verdicts agree with OpenImageIO's idiff; folders, exit codes, diff images, JSON."""

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usdexpr.cli import main as cli_main
from usdexpr.compare import imagediff
from usdexpr.core import imagestats
from usdexpr.errors import InputError
from usdexpr.io.images import read_image, write_image

H, W = 48, 64


def _idiff():
    exe = shutil.which("idiff") or str(Path(sys.executable).with_name("idiff"))
    return exe if Path(exe).is_file() else None


IDIFF = _idiff()
needs_idiff = pytest.mark.skipif(IDIFF is None, reason="idiff (OpenImageIO wheel) not found")


def _codes(img):
    return img.astype(np.float32) / np.float32(255.0)


def _pairs():
    """(name, result, reference) 8-bit images as float, all from fixed seeds."""
    rng = np.random.default_rng(20061)
    base = rng.integers(20, 236, size=(H, W, 3))
    out = {"identical": base.copy()}
    noise1 = base + rng.integers(-1, 2, size=base.shape)  # +-1 code value everywhere
    out["noise_1lsb"] = noise1
    few = base.copy()  # 2-code-value errors on 1% of the pixels
    idx = rng.choice(H * W, size=int(0.01 * H * W), replace=False)
    few.reshape(-1, 3)[idx, 1] += 2
    out["noise_2lsb_1pct"] = few
    many = base.copy()  # on 5% of the pixels
    idx = rng.choice(H * W, size=int(0.05 * H * W), replace=False)
    many.reshape(-1, 3)[idx, 0] -= 2
    out["noise_2lsb_5pct"] = many
    shifted = base.copy()  # a 10x12 patch shifted by 3 pixels
    shifted[10:20, 20:32] = base[10:20, 23:35]
    out["shifted_patch"] = shifted
    hot = base.copy()
    hot[30, 41] = [255, 255, 255]
    out["hot_pixel"] = hot
    out["offset_1lsb"] = base + 1
    out["offset_3lsb"] = base + 3
    return [(name, _codes(np.clip(img, 0, 255)), _codes(base)) for name, img in out.items()]


THRESHOLD_SETS = {
    "default": dict(fail=0.004, failpercent=2, hardfail=0.012),
    "strict": dict(fail=1e-6, failpercent=0, hardfail=math.inf),
    "loose": dict(fail=0.004, failpercent=3, hardfail=math.inf, warn=0.002, warnpercent=0.5),
    "offset": dict(fail=0.012, failpercent=0, hardfail=0.02),
    "allow": dict(fail=0.004, failpercent=0, hardfail=0.012, allowfailures=1),
}

IDIFF_STATUS = {0: "pass", 1: "warn", 2: "fail"}


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("pairs")
    files = {}
    for name, res, ref in _pairs():
        files[name] = (write_image(d / f"{name}.result.png", res), write_image(d / f"{name}.ref.png", ref))
    return files


def _run_idiff(result, reference, t):
    cmd = [IDIFF, "-v"]
    for key, value in t.items():
        if not (isinstance(value, float) and math.isinf(value)):
            cmd += [f"-{key}", str(value)]
    r = subprocess.run(cmd + [str(result), str(reference)], capture_output=True, text=True, timeout=60)
    assert r.returncode in IDIFF_STATUS, r.stdout + r.stderr
    return r


def test_pairs_are_deterministic():
    a = _pairs()
    b = _pairs()
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a, b))


@needs_idiff
@pytest.mark.parametrize("tname", sorted(THRESHOLD_SETS))
def test_verdicts_agree_with_idiff(pair_files, tname):
    t = THRESHOLD_SETS[tname]
    statuses = set()
    for name, (res, ref) in pair_files.items():
        ours = imagediff.compare(read_image(res), read_image(ref), imagediff.Thresholds(**t))
        r = _run_idiff(res, ref, t)
        assert ours.status == IDIFF_STATUS[r.returncode], (name, tname, ours, r.stdout)
        statuses.add(ours.status)
        # idiff -v prints its counts: the failing-pixel count and max error must be ours too
        fails = re.search(r"(\d+) pixels \(.*?\) over " + re.escape(f"{t['fail']:g}") + r"\n", r.stdout)
        if fails:
            assert int(fails.group(1)) == ours.n_fail, (name, r.stdout)
        mx = re.search(r"Max error\s*=\s*([0-9.e+-]+)", r.stdout)
        assert mx and math.isclose(float(mx.group(1)), ours.max_error, rel_tol=1e-5, abs_tol=1e-12)
    assert len(statuses) >= 2, f"threshold set {tname} does not discriminate: {statuses}"


def test_expected_verdicts_default_thresholds():
    """The defaults' meaning, independent of idiff: 1 code value passes, a hot pixel fails."""
    got = {name: imagediff.compare(res, ref).status for name, res, ref in _pairs()}
    assert got == {"identical": "pass", "noise_1lsb": "pass", "noise_2lsb_1pct": "warn",
                   "noise_2lsb_5pct": "fail", "shifted_patch": "fail", "hot_pixel": "fail",
                   "offset_1lsb": "pass", "offset_3lsb": "fail"}


def test_statistics_match_oiio_compare(pair_files):
    import OpenImageIO as oiio

    for name, (res, ref) in pair_files.items():
        s = imagediff.compare(read_image(res), read_image(ref), imagediff.Thresholds(fail=0.004, warn=0.002))
        cr = oiio.ImageBufAlgo.compare(oiio.ImageBuf(str(res)), oiio.ImageBuf(str(ref)), 0.004, 0.002)
        assert (s.n_fail, s.n_warn) == (cr.nfail, cr.nwarn), name
        assert math.isclose(s.mean_error, cr.meanerror, rel_tol=1e-9, abs_tol=1e-15)
        assert math.isclose(s.rms_error, cr.rms_error, rel_tol=1e-9, abs_tol=1e-15)
        assert s.max_error == pytest.approx(cr.maxerror, rel=1e-7)
        if s.max_error:
            assert (s.max_x, s.max_y, s.max_c) == (cr.maxx, cr.maxy, cr.maxc), name
            assert s.psnr == pytest.approx(cr.PSNR, rel=1e-9)


def test_hot_pixel_location_and_psnr():
    a = np.full((8, 10, 3), 0.5, np.float32)
    b = a.copy()
    b[6, 3, 2] = 0.75
    s = imagediff.compare(b, a)
    assert (s.max_x, s.max_y, s.max_c, s.n_fail) == (3, 6, 2, 1)
    rms = math.sqrt(0.25 ** 2 / a.size)
    assert s.rms_error == pytest.approx(rms, rel=1e-6)
    assert s.psnr == pytest.approx(20 * math.log10(1 / rms), rel=1e-6)
    assert s.status == "fail" and "hardfail" in s.reasons[0]
    assert imagediff.compare(a, a).psnr == math.inf


def test_channel_padding_and_size_mismatch():
    a = np.full((4, 4, 3), 0.2, np.float32)
    rgba = np.concatenate([a, np.ones((4, 4, 1), np.float32)], axis=2)
    s = imagediff.compare(rgba, a, imagediff.Thresholds(failpercent=0))
    assert s.channels == 4 and s.max_c == 3 and s.n_fail == 16  # alpha read as 0 in the RGB image
    with pytest.raises(InputError, match="differ in size"):
        imagediff.compare(a, a[:3])


def test_nan_mismatch_fails():
    a = np.full((4, 4, 1), 0.5, np.float32)
    b = a.copy()
    b[1, 1, 0] = np.nan
    s = imagediff.compare(b, a)
    assert s.n_fail == 1 and s.max_error == math.inf and s.status == "fail"
    assert imagediff.compare(b, b.copy()).status == "pass"


def _brute_ssim_at(a, b, y, x, c1=1e-4, c2=9e-4):
    g = imagestats.gaussian_window()
    w = np.outer(g, g)
    r = len(g) // 2
    vals = []
    for ch in range(a.shape[2]):
        pa = a[y - r:y + r + 1, x - r:x + r + 1, ch].astype(np.float64)
        pb = b[y - r:y + r + 1, x - r:x + r + 1, ch].astype(np.float64)
        ma, mb = (w * pa).sum(), (w * pb).sum()
        va, vb = (w * (pa - ma) ** 2).sum(), (w * (pb - mb) ** 2).sum()
        cov = (w * (pa - ma) * (pb - mb)).sum()
        vals.append((2 * ma * mb + c1) * (2 * cov + c2) / ((ma ** 2 + mb ** 2 + c1) * (va + vb + c2)))
    return np.mean(vals)


def test_ssim_matches_windowed_definition():
    rng = np.random.default_rng(5)
    a = rng.random((30, 34, 3)).astype(np.float32)
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1).astype(np.float32)
    m, smap = imagestats.ssim(b, a, return_map=True)
    for y, x in [(5, 5), (12, 20), (24, 28)]:
        assert smap[y, x] == pytest.approx(_brute_ssim_at(b, a, y, x), abs=1e-10)
    assert m == pytest.approx(smap[5:25, 5:29].mean(), abs=1e-12)
    assert imagestats.ssim(a, b) == pytest.approx(m, abs=1e-12)  # symmetric
    assert imagestats.ssim(a, a) == pytest.approx(1.0, abs=1e-12)
    worse = np.clip(a + rng.normal(0, 0.2, a.shape), 0, 1)
    assert imagestats.ssim(worse, a) < m < 1


def test_ssim_constant_images_closed_form():
    va, vb = float(np.float32(0.3)), 0.5  # images are compared as float32
    a = np.full((20, 20, 1), va)
    b = np.full((20, 20, 1), vb)
    c1 = 1e-4
    expect = (2 * va * vb + c1) / (va ** 2 + vb ** 2 + c1)
    assert imagestats.ssim(a, b) == pytest.approx(expect, abs=1e-9)


def test_metric_verdicts():
    name, res, ref = _pairs()[1]  # noise_1lsb
    p = imagediff.compare(res, ref, imagediff.Thresholds(metric="psnr"))
    assert p.metric_value == pytest.approx(p.psnr) and p.status == "pass"
    assert imagediff.compare(res, ref, imagediff.Thresholds(metric="psnr", threshold=60)).status == "fail"
    s = imagediff.compare(res, ref, imagediff.Thresholds(metric="ssim"))
    assert 0.99 < s.metric_value < 1 and s.status == "pass"
    assert imagediff.compare(res, ref, imagediff.Thresholds(metric="ssim", threshold=0.99999)).status == "fail"
    with pytest.raises(InputError, match="unknown comparison metric"):
        imagediff.Thresholds(metric="mse")


@pytest.mark.skipif(not imagediff.flip_available(), reason="optional flip-evaluator not installed")
def test_flip_metric():
    _, res, ref = _pairs()[4]  # shifted patch
    mean, emap = imagediff.flip_error(ref, ref)
    assert mean == 0 and emap.shape == (H, W)
    mean, emap = imagediff.flip_error(res, ref)
    assert mean > 0 and emap[10:20, 20:32].mean() > 10 * emap[30:, :].mean()


def test_diff_image_heat():
    a = np.full((4, 4, 3), 0.8, np.float32)
    b = a.copy()
    b[0, 0] = 0.0
    d = imagediff.diff_image(b, a)
    assert d.shape == (4, 4, 3)
    assert np.allclose(d[0, 0], 1.0)  # saturated: white
    assert np.allclose(d[3, 3], 0.25 * 0.8)  # no error: dimmed reference grey


# ---------------------------------------------------------------- the CLI


def _cli(argv, capsys):
    code = cli_main.main(["compare", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def _frames(tmp_path):
    """A result folder and a reference folder of 4 numbered frames with known outcomes."""
    pairs = {n: (r, f) for n, r, f in _pairs()}
    res, ref = tmp_path / "result", tmp_path / "ref"
    write_image(res / "frame.0001.png", pairs["identical"][0])
    write_image(ref / "frame.0001.png", pairs["identical"][1])
    write_image(res / "frame.0002.png", pairs["hot_pixel"][0])
    write_image(ref / "frame.0002.png", pairs["hot_pixel"][1])
    write_image(res / "frame.0003.png", pairs["noise_1lsb"][0])
    write_image(ref / "frame.0003.png", pairs["noise_1lsb"][1])
    write_image(ref / "frame.0004.png", pairs["identical"][1])  # missing from the result
    write_image(res / "frame.0005.png", pairs["identical"][0])  # extra
    (ref / "llvmpipe").mkdir()  # subfolders are not frames
    return res, ref


def test_cli_folders_missing_extra_and_diffs(tmp_path, capsys):
    res, ref = _frames(tmp_path)
    diffs = tmp_path / "diffs"
    code, out, err = _cli([res, ref, "--diff-out", diffs, "-scale", str(1 / 0.012)], capsys)
    assert code == 2, err  # idiff's "failed"
    lines = out.strip().splitlines()
    assert len(lines) == 6
    assert lines[0].startswith("PASS") and "frame.0001" in lines[0]
    assert lines[1].startswith("FAIL") and "frame.0002" in lines[1] and "@ (41, 30, " in lines[1]
    assert lines[3].startswith("MISSING") and "frame.0004" in lines[3]
    assert lines[4].startswith("EXTRA") and "frame.0005" in lines[4]
    assert lines[-1] == "FAILED: 3 of 5 frames failed (1 missing, 1 extra, 1 over thresholds)"
    assert sorted(p.name for p in diffs.iterdir()) == ["frame.0002.diff.png"]  # failing frames only
    d = read_image(diffs / "frame.0002.diff.png")
    # the heat map, then the legend strip: black (error 0) on the left to white (1/scale) on the right
    assert d.shape == (H + imagediff.LEGEND_HEIGHT, W, 3) and np.allclose(d[30, 41], 1.0, atol=1 / 255)
    strip = d[H:]
    assert np.allclose(strip[1, 0], 0.0, atol=1 / 255) and np.allclose(strip[1, -1], 1.0, atol=1 / 255)
    assert np.allclose(strip[1, W // 2], imagediff.heat_colors(np.array([[(W // 2) / (W - 1)]]))[0, 0],
                       atol=1 / 255)
    # -scale F makes white an error of 1/F (idiff's -scale 1: white at an error of 1)
    _cli([res, ref, "--diff-out", tmp_path / "d1", "-scale", "1"], capsys)
    d1 = read_image(tmp_path / "d1" / "frame.0002.diff.png")
    want = imagediff.diff_image(read_image(res / "frame.0002.png"), read_image(ref / "frame.0002.png"), 1.0)
    np.testing.assert_allclose(d1[:H], want, atol=0.5 / 255 + 1e-6)
    assert d1[30, 41].min() < 0.9


def test_cli_pass_and_json(tmp_path, capsys):
    res, ref = _frames(tmp_path)
    for name in ("frame.0002.png", "frame.0005.png"):
        (res / name).unlink()
    (ref / "frame.0002.png").unlink()
    (ref / "frame.0004.png").unlink()
    code, out, _ = _cli([res, ref], capsys)
    assert code == 0 and out.strip().splitlines()[-1] == "PASSED: 2 frames"
    code, out, _ = _cli([res, ref, "--json", "--diff-out", tmp_path / "d"], capsys)
    assert code == 0
    obj = json.loads(out)
    assert set(obj) == {"passed", "exit_status", "result", "reference", "thresholds", "frames", "summary"}
    assert obj["passed"] is True and obj["summary"]["frames"] == 2
    assert obj["thresholds"]["fail"] == 0.004 and obj["thresholds"]["hardfail"] == 0.012
    f1 = obj["frames"][0]
    assert f1["name"] == "frame.0001" and f1["status"] == "pass" and f1["stats"]["psnr"] is None  # inf
    assert obj["frames"][1]["stats"]["max_error"] == pytest.approx(1 / 255, rel=1e-4)
    assert not (tmp_path / "d").exists()


def test_cli_json_failure_lists_missing(tmp_path, capsys):
    res, ref = _frames(tmp_path)
    code, out, _ = _cli([res, ref, "--json"], capsys)
    obj = json.loads(out)
    assert code == 2 and obj["passed"] is False and obj["exit_status"] == 2
    assert obj["summary"]["missing"] == ["frame.0004"] and obj["summary"]["extra"] == ["frame.0005"]
    assert [f["status"] for f in obj["frames"]] == ["pass", "fail", "pass", "missing", "extra"]


def test_cli_single_images_and_image_into_folder(tmp_path, capsys):
    res, ref = _frames(tmp_path)
    assert _cli([res / "frame.0001.png", ref / "frame.0001.png"], capsys)[0] == 0
    assert _cli([res / "frame.0002.png", ref], capsys)[0] == 2  # compares with ref/frame.0002.png
    code, out, _ = _cli([res / "frame.0002.png", ref, "--hardfail", "inf"], capsys)  # 1 px < 2%: warn
    assert code == 1 and out.startswith("WARN") and "with warnings" in out
    # idiff's single-dash flags are the same options
    assert _cli([res / "frame.0002.png", ref, "-hardfail", "inf"], capsys)[0] == 1
    assert _cli([res / "frame.0002.png", ref, "-hardfail", "inf", "-failpercent", "0"], capsys)[0] == 2
    assert _cli([res / "frame.0002.png", ref, "-hardfail", "inf", "-allowfailures", "1"], capsys)[0] == 0


def test_cli_unreadable_exit_4_and_usage_exit_64(tmp_path, capsys):
    """idiff's file error is 4; a usage error is 64 (idiff's own exits 1, its warning), apart from every verdict."""
    res, ref = _frames(tmp_path)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    code, _, err = _cli([bad, ref / "frame.0001.png"], capsys)
    assert code == 4 and "bad.png" in err
    code, _, err = _cli([tmp_path / "nope.png", ref / "frame.0001.png"], capsys)
    assert code == 4 and "does not exist" in err
    code, _, err = _cli([res, ref / "frame.0001.png"], capsys)
    assert code == 4 and "must be a folder" in err
    for argv in (["--fail", "-1"], ["--threshold", "3"], ["-nosuchflag"], ["-scale", "0"]):
        with pytest.raises(SystemExit) as exc:
            cli_main.main(["compare", str(res), str(ref), *argv])
        assert exc.value.code == 64, argv
    with pytest.raises(SystemExit) as exc:
        cli_main.main(["compare", "-", str(ref)])
    assert exc.value.code == 64 and "standard input" in capsys.readouterr().err


def test_cli_size_mismatch_fails(tmp_path, capsys):
    a = tmp_path / "a.png"
    b = tmp_path / "b.png"
    write_image(a, np.zeros((10, 12, 3)))
    write_image(b, np.zeros((12, 10, 3)))
    code, out, _ = _cli([a, b], capsys)
    assert code == 3 and out.startswith("SIZE") and "12x10" in out  # idiff's "different size"


def test_cli_subprocess_exit_codes(tmp_path):
    res, ref = _frames(tmp_path)
    exe = [sys.executable, "-m", "usdexpr", "compare"]
    r = subprocess.run(exe + [str(res / "frame.0003.png"), str(ref / "frame.0003.png")], capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stdout.strip().endswith("PASSED: 1 frame")
    r = subprocess.run(exe + [str(res), str(ref)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout.strip().splitlines()[-1].startswith("FAILED")
    r = subprocess.run(exe + [str(res / "frame.0002.png"), str(ref / "frame.0002.png"), "-hardfail", "inf"],
                       capture_output=True, text=True)
    assert r.returncode == 1 and r.stdout.startswith("WARN")


# ---------------------------------------------------------------- the project's own references (tests/ref)

REF = Path(__file__).parent / "ref"
#: The region whose weights test_perturbed_region_weights_fail_references perturbs.
PERTURBED_REGION = "mouth"


def _make_images():
    import importlib.util

    spec = importlib.util.spec_from_file_location("usdexpr_ref_make_images", REF / "make_images.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _ref_thresholds():
    from usdexpr.compare.manifest import load_manifest

    return load_manifest(REF).cases[0].thresholds  # one source: tests/ref/rendertest.json


def _compare_with_refs(out):
    from usdexpr.compare.frames import compare_folders, format_frame
    from usdexpr.compare.rendertest import current_renderer_key

    frames = compare_folders(out, REF / "images", _ref_thresholds(), variant=current_renderer_key())
    return frames, "\n".join(format_frame(f) for f in frames)


def test_reference_thresholds_are_the_documented_defaults():
    t = _ref_thresholds()
    assert (t.fail, t.failpercent, t.hardfail) == (0.004, 2, 0.012)
    readme = (REF / "README.md").read_text()
    assert all(s in readme for s in ("0.004", "2%", "0.012"))


@pytest.mark.slow
def test_sample_subject_matches_references(small_sample, small_subject, tmp_path):
    mk = _make_images()
    mk.produce(small_subject, small_sample, tmp_path)
    frames, report = _compare_with_refs(tmp_path)
    assert len(frames) == 2 * mk.N_EXPRESSIONS, report
    assert all(f.passed for f in frames), report


@pytest.mark.slow
def test_perturbed_region_weights_fail_references(small_sample, small_subject, tmp_path):
    """5% of another example mixed into one region's weights must fail every reference."""
    mk = _make_images()
    mk.produce(small_subject, small_sample, tmp_path, perturb=PERTURBED_REGION)
    frames, report = _compare_with_refs(tmp_path)
    assert len(frames) == 2 * mk.N_EXPRESSIONS, report
    assert all(f.status == "fail" for f in frames), report

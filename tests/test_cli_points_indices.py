"""Points files' index lists: repeats refused with the file named, without importing numpy.ma (start-up)."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from _synthetic_subject import tiny_layout
from usdexpr.errors import PointsFormatError
from usdexpr.io.layouts import load_layout
from usdexpr.io.points import read_known_points, read_sequence

ROOT = Path(__file__).resolve().parent.parent


def _points_file(path, indices, layout):
    rows = [[float(10 + i), float(20 + 2 * i)] for i in range(len(indices))]
    path.write_text(json.dumps({"layout": layout.name, "indices": indices, "points": rows}))
    return path


def test_known_points_take_distinct_indices_and_refuse_a_repeat(tmp_path):
    lay = tiny_layout()
    idx, pts = read_known_points(_points_file(tmp_path / "ok.json", [3, 0, 5], lay), lay)
    assert idx.tolist() == [3, 0, 5] and pts.tolist() == [[10.0, 20.0], [11.0, 22.0], [12.0, 24.0]]
    bad = _points_file(tmp_path / "repeat.json", [3, 0, 3], lay)
    with pytest.raises(PointsFormatError, match=r"repeat\.json: point indices must be distinct"):
        read_known_points(bad, lay)
    out = _points_file(tmp_path / "outside.json", [0, lay.n], lay)
    with pytest.raises(PointsFormatError, match=rf"outside\.json: .* in 0\.\.{lay.n - 1}"):
        read_known_points(out, lay)


def test_a_sequence_refuses_a_repeated_index(tmp_path):
    frames = [[[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]] * 2
    ok = tmp_path / "seq.json"
    ok.write_text(json.dumps({"indices": [4, 1, 2], "frames": frames}))
    assert read_sequence(ok)["indices"].tolist() == [4, 1, 2]
    bad = tmp_path / "seqrep.json"
    bad.write_text(json.dumps({"indices": [4, 1, 4], "frames": frames}))
    with pytest.raises(PointsFormatError, match=r"seqrep\.json: 'indices' repeats a point"):
        read_sequence(bad)


def test_reading_points_does_not_import_numpy_ma(tmp_path):
    lay = load_layout("ibug68")
    path = _points_file(tmp_path / "p.json", list(range(lay.n))[::-1], lay)
    code = textwrap.dedent(f"""
        import sys
        from usdexpr.io.layouts import load_layout
        from usdexpr.io.points import read_known_points
        idx, _ = read_known_points({str(path)!r}, load_layout("ibug68"))
        print(len(idx), "numpy.ma" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == [str(lay.n), "False"]
    assert np.array_equal(read_known_points(path, lay)[0], np.arange(lay.n)[::-1])

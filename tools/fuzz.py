"""Fuzz the readers and commands: hypothesis strategies (shared with tests/test_fuzz.py) and a longer run.

    python tools/fuzz.py --examples 2000 [--seed 0]

runs every reader strategy and the in-process commands (synth, infer, import-curves on a tiny
subject) for ``--examples`` inputs each and prints a table: cases tried, refused cleanly (exit 1/2
or a UsdExprError), accepted (exit 0), tracebacks (any other exception; the target is 0) and
outputs left behind by a failed command. Deterministic for a given ``--seed``.
"""

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

__all__ = ["json_points", "json_sequences", "pts_texts", "openface_rows", "npy_arrays", "layout_dicts",
           "run_command"]

NUMBERS = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False, width=64),
                    st.sampled_from([1e300, -1e300, 1e400, 0.5, 1e-300]))
JUNK = st.one_of(st.none(), st.booleans(), st.text(max_size=4), NUMBERS)


def _point():
    return st.one_of(st.lists(NUMBERS, min_size=2, max_size=2), st.lists(NUMBERS, min_size=3, max_size=3),
                     st.none(), JUNK, st.lists(JUNK, max_size=4))


def _nested(depth):
    return "[" * depth + "]" * depth


def json_points():
    """JSON texts of single-expression points files: valid, slightly wrong and absurd."""
    rows = st.lists(_point(), max_size=12)
    obj = st.fixed_dictionaries({"points": st.one_of(rows, JUNK)},
                                optional={"layout": st.one_of(st.sampled_from(["ict134", "ibug68", "tiny9"]), JUNK),
                                          "indices": st.one_of(st.lists(st.one_of(st.integers(-2, 200), JUNK),
                                                                        max_size=12), JUNK)})
    texts = st.one_of(obj.map(json.dumps), rows.map(json.dumps),
                      st.integers(1, 200_000).map(_nested),
                      st.sampled_from(['{"points": [[NaN, 1]]}', '{"points": [[Infinity, 1]]}', "", "{", "\xff"]),
                      st.text(max_size=40))
    return texts


def json_sequences():
    """JSON texts of points sequences."""
    frame = st.one_of(st.none(), st.lists(_point(), min_size=0, max_size=6), JUNK)
    obj = st.fixed_dictionaries({"frames": st.one_of(st.lists(frame, max_size=6), JUNK)},
                                optional={"fps": st.one_of(NUMBERS, JUNK, st.sampled_from([-24, 0, 1e400])),
                                          "indices": st.one_of(st.lists(st.one_of(st.integers(-2, 200), JUNK),
                                                                        max_size=6), JUNK),
                                          "layout": JUNK})
    return st.one_of(obj.map(json.dumps), st.integers(1, 200_000).map(lambda d: '{"frames": ' + _nested(d) + "}"))


def pts_texts():
    """iBUG .pts texts."""
    cell = st.one_of(NUMBERS.map(str), st.sampled_from(["nan", "inf", "x", ""]))
    line = st.lists(cell, min_size=0, max_size=3).map(" ".join)
    return st.builds(lambda n, body: f"version: 1\nn_points: {n}\n{{\n" + "\n".join(body) + "\n}\n",
                     st.one_of(st.integers(-1, 20).map(str), st.sampled_from(["x", "", "1e9"])),
                     st.lists(line, max_size=12))


def openface_rows():
    """OpenFace 2.0 CSV texts with fuzzed frame numbers, success flags, timestamps and landmarks."""
    hdr = ",".join(["frame", "face_id", "timestamp", "confidence", "success"] + [f"x_{i}" for i in range(68)]
                   + [f"y_{i}" for i in range(68)])
    frame = st.one_of(st.integers(-3, 2000).map(str), st.sampled_from(["nan", "inf", "1e9", "2.5", "", "x"]))
    value = st.one_of(st.floats(0, 640).map(lambda v: f"{v:.2f}"), st.sampled_from(["nan", "inf", "", "a"]))
    row = st.builds(lambda f, t, s, v: ",".join([f, "0", t, "0.9", s] + [v] * 136), frame,
                    st.one_of(st.floats(0, 100).map(lambda v: f"{v:.3f}"), st.sampled_from(["nan", "-1"])),
                    st.sampled_from(["1", "0", "x"]), value)
    return st.lists(row, max_size=6).map(lambda rows: "\n".join([hdr, *rows]) + "\n")


def npy_arrays():
    """Arrays of real, complex, bool and odd shapes, with NaN and infinities."""
    shapes = st.sampled_from([(9, 2), (9, 3), (3, 9, 2), (60, 2), (0, 2), (2,), (4, 4, 4, 4), (1, 0, 2), (5, 134, 2)])
    dtypes = st.sampled_from([np.float64, np.float32, np.int32, np.complex128, np.bool_, np.uint8])
    fill = st.sampled_from([0.0, 1.5, np.nan, np.inf, 1e300])
    def make(shape, dtype, value):
        if np.dtype(dtype).kind in "iub":  # integers and bools hold no NaN or infinity
            return np.full(shape, 3).astype(dtype)
        with np.errstate(over="ignore"):  # 1e300 as float32 is meant to overflow to infinity
            return np.full(shape, value).astype(dtype)

    return st.builds(make, shapes, dtypes, fill)


def layout_dicts():
    """Layout JSON dictionaries: the shipped ict134's keys with values replaced by junk."""
    from usdexpr.io.layouts import LAYOUT_DIR

    base = json.loads((LAYOUT_DIR / "ibug68.json").read_text())
    keys = sorted(base)
    return st.builds(lambda k, v, drop: {**{kk: vv for kk, vv in base.items() if kk != drop}, k: v},
                     st.sampled_from(keys), st.one_of(JUNK, st.lists(JUNK, max_size=3),
                                                      st.lists(st.integers(-5, 500), max_size=5)),
                     st.one_of(st.none(), st.sampled_from(keys)))


def run_command(argv):
    """Run ``usdexpr ARGV`` in-process; returns ``(exit status, stderr + stdout)`` (usage errors: 2)."""
    from usdexpr.cli.main import main

    buf = io.StringIO()
    with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(buf):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
        except Exception as exc:  # a traceback: what the fuzzing looks for
            rc = f"traceback: {type(exc).__name__}: {exc}"
    return rc, buf.getvalue()


def _run(args):
    from hypothesis import given, settings

    from usdexpr.errors import UsdExprError
    from usdexpr.io.layouts import load_layout
    from usdexpr.io.points import read_points
    from usdexpr.io.trackers import read_openface_csv, read_track

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from _synthetic_subject import tiny_subject

    from usdexpr.io.subject import write_subject

    tmp = Path(tempfile.mkdtemp(prefix="usdexpr-fuzz-"))
    subject = tmp / "subject" / "subject.usda"
    write_subject(tiny_subject(teeth=True), subject)
    table = {}

    def count(name, outcome):
        row = table.setdefault(name, {"tried": 0, "refused": 0, "accepted": 0, "tracebacks": 0, "left": 0})
        row["tried"] += 1
        row[outcome] += 1

    def reader(name, strategy, suffix, fn, write=lambda p, v: p.write_text(v)):
        @settings(max_examples=args.examples, deadline=None, database=None, derandomize=True)
        @given(strategy)
        def go(value):
            p = tmp / f"in{suffix}"
            write(p, value)
            try:
                fn(p)
                count(name, "accepted")
            except UsdExprError:
                count(name, "refused")
            except Exception as exc:
                count(name, "tracebacks")
                print(f"{name}: {type(exc).__name__}: {exc}", file=sys.stderr)
        go()

    reader("points JSON", json_points(), ".json", read_points)
    reader("JSON sequence", json_sequences(), ".json", read_track)
    reader(".pts", pts_texts(), ".pts", read_points)
    reader("OpenFace CSV", openface_rows(), ".csv", read_openface_csv)
    reader(".npy", npy_arrays(), ".npy", read_points, write=lambda p, v: np.save(p, v))
    reader("layout JSON", layout_dicts(), ".json", load_layout, write=lambda p, v: p.write_text(json.dumps(v)))
    def command_run(command):
        @settings(max_examples=max(args.examples // 10, 10), deadline=None, database=None, derandomize=True)
        @given(json_points())
        def go(text):
            pts = tmp / "p.json"
            pts.write_text(text)
            out = tmp / {"synth": "z.png", "infer": "f.json", "import-curves": "d.usda"}[command]
            out.unlink(missing_ok=True)
            argv = ([command, subject, pts, "--out", out] if command != "import-curves"
                    else [command, pts, "--layout", "ict134", "--out", out])
            rc, err = run_command(argv)
            name = f"usdexpr {command}"
            if not isinstance(rc, int) or "internal error" in err or "Traceback" in err:
                count(name, "tracebacks")
                print(f"{name}: {rc} {err.strip()[:300]}", file=sys.stderr)
            elif rc == 0:
                count(name, "accepted")
            else:
                count(name, "refused")
                if out.exists():
                    table[name]["left"] += 1
        go()

    for command in ("synth", "infer", "import-curves"):
        command_run(command)
    print(f"| input | tried | refused cleanly | accepted | tracebacks | outputs left by a failure |")
    print("|---|---|---|---|---|---|")
    for name, r in table.items():
        print(f"| {name} | {r['tried']} | {r['refused']} | {r['accepted']} | {r['tracebacks']} | {r['left']} |")
    return 1 if any(r["tracebacks"] or r["left"] for r in table.values()) else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--examples", type=int, default=500, help="inputs per reader (commands: a tenth)")
    sys.exit(_run(ap.parse_args()))

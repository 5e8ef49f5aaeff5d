"""Shared helpers of the tools/bench_*.py scripts: a baseline tree, its modules beside ours, timed CLI runs.

The baseline is a tree of the package at a git revision (``git archive REV
usdexpr schemas``, read-only on the repository: nothing in its index or
working tree changes), run by putting it first on ``PYTHONPATH``; the current
code is the working tree, run the same way. Runs alternate between the two
so the machine's load falls on both alike.
"""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def baseline_tree(rev="HEAD", into=None):
    """Extract ``usdexpr`` and ``schemas`` of git revision ``rev`` into a folder; return the folder."""
    into = Path(into or tempfile.mkdtemp(prefix="usdexpr-baseline-"))
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "usdexpr", "schemas"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    # data the package finds beside itself (the sample face model) and git does not carry
    for name in ("samples",):
        if (REPO / name).exists() and not (into / name).exists():
            (into / name).symlink_to(REPO / name)
    return into


def import_baseline(tree, *modules):
    """Import ``modules`` (e.g. ``"core.synthesis"``) of the package in ``tree/usdexpr`` as
    ``usdexpr_baseline.MODULE``, beside this process's own ``usdexpr`` (its modules import each other
    relatively); returns the module objects in order."""
    import importlib
    import shutil

    with tempfile.TemporaryDirectory() as tmp:
        shutil.copytree(Path(tree) / "usdexpr", Path(tmp) / "usdexpr_baseline",
                        ignore=shutil.ignore_patterns("__pycache__"))
        sys.path.insert(0, tmp)
        try:
            return [importlib.import_module(f"usdexpr_baseline.{m}") for m in modules]
        finally:
            sys.path.remove(tmp)


def alternate_runs(script, baseline_tree, rounds, argv, tmp, quiet=False):
    """Run ``python SCRIPT *argv(kind, round, out)`` with the baseline tree first on ``PYTHONPATH``
    (``kind`` ``"baseline"``) and with this tree (``"current"``), alternately, ``rounds`` times; each
    run writes its JSON result to ``out`` (a path in ``tmp``). Returns ``{kind: [result, ...]}``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    trees = {"baseline": dict(env, PYTHONPATH=str(Path(baseline_tree).resolve())), "current": env}
    runs = {k: [] for k in trees}
    for i in range(rounds):
        for kind, e in trees.items():
            out = Path(tmp) / f"{kind}{i}.json"
            subprocess.run([sys.executable, str(script), *map(str, argv(kind, i, out))], env=e, check=True,
                           stdout=subprocess.DEVNULL if quiet else None)
            runs[kind].append(json.loads(out.read_text()))
    return runs


def run_cli(src, argv, cwd):
    """Run ``python -m usdexpr ARGV`` with ``src`` first on the path; return (wall s, progress lines, json)."""
    env = dict(os.environ, PYTHONPATH=str(src), PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "egl"))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "usdexpr", *map(str, argv), "--progress", "json", "--json"],
                       cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"usdexpr {' '.join(map(str, argv))} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    lines = [json.loads(x) for x in r.stderr.splitlines() if x.startswith("{")]
    return wall, lines, json.loads(r.stdout)


def median(values):
    v = sorted(values)
    n = len(v)
    if not n:
        return float("nan")
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])

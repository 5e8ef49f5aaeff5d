"""Benchmark ``usdexpr synth`` of one frame as a whole process: wall, CPU, peak memory, and the split.

Runs, interleaved, ``--repeat`` times each:

- ``baseline``: ``python -m usdexpr synth`` of another source tree
  (``--baseline-tree``, e.g. ``git archive HEAD usdexpr schemas | tar -x -C /tmp/base``),
  put first on ``PYTHONPATH``;
- ``no-cache``: this tree with ``USDEXPR_SUBJECT_CACHE=0`` (the stage opened, checked and
  decoded every time);
- ``cached``: this tree with a fresh subject cache (``.subject.usda.cache/``; with the
  synthesizer's per-subject arrays in it, where the tree keeps them);
- ``baseline-cached`` (with ``--baseline-subject COPY``): the baseline tree with a fresh cache
  of its own beside a copy of the subject;

plus, once, ``cold``: the run that writes the cache (the second after it is removed: the first
records the subject's files). ``--cached-only`` leaves out the two kinds without a cache (each
takes seconds), so that many rounds of ``cached`` against ``baseline-cached`` fit.

Bytecode: before timing, every tree's ``usdexpr`` package is compiled (``compileall``, into its
``__pycache__`` folders, as an installed package has it), because where
``PYTHONDONTWRITEBYTECODE`` is set (this project's environment sets it) a module whose
``.pyc`` is missing or older than its source is compiled again by every process, tens of
milliseconds for the modules a command imports; ``--no-compile`` times the trees as they are.
The split of a ``cached`` run: the interpreter's start (``python -c pass``), the imports
the command needs (``python -c 'import ...'``, the same modules, with the garbage collector paused and
then frozen as the command does), the synthesis itself (the
milliseconds ``usdexpr synth`` reports on stderr) and the rest (reading the points, opening
the cache, the Synthesizer's set-up, writing the PNG). Wall and CPU times are medians (beside the
fastest run, and the median of each round's difference from the baseline-cached run of the same round);
peak memory is the child's ``ru_maxrss``.

    python tools/bench_synth_process.py /tmp/t23a/subject/subject.usda /tmp/t23a/S/heldout/h01_grimace.json \\
        --baseline-tree /tmp/t23a/base [--baseline-subject /tmp/copy/subject.usda] --repeat 7 [--cached-only]

The outputs of every run are compared byte for byte (same inputs, same code: same PNG).
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

IMPORTS = ("import usdexpr.cli.main, usdexpr.cli.synth, usdexpr.io.checks, usdexpr.io.cache, "
           "usdexpr.pipeline.synthesize, usdexpr.pipeline.complete")


def run(cmd, env, cwd="/"):
    """``(wall s, cpu s, peak rss MiB, stderr)`` of one child process, run outside every source tree (``python -m``
    puts the working folder first on ``sys.path``)."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = p.stderr.read().decode()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}): {err}")
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0, err


def synth_ms(err):
    m = re.search(r" in (\d+) ms", err)
    return float(m.group(1)) if m else float("nan")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("subject")
    parser.add_argument("points")
    parser.add_argument("--baseline-tree", help="a source tree (with usdexpr/) to compare against")
    parser.add_argument("--baseline-subject",
                        help="a copy of SUBJECT for the baseline tree, run with its own subject cache (kind "
                             "'baseline-cached'; one cache would be rewritten by each tree in turn)")
    parser.add_argument("--tree", help="the source tree to time (default: the usdexpr this python imports)")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cached-only", action="store_true",
                        help="time only the kinds with a cache (cached, baseline-cached): no 'no-cache', 'baseline'")
    parser.add_argument("--no-compile", action="store_true",
                        help="do not compile the trees' bytecode first (time them as they are)")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)

    from usdexpr.io.cache import CACHE_ENV, clear_cache

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", CACHE_ENV)}
    if args.tree:
        env["PYTHONPATH"] = str(Path(args.tree).resolve())
    envs = {"cached": dict(env), "no-cache": dict(env, **{CACHE_ENV: "0"})}
    if args.baseline_tree:
        base_env = dict(env, PYTHONPATH=str(Path(args.baseline_tree).resolve()))   # replaces --tree
        envs = {"baseline": dict(base_env, **{CACHE_ENV: "0"}), **envs}
        if args.baseline_subject:
            envs["baseline-cached"] = base_env
    if args.cached_only:
        envs = {k: v for k, v in envs.items() if k in ("cached", "baseline-cached")}
    py = sys.executable
    args.subject, args.points = str(Path(args.subject).resolve()), str(Path(args.points).resolve())
    trees = {}
    for kind, e in envs.items():  # the tree each kind runs, checked
        trees[kind] = subprocess.run([py, "-c", "import usdexpr; print(usdexpr.__file__)"], env=e, cwd="/",
                                     capture_output=True, text=True, check=True).stdout.strip()
        print(f"{kind:9s} runs {Path(trees[kind]).parent.parent}")
    if not args.no_compile:
        for package in sorted({str(Path(t).parent) for t in trees.values()}):
            subprocess.run([py, "-m", "compileall", "-q", package], env=env, cwd="/", check=True,
                           stdout=subprocess.DEVNULL)
    if args.baseline_tree and trees.get("baseline", trees.get("baseline-cached")) == trees["cached"]:
        raise SystemExit(f"the baseline tree {args.baseline_tree} is not the one imported")
    subjects = {k: args.subject for k in envs}
    if "baseline-cached" in envs:
        subjects["baseline-cached"] = str(Path(args.baseline_subject).resolve())
    res = {k: [] for k in envs}
    outputs = {}
    with tempfile.TemporaryDirectory() as tmp:
        def synth(kind, name):
            out = Path(tmp) / f"{name}.png"
            r = run([py, "-m", "usdexpr", "synth", subjects[kind], args.points, "--out", str(out)], envs[kind])
            outputs.setdefault(kind, out.read_bytes())
            if outputs[kind] != out.read_bytes():
                raise SystemExit(f"{kind}: two runs gave different images")
            return r

        clear_cache(args.subject)
        synth("cached", "first")  # records the subject's files
        cold = synth("cached", "cold")  # the same files again: writes the cache
        if "baseline-cached" in envs:
            clear_cache(subjects["baseline-cached"])
            synth("baseline-cached", "first")
            synth("baseline-cached", "cold")
        start, imports = [], []
        for i in range(args.repeat):  # interleaved, so that a change of the machine's load hits every kind alike
            for kind in envs:
                res[kind].append(synth(kind, f"{kind}{i}"))
            start.append(run([py, "-c", "pass"], env)[:3])
            # as the command imports them: the collector paused, then frozen (usdexpr.cli.main.main, process=True)
            # with OpenBLAS on one thread unless the environment says otherwise, as usdexpr.cli.main.run sets it
            imports.append(run([py, "-c", "import os; os.environ.setdefault('OPENBLAS_NUM_THREADS', '1'); "
                                f"import gc; gc.disable(); {IMPORTS}; gc.freeze()"], env)[:3])
        same = outputs["cached"] == outputs.get("no-cache", outputs["cached"])
        same_as_baseline = (outputs.get("baseline", outputs.get("baseline-cached")) == outputs["cached"]
                            if args.baseline_tree else None)

    def med(rows, i):
        return float(np.median([r[i] for r in rows]))

    out = {"subject": args.subject, "points": args.points, "repeat": args.repeat, "cpus": os.cpu_count(),
           "trees": trees, "compiled": not args.no_compile,
           "load_average": os.getloadavg()[0], "cached_equals_uncached": same,
           "cached_equals_baseline": same_as_baseline,
           "cold": {"wall_s": cold[0], "cpu_s": cold[1], "peak_mib": cold[2], "synthesis_ms": synth_ms(cold[3])}}
    for kind, rows in res.items():
        out[kind] = {"wall_s": med(rows, 0), "cpu_s": med(rows, 1), "peak_mib": med(rows, 2),
                     "synthesis_ms": float(np.median([synth_ms(r[3]) for r in rows])),
                     "wall_all": [round(r[0], 3) for r in rows]}
    c = out["cached"]
    split = {"interpreter_s": med(start, 0), "imports_s": med(imports, 0) - med(start, 0),
             "synthesis_s": c["synthesis_ms"] / 1e3}
    split["rest_s"] = c["wall_s"] - split["interpreter_s"] - split["imports_s"] - split["synthesis_s"]
    split["beyond_synthesis_s"] = c["wall_s"] - split["synthesis_s"]
    split["imports_cpu_s"] = med(imports, 1) - med(start, 1)
    out["cached_split"] = split
    ref = out.get("baseline-cached")
    for kind in res:
        o = out[kind]
        ratio = f"  x{o['wall_s'] / ref['wall_s']:.3f} of baseline-cached" if ref is not None else ""
        if ref is not None and kind != "baseline-cached":   # run by run: the two kinds ran one after the other
            o["paired_diff_ms"] = 1e3 * float(np.median(np.subtract(o["wall_all"], ref["wall_all"])))
            ratio += f" (paired difference median {o['paired_diff_ms']:+.1f} ms)"
        print(f"{kind:9s} wall {o['wall_s'] * 1e3:.0f} ms (min {min(o['wall_all']) * 1e3:.0f})  "
              f"cpu {o['cpu_s'] * 1e3:.0f} ms  "
              f"peak {o['peak_mib']:.0f} MiB  (synthesis {o['synthesis_ms']:.0f} ms, "
              f"beyond it {o['wall_s'] * 1e3 - o['synthesis_ms']:.0f} ms){ratio}")
    o = out["cold"]
    print(f"{'cold':9s} wall {o['wall_s']:.2f} s  cpu {o['cpu_s']:.2f} s  peak {o['peak_mib']:.0f} MiB  "
          "(the run that writes the cache)")
    print(f"cached split: interpreter {split['interpreter_s']:.3f} s, imports {split['imports_s']:.3f} s "
          f"(cpu {split['imports_cpu_s']:.3f} s), synthesis {split['synthesis_s']:.3f} s, "
          f"rest {split['rest_s']:.3f} s; load average {out['load_average']:.1f} on {os.cpu_count()} CPUs")
    print(f"cached image equals uncached: {same if 'no-cache' in res else '(not run)'}" +
          (f"; equals the baseline's: {same_as_baseline}" if args.baseline_tree else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

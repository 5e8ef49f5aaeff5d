"""Time ``usdexpr map`` (no rendering): the working tree against a git revision, in one run; then where
the time of a frame goes, and the texture encoders.

1. End to end: ``usdexpr map --subject S --driver D --out ... --frames F``
   of the baseline (``--rev`` or ``--baseline-tree``) and of the current
   tree (``--tree``, default this working tree) with each ``--workers``
   count, alternating (``--repeats`` each). Per run: the process's wall and
   CPU time, the command's ``seconds`` (from reading the inputs through the
   stage's commit, textures included), frames a second over those seconds,
   and the median per-frame seconds of the progress lines after the first.
   Every run's files (stage, layers, textures) are compared byte for byte
   with the baseline's first run.
2. Where a frame's time goes (one thread): completion of the untracked
   points, fold repair, synthesis, the 3D head pose hook, the texture-space
   resampling and fill of a 3D face, the PNG encode (the shot's texture
   compression) and write, and the USD time samples (``ShotWriter.write_frame``
   less the texture, which it hands to its writer thread), wall and CPU
   medians over ``--steps`` frames; plus the head-pose tracking that ``map``
   does once before the first frame, of the whole driver and of the rows
   ``--frames`` needs. Run for the baseline and the current tree in child
   processes, alternating (``--breakdown-rounds``), then for the current tree
   in this process with the shape prior's completion solved whole per frame
   against the fit made once per known set (``PriorFit``), with their largest
   difference.
3. Encoders: one 600x800 texture (a synthesized frame through the texture
   space) written by ``write_image`` with each PNG compression (``rle``,
   ``rle-avg``, zlib levels) and each lossless EXR compression, encoded by
   ``cv2.imencode`` with zlib's RLE and each single PNG row filter, and by
   OpenImageIO's PNG writer at levels 1 and 6, median ms and file size.

    python tools/bench_map.py --subject S/subject.usda --driver D/driver.usda [--frames 1-48]
        [--repeats 2] [--steps 12] [--rev HEAD | --baseline-tree DIR] [--tree DIR] [--workers 1,2]
        [--breakdown-rounds 1]
"""

import argparse
import hashlib
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# the breakdown below runs map's steps in this process with numpy's OpenBLAS on one thread, as the usdexpr
# command runs them (usdexpr.cli.main.run); the map processes get the environment as it was given
USER_BLAS_THREADS = os.environ.get("OPENBLAS_NUM_THREADS")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench_common import REPO, baseline_tree, median  # noqa: E402


def run_map(src, argv, cwd):
    """``python -m usdexpr map ARGV --progress json --json`` with ``src`` first on the path:
    ``(wall s, CPU s of the child, progress lines, the JSON it printed)``."""
    env = dict(os.environ, PYTHONPATH=str(src), PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "egl"))
    if USER_BLAS_THREADS is None:
        env.pop("OPENBLAS_NUM_THREADS", None)
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "usdexpr", "map", *map(str, argv), "--progress", "json", "--json"],
                         cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate()
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"usdexpr map {' '.join(map(str, argv))} failed ({p.returncode}):\n{err[-2000:]}")
    lines = [json.loads(x) for x in err.splitlines() if x.startswith("{")]
    return wall, ru, lines, json.loads(out)


def digest(folder):
    """``{relative path: sha256}`` of every file a map run wrote under ``folder`` (stage, layers, textures).

    In the ``.usda`` stage, the subject's path it records and the content version made from it are left
    out (``--baseline-subject`` runs the baseline on a copy of the subject elsewhere)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file():
            continue
        data = p.read_bytes()
        if p.suffix == ".usda":
            data = re.sub(rb'(string expr:subject|string version) = "[^"]*"', rb"\1 = ...", data)
        out[p.relative_to(folder).as_posix()] = hashlib.sha256(data).hexdigest()
    return out


def end_to_end(a, work):
    base = Path(a.baseline_tree) if a.baseline_tree else baseline_tree(a.rev, work / "baseline-src")
    cur = Path(a.tree) if a.tree else REPO
    runs = {f"baseline ({a.baseline_tree or a.rev})": (base, [], a.baseline_subject or a.subject)}
    for w in a.workers:
        runs[f"current, {w or 'default'} workers"] = (cur, ["--workers", str(w)] if w else [], a.subject)
    stats = {k: [] for k in runs}
    for rep in range(a.repeats):
        for i, (name, (src, extra, subject)) in enumerate(runs.items()):
            out = work / f"run{i}-{rep}" / "shot.usda"
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            wall, after, lines, doc = run_map(src, ["--subject", Path(subject).resolve(), "--driver",
                                                    Path(a.driver).resolve(), "--out", out, "--frames", a.frames,
                                                    *extra], cwd=work)
            cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
            per = [x["seconds"] for x in lines]
            n = doc["frames"]
            stats[name].append((wall, cpu, doc["seconds"], n / doc["seconds"], median(per[1:]), out.parent))
            print(f"{name:24s} run {rep}: wall {wall:6.2f} s, cpu {cpu:6.2f} s, map {doc['seconds']:6.2f} s = "
                  f"{n / doc['seconds']:5.2f} frames/s, {1e3 * median(per[1:]):6.1f} ms a frame in the loop",
                  flush=True)
    print(f"\n{n} frames of {a.driver} onto {a.subject}; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    print(f"{'':24s} {'wall s':>8s} {'cpu s':>8s} {'map s':>8s} {'frames/s':>9s} {'ms/frame':>9s}  "
          f"(medians over {a.repeats})")
    meds = {}
    for name, rows in stats.items():
        m = [median([r[k] for r in rows]) for k in range(5)]
        meds[name] = m
        print(f"{name:24s} {m[0]:8.2f} {m[1]:8.2f} {m[2]:8.2f} {m[3]:9.2f} {1e3 * m[4]:9.1f}")
    names = list(stats)
    for name in names[1:]:
        print(f"{name}: {meds[names[0]][2] / meds[name][2]:.2f}x the baseline's map seconds, "
              f"{meds[names[0]][4] / meds[name][4]:.2f}x a frame in the loop, "
              f"{meds[names[0]][1] / meds[name][1]:.2f}x its CPU")
    ref = digest(stats[names[0]][0][5])
    for name in names:
        same = all(digest(r[5]) == ref for r in stats[name])
        print(f"{name}: every file byte-identical to the baseline's first run: {same} ({len(ref)} files; "
              "in the stage, the subject's path and content version left out)")


def breakdown(a):
    """Time map's steps frame by frame in this process (the ``usdexpr`` on the path: ``--tree``'s or the
    baseline's when run by :func:`breakdown_runs`); print wall and CPU medians a frame."""
    import usdexpr.io.shot as shot_module
    from usdexpr.io.checks import open_subject
    from usdexpr.io.driver import read_driver
    from usdexpr.io.images import write_image
    from usdexpr.io.shot import ShotWriter, parse_frame_list
    from usdexpr.pipeline.complete import Completer
    from usdexpr.pipeline.headpose import map_frame_hook
    from usdexpr.pipeline.map import (complete_frame, frame_selection, performer_camera, prepare_mapping,
                                      repair_folds, subject_mesh)
    from usdexpr.pipeline.settings import DEFAULTS

    import usdexpr
    print(f"\nusdexpr from {Path(usdexpr.__file__).parent}")
    subject, track = open_subject(a.subject), read_driver(a.driver)
    lay = subject.layout
    mapped = frame_selection(track, parse_frame_list(a.frames))
    sel = mapped[: a.steps]
    intrinsics = performer_camera(subject, None, a.subject)
    t, c = time.perf_counter(), time.process_time()
    hook, _ = map_frame_hook(subject, track, intrinsics=intrinsics)
    pose_all = (time.perf_counter() - t, time.process_time() - c)
    pose_rows = None
    if "rows" in map_frame_hook.__code__.co_varnames:   # the tree estimates only the rows the frames need
        t, c = time.perf_counter(), time.process_time()
        map_frame_hook(subject, track, intrinsics=intrinsics, rows=mapped)
        pose_rows = (time.perf_counter() - t, time.process_time() - c)
    mapping = prepare_mapping(subject, track)
    completer = None if mapping.full_set else Completer(subject, DEFAULTS, source=a.subject)
    if completer is not None:
        completer.prepare()
    syn = DEFAULTS.synthesizer(subject)
    face_mesh, camera = subject_mesh(subject)
    ref = lay.with_margin(np.asarray(subject.standard, dtype=np.float64))
    collapsible = set(np.asarray(lay.collapsible, dtype=np.int64).tolist())
    work = Path(tempfile.mkdtemp(prefix="bench-map-steps-"))
    writer = ShotWriter(work / "shot.usda", subject.size, track.fps, (int(track.frame_numbers[sel[0]]),
                        int(track.frame_numbers[sel[-1]])), [r.name for r in lay.regions], syn.example_names,
                        camera=camera, mesh=face_mesh)
    png = {"compression": shot_module.TEXTURE_PNG_COMPRESSION} if hasattr(shot_module, "TEXTURE_PNG_COMPRESSION") \
        else {}
    steps = {k: [] for k in ("complete", "repair", "synthesize", "head pose", "texture space", "png encode+write",
                             "usd samples")}
    cpu = {k: [] for k in steps}
    nums = np.asarray(track.frame_numbers)
    image = None
    if writer.space is not None:
        writer.space.apply(np.zeros((subject.size[1], subject.size[0], 3), np.float32))   # its one-off fill set-up
    for f in sel:
        t = [(time.perf_counter(), time.process_time())]
        pts = complete_frame(mapping, track.indices, f, completer)
        t.append((time.perf_counter(), time.process_time()))
        pts, _, _ = repair_folds(pts, mapping.neutral, lay, ref, collapsible)
        t.append((time.perf_counter(), time.process_time()))
        res = syn.synthesize(pts, method=DEFAULTS.method)
        t.append((time.perf_counter(), time.process_time()))
        extra = hook(int(nums[f]), pts, res, f)
        t.append((time.perf_counter(), time.process_time()))
        tex = writer.space.apply(res.image, None) if writer.space is not None else res.image
        t.append((time.perf_counter(), time.process_time()))
        write_image(work / "t.png", tex, **png)
        t.append((time.perf_counter(), time.process_time()))
        writer.write_frame(int(nums[f]), res.image, pts, res.weights, mapping.result.similarity[f], **extra)
        writer._textures.wait()   # the texture job of write_frame, not counted in its USD samples
        t.append((time.perf_counter(), time.process_time()))
        for i, k in enumerate(list(steps)[:-1]):
            steps[k].append(t[i + 1][0] - t[i][0])
            cpu[k].append(t[i + 1][1] - t[i][1])
        # write_frame less its texture job (space + encode, timed just before)
        steps["usd samples"].append(max((t[7][0] - t[6][0]) - (t[6][0] - t[4][0]), 0.0))
        cpu["usd samples"].append(max((t[7][1] - t[6][1]) - (t[6][1] - t[4][1]), 0.0))
        image = tex
    writer.abort()
    print(f"where a frame's time goes (one thread, median of {len(sel)} frames; ms wall / ms CPU):")
    total = total_cpu = 0.0
    for k, v in steps.items():
        total += median(v)
        total_cpu += median(cpu[k])
        print(f"  {k:18s} {1e3 * median(v):7.1f} {1e3 * median(cpu[k]):7.1f}")
    print(f"  {'sum':18s} {1e3 * total:7.1f} {1e3 * total_cpu:7.1f}   = {1 / total_cpu:.1f} frames/s a core of CPU")
    print(f"  head-pose tracking of the whole driver, once before the first frame: {pose_all[0]:.2f} s wall, "
          f"{pose_all[1]:.2f} s CPU ({1e3 * pose_all[1] / len(track.frame_numbers):.1f} ms CPU a driver frame, "
          f"{len(track.frame_numbers)} frames)")
    if pose_rows is not None:
        print(f"  head-pose tracking of the rows frames {a.frames} need: {pose_rows[0]:.2f} s wall, "
              f"{pose_rows[1]:.2f} s CPU")
    if completer is not None and completer.inference == "prior" and not a.breakdown_only:
        completion(track, mapping, completer, subject, sel)
    return image, work


def breakdown_runs(a, work):
    """:func:`breakdown` of the baseline and of the current tree, each in a child process with that tree
    first on the path (``--breakdown-only``), alternating ``--breakdown-rounds`` times."""
    base = Path(a.baseline_tree) if a.baseline_tree else baseline_tree(a.rev, work / "baseline-src")
    cur = Path(a.tree) if a.tree else REPO
    trees = [("baseline", base, a.baseline_subject or a.subject), ("current", cur, a.subject)]
    for rnd in range(a.breakdown_rounds):
        for name, src, subject in trees:
            env = dict(os.environ, PYTHONPATH=str(src), PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "egl"),
                       OPENBLAS_NUM_THREADS="1")
            out = subprocess.run([sys.executable, __file__, "--subject", str(subject), "--driver", a.driver,
                                  "--frames", a.frames, "--steps", str(a.steps), "--breakdown-only"],
                                 env=env, capture_output=True, text=True)
            if out.returncode != 0:
                raise SystemExit(f"the {name} breakdown failed:\n{out.stderr[-2000:]}")
            print(f"\n[{name} breakdown, round {rnd + 1}]" + out.stdout.rstrip())


def completion(track, mapping, completer, subject, sel, rounds=3):
    """The shape prior's completion of the frames ``sel``: ``prior_fit`` solved whole per frame (as ``map``
    did before) against the ``PriorFit`` made once for the known set (``Completer``), interleaved."""
    from usdexpr.core.propagation import PriorFit, prior_fit

    idx, disp = track.indices, mapping.result.displacements
    noise = float(completer.settings.prior_noise)
    t = time.perf_counter()
    fit = PriorFit(idx, subject.prior, noise)
    once = time.perf_counter() - t
    per = {"per frame": [], "once per known set": []}
    cpu = {k: 0.0 for k in per}
    diff = 0.0
    for _ in range(rounds):
        for f in sel:
            for k in per:
                t, c = time.perf_counter(), time.process_time()
                out = prior_fit(idx, disp[f], subject.prior, noise) if k == "per frame" else fit(disp[f])
                per[k].append(time.perf_counter() - t)
                cpu[k] += time.process_time() - c
                if k == "per frame":
                    ref = out
            diff = max(diff, float(np.abs(out - ref).max()))
    n = rounds * len(sel)
    print(f"\ncompletion by the shape prior ({len(idx)} known points, {rounds} x {len(sel)} frames; median ms, "
          f"CPU ms a frame): " + ", ".join(f"{k} {1e3 * median(v):.2f} / {1e3 * cpu[k] / n:.2f}"
                                           for k, v in per.items())
          + f"; making the fit once {1e3 * once:.1f} ms; max |difference| {diff:g} px")


def encoders(image, work, repeat):
    import cv2
    import OpenImageIO as oiio

    from usdexpr.io.images import EXR_COMPRESSIONS, write_image

    def timed(fn):
        ts = []
        for _ in range(repeat):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return 1e3 * median(ts)

    h, w = image.shape[:2]
    print(f"\nencoders, one {w}x{h} texture (median of {repeat}; ms, kB):")
    u8 = np.clip(np.rint(np.clip(image, 0, 1) * 255), 0, 255).astype(np.uint8)
    for level in (1, 6):
        p = work / f"oiio{level}.png"

        def oiio_png():
            spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
            spec.attribute("png:compressionLevel", level)
            out = oiio.ImageOutput.create(str(p))
            out.open(str(p), spec)
            out.write_image(u8)
            out.close()
        ms = timed(oiio_png)
        print(f"  OpenImageIO PNG level {level:<5d} {ms:7.1f} ms {p.stat().st_size / 1e3:8.1f} kB")
    for comp in ("rle", "rle-avg", 1, 3, 6, 9):
        p = work / f"png-{comp}.png"
        ms = timed(lambda: write_image(p, image, compression=comp))
        print(f"  write_image PNG {str(comp):11s} {ms:7.1f} ms {p.stat().st_size / 1e3:8.1f} kB")
    bgr = np.ascontiguousarray(u8[..., ::-1])
    for name in ("NONE", "SUB", "UP", "AVG", "PAETH"):
        params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                  cv2.IMWRITE_PNG_FILTER, getattr(cv2, f"IMWRITE_PNG_FILTER_{name}")]
        size = len(cv2.imencode(".png", bgr, params)[1])
        ms = timed(lambda: cv2.imencode(".png", bgr, params))
        print(f"  imencode PNG rle, filter {name.lower():6s} {ms:7.1f} ms {size / 1e3:8.1f} kB (encode only)")
    for comp in EXR_COMPRESSIONS:
        p = work / f"exr-{comp}.exr"
        ms = timed(lambda: write_image(p, image, compression=comp))
        print(f"  write_image EXR {comp:11s} {ms:7.1f} ms {p.stat().st_size / 1e3:8.1f} kB")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--subject", required=True)
    ap.add_argument("--driver", required=True)
    ap.add_argument("--frames", default="1-48")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--steps", type=int, default=12, help="frames of the per-step breakdown")
    ap.add_argument("--rev", default="HEAD")
    ap.add_argument("--baseline-tree", default=None, help="a source tree to run as the baseline instead of --rev")
    ap.add_argument("--baseline-subject", default=None,
                    help="a copy of --subject for the baseline, with its own subject cache (two trees whose "
                         "cache code differs would each make the other's cache stale)")
    ap.add_argument("--tree", default=None, help="the source tree to time (default: this working tree)")
    ap.add_argument("--workers", type=lambda t: [int(v) for v in t.split(",")], default=[0],
                    help="the current tree's --workers, comma-separated (0: its default), each run in turn")
    ap.add_argument("--work", default=None)
    ap.add_argument("--skip-end-to-end", action="store_true")
    ap.add_argument("--breakdown-rounds", type=int, default=1,
                    help="per-step breakdowns of the baseline and the current tree, alternating (0: only the "
                         "current tree's, in this process)")
    ap.add_argument("--breakdown-only", action="store_true", help="only the per-step breakdown, in this process")
    a = ap.parse_args(argv)
    if a.breakdown_only:
        breakdown(a)
        return
    work = Path(a.work or tempfile.mkdtemp(prefix="bench-map-"))
    work.mkdir(parents=True, exist_ok=True)
    if not a.skip_end_to_end:
        end_to_end(a, work)
    if a.breakdown_rounds > 0:
        breakdown_runs(a, work)
    image, steps_dir = breakdown(a)
    encoders(image, steps_dir, 5)


if __name__ == "__main__":
    main()

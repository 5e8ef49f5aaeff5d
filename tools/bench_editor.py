"""Benchmark the editor's drag latency: drag event in -> image out, server side.

Drives the real Flask app in-process with its test client (a full WSGI
request: JSON parsing, motion propagation, synthesis, 8-bit conversion, JPEG
encoding, base64, JSON response) over a scripted drag of the mouth corner,
and reports p50/p95 of the request time, of the synthesis inside it (the
time spent in ``SubjectEngine.render``, measured by wrapping it) and of the
rest, the editor's own overhead, plus a breakdown of one request's stages.

    python tools/bench_editor.py /tmp/t23a/subject/subject.usda --steps 80
    python tools/bench_editor.py /tmp/t23a/subject/subject.usda --baseline-tree /tmp/t23a/base --rounds 2

With ``--baseline-tree DIR`` (another source tree with ``usdexpr/``, e.g.
``git archive HEAD usdexpr schemas | tar -x -C DIR``) the benchmark runs in
child processes, alternately on that tree and on this one (``--rounds``
times each), and prints both with their ratios. Every drag position
differs, so the per-session frame cache never answers.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def percentiles(values):
    v = np.asarray(values, dtype=np.float64)
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)), "max": float(v.max()),
            "mean": float(v.mean())}


def measure(args):
    from usdexpr.editor.engine import SubjectEngine
    from usdexpr.editor.server import JPEG_QUALITY, create_app, encode_jpeg
    from usdexpr.io.checks import open_subject

    t0 = time.perf_counter()
    subject = open_subject(args.subject)
    engine = SubjectEngine(subject)
    load_s = time.perf_counter() - t0
    w, h = engine.size
    scale = args.radius * max(w, h) / 800.0

    spent = []
    render = engine.render

    def timed_render(points):
        t = time.perf_counter()
        try:
            return render(points)
        finally:
            spent.append(time.perf_counter() - t)

    engine.render = timed_render
    with tempfile.TemporaryDirectory() as out:
        client = create_app(engine, out).test_client()
        sid = client.post("/api/session", json={}).json["sid"]
        p0 = engine.neutral_points[args.point]
        # a scripted drag: out along a curve and back, every position distinct
        s = np.linspace(0.0, 1.0, args.steps)
        path = p0 + scale * np.stack([-np.sin(np.pi * s) * (1 + 0.3 * s), np.sin(2 * np.pi * s) * 0.6 + s * 0.1], 1)
        for warm in path[:3] + 0.0123:  # warm-up (imports, first allocations)
            client.post("/api/drag", json={"sid": sid, "index": args.point, "x": warm[0], "y": warm[1]})
        times, cpu, sizes, synth = [], [], [], []
        load0 = os.getloadavg()[0]
        for x, y in path:
            spent.clear()
            t, c = time.perf_counter(), time.process_time()
            r = client.post("/api/drag", json={"sid": sid, "index": args.point, "x": float(x), "y": float(y)})
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            assert r.status_code == 200, r.json
            sizes.append(len(r.data))
            synth.append(sum(spent))
        times = 1e3 * np.array(times)
        cpu = 1e3 * np.array(cpu)
        synth = 1e3 * np.array(synth)
        load1 = os.getloadavg()[0]

        # stage breakdown of one request, repeated
        state = client.application.extensions["usdexpr_editor"]["store"].get(sid)
        tin, tre, tjp = [], [], []
        for x, y in path[::4] + 0.0071:
            a = time.perf_counter()
            pts = state.drag(args.point, (x, y))
            b = time.perf_counter()
            frame = render(pts)
            c = time.perf_counter()
            encode_jpeg(frame.image)
            d = time.perf_counter()
            tin.append(b - a), tre.append(c - b), tjp.append(d - c)

        t = time.perf_counter()
        r = client.post("/api/release", json={"sid": sid, "index": args.point, "x": float(p0[0] - scale),
                                               "y": float(p0[1] + scale)})
        frames = r.json["frames"]
        for k in range(1, frames):
            client.post("/api/transition", json={"sid": sid, "k": k})
        release_ms = 1e3 * (time.perf_counter() - t)

    return {
        "subject": args.subject, "size": [w, h], "steps": args.steps, "jpeg_quality": JPEG_QUALITY,
        "drag_ms": percentiles(times), "drag_cpu_ms": percentiles(cpu), "synthesis_ms": percentiles(synth),
        "overhead_ms": percentiles(times - synth),
        "drag_ms_all": [round(float(v), 2) for v in times], "drag_cpu_ms_all": [round(float(v), 2) for v in cpu],
        "synthesis_ms_all": [round(float(v), 2) for v in synth],
        "load_average": [load0, load1], "cpus": os.cpu_count(),
        "stage_ms_median": {"propagation": 1e3 * float(np.median(tin)), "synthesis": 1e3 * float(np.median(tre)),
                            "jpeg": 1e3 * float(np.median(tjp))},
        "response_kb_median": float(np.median(sizes)) / 1024,
        "release_with_transition_ms": release_ms, "transition_frames": frames, "load_s": load_s,
    }


def report(res, label=""):
    w, h = res["size"]
    d, c, s, o = res["drag_ms"], res["drag_cpu_ms"], res["synthesis_ms"], res["overhead_ms"]
    print(f"{label}editor drag latency at {w}x{h}, {res['steps']} drag events, JPEG q{res['jpeg_quality']}: "
          f"p50 {d['p50']:.1f} ms, p95 {d['p95']:.1f} ms, max {d['max']:.1f} ms (wall)")
    print(f"  synthesis in it: p50 {s['p50']:.1f} ms, p95 {s['p95']:.1f} ms; the rest (editor overhead): "
          f"p50 {o['p50']:.1f} ms, p95 {o['p95']:.1f} ms")
    la = res["load_average"]
    print(f"  process CPU time per drag: p50 {c['p50']:.1f} ms, p95 {c['p95']:.1f} ms; "
          f"load average {la[0]:.1f} -> {la[1]:.1f} on {res['cpus']} CPUs")
    st = res["stage_ms_median"]
    print(f"  median stages: propagation {st['propagation']:.1f} ms, synthesis {st['synthesis']:.1f} ms, "
          f"jpeg {st['jpeg']:.1f} ms; response {res['response_kb_median']:.0f} kB")
    frames = res["transition_frames"]
    print(f"  release + {frames - 1 if frames else 0} transition frames: {res['release_with_transition_ms']:.0f} ms; "
          f"subject load {res['load_s']:.1f} s")


def compare(args):
    """Run this script on the baseline tree and on this one, alternately, in child processes."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _bench_common import alternate_runs

    def argv(kind, i, out):
        return [args.subject, "--steps", args.steps, "--point", args.point, "--radius", args.radius, "--json", out]

    with tempfile.TemporaryDirectory() as tmp:
        runs = alternate_runs(Path(__file__).resolve(), args.baseline_tree, args.rounds, argv, tmp, quiet=True)
    merged = {}
    for kind, rs in runs.items():
        res = dict(rs[-1])
        for key in ("drag_ms", "drag_cpu_ms", "synthesis_ms", "overhead_ms"):
            allv = np.concatenate([np.asarray(r[key.replace("_ms", "_ms_all")] if key != "overhead_ms" else
                                              np.subtract(r["drag_ms_all"], r["synthesis_ms_all"])) for r in rs])
            res[key] = percentiles(allv)
        res["load_s"] = float(np.median([r["load_s"] for r in rs]))
        res["steps"] = sum(r["steps"] for r in rs)
        merged[kind] = res
        report(res, f"{kind}: ")
    b, c = merged["baseline"], merged["current"]
    for key in ("drag_ms", "overhead_ms", "drag_cpu_ms"):
        print(f"{key}: p50 {b[key]['p50']:.1f} -> {c[key]['p50']:.1f} ({c[key]['p50'] / b[key]['p50']:.2f}x), "
              f"p95 {b[key]['p95']:.1f} -> {c[key]['p95']:.1f} ({c[key]['p95'] / b[key]['p95']:.2f}x)")
    return merged


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("subject", nargs="?", default="/tmp/s600/subject/subject.usda")
    parser.add_argument("--steps", type=int, default=80, help="drag events (default 80)")
    parser.add_argument("--point", type=int, default=48, help="dragged point (default 48, a mouth corner)")
    parser.add_argument("--radius", type=float, default=8.0, help="drag amplitude in pixels at 600x800 (scaled)")
    parser.add_argument("--baseline-tree", help="also run on this source tree, alternately, and compare")
    parser.add_argument("--rounds", type=int, default=2, help="with --baseline-tree: runs of each (default 2)")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)
    if args.baseline_tree:
        res = compare(args)
    else:
        res = measure(args)
        report(res)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

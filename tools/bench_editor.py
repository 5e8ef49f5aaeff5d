"""Benchmark the editor's drag latency: drag event in -> image out, server side.

Drives the real Flask app in-process with its test client (a full WSGI
request: JSON parsing, motion propagation, synthesis, JPEG encoding, base64,
JSON response) over a scripted drag of the mouth corner, and reports p50/p95
of the request time plus a breakdown of one request's stages.

    python tools/bench_editor.py /tmp/s600/subject/subject.usda --steps 80

Every drag position differs, so the per-session frame cache never answers.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("subject", nargs="?", default="/tmp/s600/subject/subject.usda")
    parser.add_argument("--steps", type=int, default=80, help="drag events (default 80)")
    parser.add_argument("--point", type=int, default=48, help="dragged point (default 48, a mouth corner)")
    parser.add_argument("--radius", type=float, default=8.0, help="drag amplitude in pixels at 600x800 (scaled)")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)

    from usdexpr.editor.engine import SubjectEngine
    from usdexpr.editor.server import JPEG_QUALITY, create_app, encode_jpeg
    from usdexpr.io.subject import read_subject

    t0 = time.perf_counter()
    subject = read_subject(args.subject)
    engine = SubjectEngine(subject)
    load_s = time.perf_counter() - t0
    w, h = engine.size
    scale = args.radius * max(w, h) / 800.0
    with tempfile.TemporaryDirectory() as out:
        client = create_app(engine, out).test_client()
        sid = client.post("/api/session", json={}).json["sid"]
        p0 = engine.neutral_points[args.point]
        # a scripted drag: out along a curve and back, every position distinct
        s = np.linspace(0.0, 1.0, args.steps)
        path = p0 + scale * np.stack([-np.sin(np.pi * s) * (1 + 0.3 * s), np.sin(2 * np.pi * s) * 0.6 + s * 0.1], 1)
        for warm in path[:3] + 0.0123:  # warm-up (imports, first allocations)
            client.post("/api/drag", json={"sid": sid, "index": args.point, "x": warm[0], "y": warm[1]})
        times, cpu, sizes = [], [], []
        load0 = os.getloadavg()[0]
        for x, y in path:
            t, c = time.perf_counter(), time.process_time()
            r = client.post("/api/drag", json={"sid": sid, "index": args.point, "x": float(x), "y": float(y)})
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            assert r.status_code == 200, r.json
            sizes.append(len(r.data))
        times = 1e3 * np.array(times)
        cpu = 1e3 * np.array(cpu)
        load1 = os.getloadavg()[0]

        # stage breakdown of one request, repeated
        state = client.application.extensions["usdexpr_editor"]["store"].get(sid)
        tin, tre, tjp = [], [], []
        for x, y in path[::4] + 0.0071:
            a = time.perf_counter()
            pts = state.drag(args.point, (x, y))
            b = time.perf_counter()
            frame = engine.render(pts)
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

    res = {
        "subject": args.subject, "size": [w, h], "steps": args.steps, "jpeg_quality": JPEG_QUALITY,
        "drag_ms": {"p50": float(np.percentile(times, 50)), "p95": float(np.percentile(times, 95)),
                    "max": float(times.max()), "mean": float(times.mean())},
        "drag_cpu_ms": {"p50": float(np.percentile(cpu, 50)), "p95": float(np.percentile(cpu, 95))},
        "drag_ms_all": [round(float(v), 2) for v in times], "drag_cpu_ms_all": [round(float(v), 2) for v in cpu],
        "load_average": [load0, load1], "cpus": os.cpu_count(),
        "stage_ms_median": {"propagation": 1e3 * float(np.median(tin)), "synthesis": 1e3 * float(np.median(tre)),
                            "jpeg": 1e3 * float(np.median(tjp))},
        "response_kb_median": float(np.median(sizes)) / 1024,
        "release_with_transition_ms": release_ms, "transition_frames": frames, "load_s": load_s,
    }
    d = res["drag_ms"]
    print(f"editor drag latency at {w}x{h}, {args.steps} drag events, JPEG q{JPEG_QUALITY}: "
          f"p50 {d['p50']:.1f} ms, p95 {d['p95']:.1f} ms, max {d['max']:.1f} ms (wall)")
    c = res["drag_cpu_ms"]
    print(f"  process CPU time per drag: p50 {c['p50']:.1f} ms, p95 {c['p95']:.1f} ms; "
          f"load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} CPUs")
    st = res["stage_ms_median"]
    print(f"  median stages: propagation {st['propagation']:.1f} ms, synthesis {st['synthesis']:.1f} ms, "
          f"jpeg {st['jpeg']:.1f} ms; response {res['response_kb_median']:.0f} kB")
    print(f"  release + {frames - 1 if frames else 0} transition frames: {release_ms:.0f} ms; "
          f"subject load {load_s:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Farm numbers: stitching a 72-frame shot as value clips vs flattened, and `usdexpr compare` vs idiff.

Usage::

    python tools/bench_farm.py SUBJECT.usda [--frames 72] [--chunk 36] [--size 360x480] [--out DIR]

Writes two chunks of a shot with :class:`usdexpr.io.shot.ShotWriter` from the
subject's own structure (its layout, regions, examples, neutral face mesh
and camera), every frame time-sampling points, weights, head xformOps and the
mesh's points and normals as a 3D-head-pose map does (the values are seeded
perturbations of the neutral, not a synthesis: stitching does not look at
them). Then times, in one run, ``usdexpr.io.shot.stitch`` both ways and
``UsdUtils.StitchClips`` on the same chunks, reports the files' sizes, and
times ``usdexpr compare`` against ``idiff`` (best of 5 process runs each) on
one pair of textures. Prints one JSON object.
"""

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def best_of(cmd, n=5):
    times = []
    for _ in range(n):
        t = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        times.append(time.perf_counter() - t)
    return min(times), r.returncode


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("subject")
    ap.add_argument("--frames", type=int, default=72)
    ap.add_argument("--chunk", type=int, default=36)
    ap.add_argument("--size", default="360x480")
    ap.add_argument("--out", default="out/bench_farm")
    ap.add_argument("--mesh-samples", action="store_true",
                    help="also time-sample the mesh's points and normals (3D synthesis shots)")
    a = ap.parse_args()

    from pxr import Sdf, UsdUtils

    from usdexpr.io.shot import ShotWriter, chunk_path, stitch
    from usdexpr.io.subject import read_subject
    from usdexpr.pipeline.map import subject_mesh

    w, h = (int(v) for v in a.size.split("x"))
    out = Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    subject = read_subject(a.subject)
    mesh, camera = subject_mesh(subject)
    if camera is not None:
        sx, sy = w / camera["width"], h / camera["height"]
        camera = {**camera, "width": w, "height": h, "fx": camera["fx"] * sx, "fy": camera["fy"] * sy,
                  "cx": camera["cx"] * sx, "cy": camera["cy"] * sy}
    rng = np.random.default_rng(0)
    neutral = np.asarray(subject.example(subject.neutral).points) * (w / subject.size[0])
    regions = [r.name for r in subject.layout.regions]
    names = [e.name for e in subject.examples]
    shot = out / "shot.usda"
    t0 = time.perf_counter()
    for first in range(1, a.frames + 1, a.chunk):
        last = min(first + a.chunk - 1, a.frames)
        with ShotWriter(chunk_path(shot, first, last), (w, h), 24.0, (first, last), regions, names, camera=camera,
                        mesh=mesh, subject=a.subject, chunk=(first, last)) as wr:
            for f in range(first, last + 1):
                img = np.clip(0.5 + 0.1 * rng.standard_normal((h, w, 3)), 0, 1).astype(np.float32)
                pts = neutral + rng.normal(0, 0.5, neutral.shape)
                wts = {r: rng.dirichlet(np.ones(len(names))) for r in regions}
                mp = None if mesh is None or not a.mesh_samples else mesh["points"] + rng.normal(0, 0.05, mesh["points"].shape)
                nrm = None if mp is None else rng.normal(0, 1, mp.shape)
                wr.write_frame(f, img, pts, wts, (1, 0, 0, 0), mesh_points=mp, mesh_normals=nrm)
    write_s = time.perf_counter() - t0
    chunks = sorted(out.glob("shot.*-*.usda"))
    res = {"frames": a.frames, "chunk": a.chunk, "size": a.size, "write_chunks_s": round(write_s, 2),
           "chunk_bytes": sum(c.stat().st_size for c in chunks)}
    t = time.perf_counter()
    stitch(chunks, out / "flat.usda", flatten=True)
    res["flatten_s"] = round(time.perf_counter() - t, 3)
    res["flatten_bytes"] = (out / "flat.usda").stat().st_size
    t = time.perf_counter()
    r = stitch(chunks, shot)
    res["clips_s"] = round(time.perf_counter() - t, 3)
    res["clips_bytes"] = {p.name: p.stat().st_size for p in r["written"]}
    t = time.perf_counter()
    layer = Sdf.Layer.CreateNew(str(out / "utils.usda"))
    UsdUtils.StitchClips(layer, [str(c) for c in chunks], Sdf.Path("/Shot"))
    layer.Save()
    res["usdutils_stitchclips_s"] = round(time.perf_counter() - t, 3)
    # compare vs idiff on one pair of textures (different noise: a failing pair, as in a broken render)
    pa, pb = out / "textures" / "face.0001.png", out / "textures" / "face.0002.png"
    usd = [sys.executable, "-m", "usdexpr", "compare", str(pa), str(pb)]
    res["compare_s"], res["compare_rc"] = best_of(usd)
    idiff = shutil.which("idiff")
    if idiff:
        res["idiff_s"], res["idiff_rc"] = best_of([idiff, "-fail", "0.004", "-failpercent", "2", "-hardfail",
                                                   "0.012", str(pa), str(pb)])
    res = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.items()}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()

"""Time ``usdexpr map`` (no rendering): the working tree against a git revision, in one run; then where
the time of a frame goes, and the texture encoders.

1. End to end: ``usdexpr map --subject S --driver D --out ... --frames F``
   of both trees, alternating (``--repeats`` each). Per run: the process's
   wall time, the command's ``seconds`` (from reading the inputs through the
   stage's commit, textures included), frames a second over those seconds,
   and the median per-frame seconds of the progress lines after the first.
   The current tree's textures are compared byte for byte run to run.
2. Where a frame's time goes (current tree, in this process, one thread):
   completion of the untracked points, fold repair, synthesis, the 3D head
   pose hook, the texture-space resampling of a 3D face, the PNG encode and
   write, and the USD time samples (``ShotWriter.write_frame`` less the
   texture, which it hands to its writer thread), medians over ``--steps``
   frames; plus the head-pose tracking of the whole driver that ``map``
   does once before the first frame.
3. Encoders: one synthesized 600x800 texture written by ``write_image`` with
   each PNG compression (``rle``, zlib levels) and each lossless EXR
   compression, and by OpenImageIO's PNG writer at levels 1 and 6 (the
   writer before), median ms and file size.

    python tools/bench_map.py --subject S/subject.usda --driver D/driver.usda [--frames 1-48]
        [--repeats 2] [--steps 12] [--rev HEAD]
"""

import argparse
import hashlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench_common import REPO, baseline_tree, median, run_cli  # noqa: E402


def end_to_end(a, work):
    base = baseline_tree(a.rev, work / "baseline-src")
    trees = {f"baseline ({a.rev})": base, "current": REPO}
    stats = {k: [] for k in trees}
    for rep in range(a.repeats):
        for name, src in trees.items():
            out = work / f"{'base' if src == base else 'cur'}{rep}" / "shot.usda"
            wall, lines, doc = run_cli(src, ["map", "--subject", Path(a.subject).resolve(), "--driver",
                                             Path(a.driver).resolve(), "--out", out, "--frames", a.frames],
                                       cwd=work)
            per = [x["seconds"] for x in lines]
            n = doc["frames"]
            stats[name].append((wall, doc["seconds"], n / doc["seconds"], median(per[1:]), out.parent))
            print(f"{name:16s} run {rep}: wall {wall:6.2f} s, map {doc['seconds']:6.2f} s = "
                  f"{n / doc['seconds']:5.2f} frames/s, {1e3 * median(per[1:]):6.1f} ms a frame in the loop",
                  flush=True)
    print(f"\n{n} frames of {a.driver} onto {a.subject}")
    print(f"{'':16s} {'wall s':>8s} {'map s':>8s} {'frames/s':>9s} {'ms/frame':>9s}  (medians over {a.repeats})")
    meds = []
    for name, rows in stats.items():
        m = [median([r[k] for r in rows]) for k in range(4)]
        meds.append(m)
        print(f"{name:16s} {m[0]:8.2f} {m[1]:8.2f} {m[2]:9.2f} {1e3 * m[3]:9.1f}")
    print(f"speed-up: {meds[0][1] / meds[1][1]:.2f}x map seconds, {meds[0][3] / meds[1][3]:.2f}x a frame in the loop")
    if a.repeats > 1:
        def digest(folder):
            return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                    for p in sorted(folder.rglob("face.*.png"))}
        one, two = digest(stats["current"][0][4]), digest(stats["current"][1][4])
        print(f"current textures byte-identical run to run: {bool(one) and one == two} ({len(one)} files)")


def breakdown(a):
    from usdexpr.core.camera import project
    from usdexpr.io.checks import open_subject
    from usdexpr.io.driver import read_driver
    from usdexpr.io.images import write_image
    from usdexpr.io.shot import ShotWriter, parse_frame_list
    from usdexpr.pipeline.complete import Completer
    from usdexpr.pipeline.headpose import map_frame_hook
    from usdexpr.pipeline.map import (complete_frame, frame_selection, performer_camera, prepare_mapping,
                                      repair_folds, subject_mesh)
    from usdexpr.pipeline.settings import DEFAULTS

    subject, track = open_subject(a.subject), read_driver(a.driver)
    lay = subject.layout
    sel = frame_selection(track, parse_frame_list(a.frames))[: a.steps]
    t = time.perf_counter()
    hook, _ = map_frame_hook(subject, track, intrinsics=performer_camera(subject, None, a.subject))
    pose_all = time.perf_counter() - t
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
    steps = {k: [] for k in ("complete", "repair", "synthesize", "head pose", "texture space", "png encode+write",
                             "usd samples")}
    nums = np.asarray(track.frame_numbers)
    image = None
    for f in sel:
        t0 = time.perf_counter()
        pts = complete_frame(mapping, track.indices, f, completer)
        t1 = time.perf_counter()
        pts, _, _ = repair_folds(pts, mapping.neutral, lay, ref, collapsible)
        t2 = time.perf_counter()
        res = syn.synthesize(pts, method=DEFAULTS.method)
        t3 = time.perf_counter()
        extra = hook(int(nums[f]), pts, res, f)
        t4 = time.perf_counter()
        tex = writer.space.apply(res.image, None) if writer.space is not None else res.image
        t5 = time.perf_counter()
        write_image(work / "t.png", tex)
        t6 = time.perf_counter()
        writer.write_frame(int(nums[f]), res.image, pts, res.weights, mapping.result.similarity[f], **extra)
        writer._textures.wait()   # the texture job of write_frame, not counted in its USD samples
        t7 = time.perf_counter()
        samples = (t7 - t6) - ((t6 - t4))   # write_frame less its texture job (space + encode)
        for k, v in zip(steps, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, max(samples, 0.0))):
            steps[k].append(v)
        image = res.image
    writer.abort()
    print(f"\nwhere a frame's time goes (current tree, one thread, median of {len(sel)} frames; ms):")
    total = 0.0
    for k, v in steps.items():
        total += median(v)
        print(f"  {k:18s} {1e3 * median(v):7.1f}")
    print(f"  {'sum':18s} {1e3 * total:7.1f}   = {1 / total:.1f} frames/s on one core")
    print(f"  head-pose tracking of the whole driver, once before the first frame: {pose_all:.2f} s "
          f"({1e3 * pose_all / len(track.frame_numbers):.1f} ms a driver frame, {len(track.frame_numbers)} frames)")
    return image, work


def encoders(image, work, repeat):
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
    for comp in ("rle", 1, 3, 6, 9):
        p = work / f"png-{comp}.png"
        ms = timed(lambda: write_image(p, image, compression=comp))
        print(f"  write_image PNG {str(comp):11s} {ms:7.1f} ms {p.stat().st_size / 1e3:8.1f} kB")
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
    ap.add_argument("--work", default=None)
    ap.add_argument("--skip-end-to-end", action="store_true")
    a = ap.parse_args(argv)
    work = Path(a.work or tempfile.mkdtemp(prefix="bench-map-"))
    if not a.skip_end_to_end:
        end_to_end(a, work)
    image, steps_dir = breakdown(a)
    encoders(image, steps_dir, 5)


if __name__ == "__main__":
    main()

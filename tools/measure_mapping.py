"""Mapping measurements on a generated sample: self-mapping PSNR, cross-mapping stability, movie.

    usdexpr sample --out /tmp/s600
    usdexpr build /tmp/s600/examples --layout ict134 --teeth /tmp/s600/teeth --training /tmp/s600/training \
        --meshes /tmp/s600/meshes --out /tmp/s600/subject/subject.usda
    python tools/measure_mapping.py --sample /tmp/s600 --subject /tmp/s600/subject/subject.usda \
        --out /tmp/s600/mapping

Self-mapping: the subject's held-out expressions played as a sequence (its
neutral first, the neutral frame) are imported and mapped onto the same
subject, once with all points and once with only ``track40``; PSNR of each
mapped frame against the held-out photo, inside the face outline and over
the whole image, next to direct synthesis from the true points.
Cross-mapping: the performer's noisy 40-point track (frame 1 neutral) mapped
onto the subject with and without smoothing: residual rigid motion of the
mapped points (the similarity from the subject's neutral to the mapped
points on the stable points, against the performer's own head motion),
frames with folded triangles, and mean frame-to-frame change of points and
images. Writes ``side_by_side.mp4`` (performer | mapped subject) and
``mapping.json``.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _cli(argv):
    from usdexpr.cli.main import main

    rc = main(argv)
    if rc:
        raise SystemExit(f"command failed ({rc}): usdexpr {' '.join(argv)}")


def _rigid(sims, ref=None):
    """Translation (px), rotation (deg) and |scale - 1| of similarities (F, 4), relative to ``ref``."""
    from usdexpr.core.similarity import compose_similarity, invert_similarity

    if ref is not None:
        sims = np.array([compose_similarity(invert_similarity(ref), s) for s in sims])
    return (np.hypot(sims[:, 2], sims[:, 3]), np.degrees(np.abs(np.arctan2(sims[:, 1], sims[:, 0]))),
            np.abs(np.hypot(sims[:, 0], sims[:, 1]) - 1))


def self_mapping(sample, subject_path, subject, out, smooth):
    from usdexpr.compare.imagediff import psnr
    from usdexpr.core.regions import face_mask
    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.images import read_image
    from usdexpr.io.points import read_points, write_sequence
    from usdexpr.io.shot import read_shot

    lay = subject.layout
    names = sorted(p.stem for p in (sample / "heldout").glob("*.json"))
    gt = [read_points(sample / "heldout" / f"{n}.json")[0] for n in names]
    neutral = np.asarray(subject.example(subject.neutral).points)
    seq = np.array([neutral] + gt)
    syn = Synthesizer(subject)
    direct = []
    images = [read_image(sample / "heldout" / f"{n}.png") for n in names]
    masks = [face_mask(p, lay, subject.size) for p in gt]
    nothing = []
    for p, img, m in zip(gt, images, masks):
        r = syn.synthesize(p).image
        direct.append((psnr(r[m], img[m]), psnr(r, img)))
        nothing.append(psnr(subject.neutral_image[m], img[m]))
    res = {"expressions": names, "direct_face_db": float(np.mean([d[0] for d in direct])),
           "direct_image_db": float(np.mean([d[1] for d in direct])),
           "neutral_photo_face_db": float(np.mean(nothing))}
    for label, idx in (("all", np.arange(lay.n)), ("track40", np.asarray(lay.subsets["track40"]))):
        d = out / f"self_{label}"
        write_sequence(d / "seq.json", seq[:, idx], layout=lay.name, indices=idx, fps=24)
        _cli(["import-curves", str(d / "seq.json"), "--layout", lay.name, "--out", str(d / "driver.usda"),
              "--neutral-frame", "1"])
        _cli(["map", "--subject", str(subject_path), "--driver", str(d / "driver.usda"), "--out",
              str(d / "shot.usda"), "--smooth", "0"])
        shot = read_shot(d / "shot.usda")
        vals = []
        for k, (img, m) in enumerate(zip(images, masks)):
            r = read_image(shot["textures"][k + 1])
            vals.append((psnr(r[m], img[m]), psnr(r, img)))
        perr = np.linalg.norm(shot["points"][1:] - np.array(gt), axis=2).mean()
        res[label] = {"face_db": float(np.mean([v[0] for v in vals])), "image_db": float(np.mean([v[1] for v in vals])),
                      "min_face_db": float(np.min([v[0] for v in vals])), "point_error_px": float(perr),
                      "per_expression_face_db": [round(float(v[0]), 2) for v in vals]}
    return res


def cross_mapping(sample, subject_path, subject, out, smooth):
    from usdexpr.core.regions import face_mask
    from usdexpr.core.similarity import similarity
    from usdexpr.core.warp import folded_triangles
    from usdexpr.io.images import read_image
    from usdexpr.io.shot import read_shot

    lay = subject.layout
    d = out / "cross"
    _cli(["import-curves", str(sample / "performer" / "tracked40.json"), "--layout", lay.name, "--out",
          str(d / "driver.usda"), "--neutral-frame", "1"])
    neutral = np.asarray(subject.example(subject.neutral).points)
    stable = np.asarray(lay.stable)
    ref = lay.with_margin(np.asarray(subject.standard))
    coll = set(np.asarray(lay.collapsible).tolist())
    mask = face_mask(neutral, lay, subject.size)
    res = {}
    from usdexpr.io.driver import read_driver
    from usdexpr.pipeline.map import map_shot

    track = read_driver(d / "driver.usda")
    for label, sigma in (("raw", 0.0), ("smoothed", smooth)):
        od = d / label
        mr = map_shot(subject, track, od / "shot.usda", smooth=sigma, subject_path=subject_path,
                      driver_path=d / "driver.usda")
        shot = read_shot(od / "shot.usda")
        pts = shot["points"]
        resid = np.array([similarity(neutral[stable], p[stable]) for p in pts])
        rt, rr, rs = _rigid(resid)
        pt, pr, ps = _rigid(shot["similarity"])
        folded = [int(len(set(folded_triangles(lay.with_margin(p), lay.triangles, ref).tolist()) - coll) > 0)
                  for p in pts]
        dpts = np.linalg.norm(np.diff(pts, axis=0), axis=2).mean()
        prev, dimg = None, []
        for t in shot["textures"]:
            img = read_image(t)
            if prev is not None:
                dimg.append(float(np.abs(img - prev)[mask].mean() * 255))
            prev = img
        res[label] = {"sigma": sigma, "frames": int(len(pts)),
                      "residual_translation_px_mean": float(rt.mean()), "residual_translation_px_max": float(rt.max()),
                      "residual_rotation_deg_mean": float(rr.mean()), "residual_rotation_deg_max": float(rr.max()),
                      "residual_scale_mean": float(rs.mean()),
                      "performer_translation_px_mean": float(pt.mean()), "performer_translation_px_max": float(pt.max()),
                      "performer_rotation_deg_mean": float(pr.mean()), "performer_rotation_deg_max": float(pr.max()),
                      "folded_frames_before_repair": int(mr["folded_frames"]),
                      "folded_frames_written": int(sum(folded)), "seconds_per_frame": mr["seconds"] / len(pts),
                      "frame_to_frame_points_px": float(dpts), "frame_to_frame_image_8bit": float(np.mean(dimg))}
    return res


def side_by_side(sample, out, fps):
    from usdexpr.io.images import read_image
    from usdexpr.io.movie import write_movie
    from usdexpr.io.shot import read_shot

    shot = read_shot(out / "cross" / "smoothed" / "shot.usda")

    def frames():
        for f, t in zip(shot["frames"], shot["textures"]):
            perf = read_image(sample / "performer" / "frames" / f"frame.{int(f):04d}.png")
            mapped = read_image(t)
            h = max(perf.shape[0], mapped.shape[0])
            pad = [np.pad(a, ((0, h - a.shape[0]), (0, 0), (0, 0))) for a in (perf, mapped)]
            yield np.concatenate(pad, axis=1)

    return write_movie(frames(), out / "side_by_side.mp4", fps)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sample", required=True, type=Path)
    ap.add_argument("--subject", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--smooth", type=float, default=1.5)
    ap.add_argument("--skip-self", action="store_true")
    args = ap.parse_args(argv)
    from usdexpr.io.subject import read_subject

    subject = read_subject(args.subject)
    report = {}
    if not args.skip_self:
        report["self_mapping"] = self_mapping(args.sample, args.subject, subject, args.out, args.smooth)
        print(json.dumps({"self_mapping": report["self_mapping"]}, indent=1))
    report["cross_mapping"] = cross_mapping(args.sample, args.subject, subject, args.out, args.smooth)
    print(json.dumps({"cross_mapping": report["cross_mapping"]}, indent=1))
    report["movie_frames"] = side_by_side(args.sample, args.out, 24)
    (args.out / "mapping.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {args.out / 'mapping.json'} and {args.out / 'side_by_side.mp4'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

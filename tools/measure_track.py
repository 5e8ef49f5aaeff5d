"""Measure ``usdexpr track`` on the real captures: MediaPipe's pixel convention, determinism, speed.

1. Pixel convention. Each sampled frame is rescaled exactly in the corner-
   origin convention (pixel i covers [i, i+1)): 3x by pixel replication
   (INTER_NEAREST) and 1/2 by 2x2 averaging (INTER_AREA). Corner-origin
   points then scale exactly (offset 0 beyond the scale); points whose
   first pixel centre is at 0 are off by +1.0 px (3x) and -0.25 px (1/2).
   Reported for MediaPipe's raw ``x * width`` and for what ``track`` writes
   (half a pixel added), as the per-frame median over the 478 points, then the
   mean and its standard error over frames (static mode, each frame alone).
2. Determinism: ``track`` twice on the same frames, outputs compared byte for byte.
3. Speed: seconds per frame of ``track`` on a whole clip, with and without ``--images-out``.

    python tools/measure_track.py [--real DIR] [--step-actress 30] [--step-performer 8]

DIR defaults to ../shared/data/real beside the repository (tools/fetch_real_data.py fetches it).
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from usdexpr.io.video import video_frames
from usdexpr.pipeline.track import FaceMeshTracker, track

ROOT = Path(__file__).resolve().parent.parent
CLIPS = ("WolfgangLanger_Pexels.mp4", "single_face.mp4")


def convention(real, steps):
    import cv2

    rows = {"3x raw": [], "1/2 raw": [], "3x written": [], "1/2 written": []}
    with FaceMeshTracker(static=True) as mesh:
        for clip, step in zip(CLIPS, steps):
            for num, rgb in video_frames(real / clip):
                if num % step:
                    continue
                h, w = rgb.shape[:2]
                up = cv2.resize(rgb, (3 * w, 3 * h), interpolation=cv2.INTER_NEAREST)
                down = np.ascontiguousarray(cv2.resize(rgb, (w // 2, h // 2), interpolation=cv2.INTER_AREA))
                a, b, c = mesh(rgb)[0], mesh(up)[0], mesh(down)[0]
                if a is None or b is None or c is None:
                    continue
                # written = raw + 0.5, so raw = written - 0.5
                rows["3x written"].append(np.median(b - 3 * a, axis=0))
                rows["1/2 written"].append(np.median(c - a / 2, axis=0))
                rows["3x raw"].append(np.median((b - 0.5) - 3 * (a - 0.5), axis=0))
                rows["1/2 raw"].append(np.median((c - 0.5) - (a - 0.5) / 2, axis=0))
    out = {}
    for k, v in rows.items():
        v = np.array(v)
        out[k] = {"frames": len(v), "mean_xy": np.round(v.mean(axis=0), 3).tolist(),
                  "sem_xy": np.round(v.std(axis=0, ddof=1) / np.sqrt(len(v)), 3).tolist()}
    out["expected"] = {"corner origin": {"3x": 0.0, "1/2": 0.0}, "first pixel centre at 0": {"3x": 1.0, "1/2": -0.25}}
    return out


def files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def determinism(real, tmp):
    a, b = Path(tmp) / "a", Path(tmp) / "b"
    for d in (a, b):
        track(real / CLIPS[0], d / "seq.json", images_out=d / "frames", frames=(232, 263))
    fa, fb = files(a), files(b)
    return {"files": len(fa), "identical": fa == fb}


def speed(real, tmp):
    out = {}
    for clip in CLIPS:
        s = track(real / clip, Path(tmp) / f"{clip}.json")
        si = track(real / clip, Path(tmp) / f"{clip}.i.json", images_out=Path(tmp) / f"{clip}.frames")
        out[clip] = {"frames": s.frames, "tracked": s.tracked, "null": len(s.null_frames),
                     "multiple_faces": len(s.multiple_faces),
                     "ms_per_frame": round(1000 * s.seconds / s.frames, 1),
                     "ms_per_frame_with_images_out": round(1000 * si.seconds / si.frames, 1),
                     "same_points_either_way": (Path(tmp) / f"{clip}.json").read_bytes()
                     == (Path(tmp) / f"{clip}.i.json").read_bytes()}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", type=Path, default=ROOT.parent / "shared" / "data" / "real")
    ap.add_argument("--step-actress", type=int, default=30)
    ap.add_argument("--step-performer", type=int, default=8)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = {"convention": convention(args.real, (args.step_actress, args.step_performer)),
                  "determinism": determinism(args.real, tmp), "speed": speed(args.real, tmp)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

"""The PNG row filter of a shot's per-frame textures: encode time and size of each, on a folder of textures.

Every ``face.*.png`` under FOLDER (a ``usdexpr map`` run's textures) is decoded and encoded again by
OpenCV's libpng (``cv2.imencode``, what ``usdexpr.io.images.write_image`` uses) with zlib's run-length
strategy at level 1 and each row filter: libpng's adaptive choice (``write_image``'s ``'rle'``) and
each single filter (``'rle-avg'`` is Average), interleaved frame by frame; medians of CPU ms over every
frame and repeat, mean kB a frame. Every encoding is decoded back and compared with the pixels.

    python tools/measure_texture_png.py FOLDER [--repeat 3]
"""

import argparse
import time
from pathlib import Path

import cv2
import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    files = sorted(Path(a.folder).rglob("face.*.png"))
    if not files:
        raise SystemExit(f"{a.folder}: no face.*.png textures")
    base = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    choices = {"adaptive (rle)": base}
    for name in ("NONE", "SUB", "UP", "AVG", "PAETH"):
        choices[name.lower()] = base + [cv2.IMWRITE_PNG_FILTER, getattr(cv2, f"IMWRITE_PNG_FILTER_{name}")]
    cpu = {k: [] for k in choices}
    size = {k: [] for k in choices}
    for path in files:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        for rep in range(a.repeat):
            for k, params in choices.items():
                t = time.process_time()
                ok, data = cv2.imencode(".png", img, params)
                cpu[k].append(time.process_time() - t)
                if rep == 0:
                    if not np.array_equal(cv2.imdecode(data, cv2.IMREAD_UNCHANGED), img):
                        raise SystemExit(f"{path}: {k} did not give back the pixels")
                    size[k].append(len(data))
    h, w = img.shape[:2]
    print(f"{len(files)} textures {w}x{h} from {a.folder}, {a.repeat} repeats; zlib level 1, Z_RLE:")
    ref = np.mean(size["adaptive (rle)"])
    for k in choices:
        print(f"  filter {k:15s} {1e3 * np.median(cpu[k]):6.1f} ms CPU  {np.mean(size[k]) / 1e3:7.1f} kB "
              f"({100 * (np.mean(size[k]) / ref - 1):+5.1f}%)")


if __name__ == "__main__":
    main()

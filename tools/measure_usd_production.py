"""Bytes per frame of a shot's files, and its validation: ``python tools/measure_usd_production.py OUT...``.

OUT is a ``usdexpr demo`` output folder (or any folder with ``shot.usda``, ``subject/subject.usda`` and
``driver.usda``). For each: the shot's frame count, the bytes of every layer of its layer stack (text and
crate) and their per-frame share (the layers holding time samples divided by the frames), the old
point cache ``shot.mesh.usdc`` when there is one, and, with ``--validate``, the error and warning counts
of ``usdexpr validate`` (UsdValidation's validators and the Omniverse Asset Validator) per stage with
its seconds. Prints one JSON object per folder.
"""

import argparse
import json
import time
from pathlib import Path


def measure(out, validate=False):
    from pxr import Usd

    from usdexpr.io.shot import read_shot
    from usdexpr.io.validation import validate_stage

    out = Path(out)
    shot = out / "shot.usda"
    frames = len(read_shot(shot)["frames"])
    stage = Usd.Stage.Open(str(shot))
    layers = {}
    per_frame = 0
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        p = Path(layer.realPath)
        size = p.stat().st_size
        sampled = any(layer.GetNumTimeSamplesForPath(q) for q in _attribute_paths(layer))
        layers[p.name] = {"bytes": size, "time_samples": sampled}
        if sampled:
            per_frame += size
    res = {"out": str(out), "frames": frames, "layers": layers,
           "time_sampled_bytes_per_frame": round(per_frame / frames, 1)}
    cache = out / "shot.mesh.usdc"
    if cache.is_file():
        res["point_cache_bytes_per_frame"] = round(cache.stat().st_size / frames, 1)
    if validate:
        res["validate"] = {}
        for p in (out / "subject" / "subject.usda", out / "driver.usda", shot):
            t = time.perf_counter()
            _, findings = validate_stage(p)
            res["validate"][p.name] = {"errors": sum(f.severity == "error" for f in findings),
                                       "warnings": sum(f.severity == "warning" for f in findings),
                                       "asset_validator_errors": sum(f.severity == "error" and
                                                                     f.check.startswith("omniAssetValidator")
                                                                     for f in findings),
                                       "seconds": round(time.perf_counter() - t, 1)}
    return res


def _attribute_paths(layer):
    from pxr import Sdf

    found = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: found.append(p) if p.IsPropertyPath() else None)
    return found


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="+", help="demo output folders")
    ap.add_argument("--validate", action="store_true", help="also run usdexpr's validation on each stage")
    a = ap.parse_args()
    for out in a.out:
        print(json.dumps(measure(out, a.validate)))


if __name__ == "__main__":
    main()

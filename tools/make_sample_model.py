"""Regenerate ``samples/ict_sample_model.npz`` from the ICT-FaceKit data in ../shared.

The sample generator (``usdexpr sample``) loads only this compact derivative,
so it works without ../shared. What is kept (see samples/README.md):

- the neutral head, UVs and polygons of the parts the renderer uses: face,
  head and neck, mouth and eye sockets, gums and tongue, teeth, eyeballs
  (sclera + iris) and eyelashes (the lacrimal fluid, eye blend and eye
  occlusion overlays are dropped; their vertex slots are kept, zeroed, so
  vertex ids are the ICT ids);
- the 55 expression blendshapes, stored sparsely: per shape the vertex ids
  whose offset exceeds ``--threshold`` cm (delta-encoded uint16) and the
  offsets as float16;
- the first ``--identities`` identity components as float16;
- the 68 landmark ids, material and expression names.

Usage: python tools/make_sample_model.py [--src ../shared/data/ict-facekit/ict_facekit.npz]
"""

import argparse
import io
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: ICT vertex ranges of the dropped overlay parts (lacrimal fluid, eye blend, eye occlusion).
DROPPED_VERTICES = (24591, 25351)
#: Material names whose polygons are kept.
KEPT_MATERIALS = ("M_Face", "M_BackHead", "M_GumsTongue", "M_Teeth", "M_ScleraLeft", "M_IrisLeft",
                  "M_ScleraRight", "M_IrisRight", "M_EyeLashes")


def build(src, threshold, n_identity):
    d = np.load(src)
    names = [str(m) for m in d["materials"]]
    counts = d["face_vertex_counts"].astype(np.int64)
    fvi, fui = d["face_vertex_indices"], d["face_uv_indices"]
    fmat = d["face_material"].astype(np.int64)
    keep_ids = [names.index(m) for m in KEPT_MATERIALS]
    keep = np.isin(fmat, keep_ids)
    corner_keep = np.repeat(keep, counts)
    lo, hi = DROPPED_VERTICES
    neutral = d["neutral"].astype(np.float32).copy()
    neutral[lo:hi] = 0.0
    used = np.unique(fvi[corner_keep])
    assert not np.any((used >= lo) & (used < hi)), "a kept polygon uses a dropped vertex"
    uv_used = np.unique(fui[corner_keep])
    uv = np.zeros_like(d["uv"])
    uv[uv_used] = d["uv"][uv_used]

    ex = d["expression_deltas"].astype(np.float32).copy()
    ex[:, lo:hi] = 0.0
    ex_ids, ex_vals, ex_len = [], [], []
    for k in range(ex.shape[0]):
        ids = np.flatnonzero(np.abs(ex[k]).max(axis=1) > threshold)
        ex_ids.append(np.diff(np.concatenate([[0], ids])).astype(np.uint16))
        ex_vals.append(ex[k, ids].astype(np.float16))
        ex_len.append(len(ids))
    ident = d["identity_deltas"][:n_identity].astype(np.float32).copy()
    ident[:, lo:hi] = 0.0
    return {
        "neutral": neutral,
        "uv": uv.astype(np.float32),
        "face_vertex_counts": counts[keep].astype(np.uint8),
        "face_vertex_indices": fvi[corner_keep].astype(np.int32),
        "face_uv_indices": fui[corner_keep].astype(np.int32),
        "face_material": fmat[keep].astype(np.int8),
        "materials": np.array(names),
        "expression_names": np.array([str(n) for n in d["expression_names"]]),
        "expression_ids_diff": np.concatenate(ex_ids),
        "expression_values": np.concatenate(ex_vals),
        "expression_counts": np.array(ex_len, dtype=np.int32),
        "identity_deltas": ident.astype(np.float16),
        "landmarks68": d["landmarks68"].astype(np.int32),
        "dropped_vertices": np.array(DROPPED_VERTICES, dtype=np.int32),
        "threshold_cm": np.float32(threshold),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--src", type=Path, default=ROOT.parent / "shared/data/ict-facekit/ict_facekit.npz")
    parser.add_argument("--out", type=Path, default=ROOT / "samples/ict_sample_model.npz")
    parser.add_argument("--threshold", type=float, default=2e-3, help="drop expression offsets below this (cm)")
    parser.add_argument("--identities", type=int, default=6, help="identity components kept")
    args = parser.parse_args(argv)
    if not args.src.is_file():
        parser.error(f"{args.src} does not exist; pass --src PATH/ict_facekit.npz")
    arrays = build(args.src, args.threshold, args.identities)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(args.out)
    lic = args.src.parent / "LICENSE"
    if lic.is_file():
        shutil.copyfile(lic, args.out.parent / "ICT-FaceKit-LICENSE")
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

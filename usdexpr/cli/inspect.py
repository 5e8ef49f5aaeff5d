"""Describe a subject, driver or shot stage: counts, layout, sizes, what it references.

With --json, prints one JSON object; for a subject:
{"kind": "subject", "layout": NAME, "points": n, "size": [w, h], "neutral": NAME,
"examples": N, "face_examples": F, "teeth_examples": T, "regions": R, "region_names": [...],
"layers": {REGION: {"anchors": [...], "lower_anchors": [...], "split": [...]}}, "feature_sets": 21, "components": {SET: c}, "training_neutral": bool, "meshes": M, "camera": bool};
for a driver: {"kind": "driver", "layout", "source_layout", "tracked_points", "indices", "frames",
"frame_range", "fps", "dimension", "lost_frames", "lost_points", "neutral_frame", "neutral_choice"};
for a shot (or a chunk): {"kind": "shot", "frames", "frame_range", "fps", "sampled", "regions",
"region_names", "examples", "example_names", "points", "textures", "head_scale",
"head_rotation_deg", "clips", "chunk"}. Every kind also has "stage": the USD
structure, {"path", "default_prim", "time": {"start", "end", "fps"}, "layers":
[{"path", "role"}], "prims": [{"path", "type", "schemas", "kind", "attributes":
[{"name", "type", "time_samples", "value"}]}], "assets": {"count", "missing",
"first", "last"}}.
"""

import sys

NAME = "inspect"
HELP = "describe a subject, driver or shot stage (--json for tools)"
ORDER = 21
EXAMPLES = (
    "usdexpr inspect subject/subject.usda",
    "usdexpr inspect subject/subject.usda --json",
    "usdexpr inspect driver.usda",
)


def add_arguments(p):
    p.add_argument("stage", metavar="STAGE", help="a .usda/.usdc stage written by usdexpr")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def subject_summary(path):
    """The JSON summary of a subject stage (dict)."""
    from ..io.checks import open_subject

    s = open_subject(path, load_textures=False)
    return {
        "kind": "subject",
        "layout": s.layout.name,
        "points": s.layout.n,
        "size": list(s.size),
        "neutral": s.neutral,
        "examples": len(s.examples),
        "face_examples": len(s.face_examples()),
        "teeth_examples": len(s.teeth_examples()),
        "example_names": [e.name for e in s.examples],
        "regions": len(s.layout.regions),
        "region_names": [r.name for r in s.layout.regions],
        "natural_edges": [list(p) for p in s.layout.natural_edges],
        "layers": {r.name: {"anchors": r.anchors.tolist(), "lower_anchors": r.lower_anchors.tolist(),
                            "split": r.split.tolist()} for r in s.layout.regions if len(r.anchors)},
        "triangles": int(len(s.layout.triangles)),
        "contour_points": int(len(s.layout.contour_indices)),
        "feature_sets": len(s.layout.feature_sets),
        "components": {k: int(b.basis.shape[1]) for k, b in s.bases.items()},
        "shape_prior_components": None if s.prior is None else int(s.prior.basis.shape[1]),
        "shape_prior_expressions": None if s.prior is None or s.prior.samples is None else int(len(s.prior.samples)),
        "subsets": sorted(s.layout.subsets),
        "mask_pixels": {r.name: int((s.mask == i + 1).sum()) for i, r in enumerate(s.layout.regions)},
        "meshes": 0 if not s.meshes else len(s.meshes["points"]),
        "camera": s.camera is not None,
    }


def driver_summary(path):
    """The JSON summary of a driver stage (dict)."""
    from ..io.driver import read_driver

    t = read_driver(path, require_neutral=False)
    return {"kind": "driver", "layout": t.layout, "source_layout": t.source_layout or t.layout,
            "tracked_points": int(len(t.indices)), "indices": [int(i) for i in t.indices],
            "frames": int(t.n_frames), "frame_range": [int(t.frame_numbers[0]), int(t.frame_numbers[-1])],
            "fps": float(t.fps), "dimension": int(t.frames.shape[2]), "lost_frames": int(t.lost_frames),
            "lost_points": int(t.lost_points),
            "neutral_frame": None if t.neutral_points is None else int(t.neutral_frame),
            "neutral_choice": None if t.neutral_points is None else (t.extra.get("neutral_choice") or "given")}


def main(args):
    from ..io.stageinfo import stage_structure
    from ..io.subject import stage_kind
    from ._common import print_json, refuse_stdio

    refuse_stdio(args, "stage")
    kind = stage_kind(args.stage)
    if args.json:
        if kind == "subject":
            info = subject_summary(args.stage)
        elif kind == "driver":
            info = driver_summary(args.stage)
        elif kind == "shot":
            from ..io.shot import shot_summary

            info = {"kind": "shot", **shot_summary(args.stage)}
        else:
            info = {"kind": kind}
        print_json({**info, "stage": stage_structure(args.stage)})
        return 0
    if kind == "subject":
        info = subject_summary(args.stage)
        print(f"subject stage {args.stage}")
        print(f"  layout: {info['layout']} ({info['points']} points, {info['triangles']} triangles, "
              f"{info['contour_points']} contour points)")
        print(f"  size: {info['size'][0]}x{info['size'][1]}  neutral: {info['neutral']}")
        print(f"  examples: {info['face_examples']} face, {info['teeth_examples']} teeth "
              f"({', '.join(info['example_names'])})")
        print(f"  regions: {info['regions']} ({', '.join(info['region_names'])})")
        print(f"  natural edges: {', '.join('|'.join(p) for p in info['natural_edges'])}")
        for name, ly in info["layers"].items():
            pieces = (f"upper {len(ly['anchors'])} anchors, lower {len(ly['lower_anchors'])}, split at "
                      f"{len(ly['split'])} points" if ly["lower_anchors"] else f"{len(ly['anchors'])} anchors")
            print(f"  layer: {name} ({pieces})")
        comps = info["components"].values()
        print(f"  feature sets: {info['feature_sets']} (PCA {min(comps, default=0)}-{max(comps, default=0)} components)")
        if info["shape_prior_components"] is not None:
            m = info["shape_prior_expressions"]
            print(f"  shape prior: {info['shape_prior_components']} components"
                  + (f", {m} expressions" if m is not None else ", no expressions kept (global only)")
                  + " (usdexpr infer --inference prior)")
        print(f"  subsets: {', '.join(info['subsets'])}")
        print(f"  meshes: {info['meshes']}  camera: {'yes' if info['camera'] else 'no'}")
        return 0
    if kind == "driver":
        from ..io.driver import describe_driver

        lines = describe_driver(args.stage)
    elif kind == "shot":
        from ..io.shot import describe_shot

        lines = describe_shot(args.stage)
    else:
        from ..errors import StageError

        raise StageError(f"{args.stage}: not a usdexpr stage (no subject, driver or shot default prim); "
                         "--json describes its USD structure all the same")
    print("\n".join(lines))
    sys.stdout.flush()
    return 0

"""Build a subject asset from example photos and their feature points (paper sec. 5).

Reads EXAMPLES_DIR (NAME.png|jpg|tif|exr beside NAME.json|pts|csv|npy, one
of them the neutral), the optional teeth examples, training points and 3D
example meshes; defines the standard shape (the neutral with the teeth
standard's open mouth), aligns every photo to it, rasterises the subregion
mask and the boundary weight map, fits the hierarchical PCA bases and writes
a USD component asset with its textures and maps beside it. Nothing is
written unless every input is valid. Examples whose triangles fold (a real
tracker's silhouette points when the head turns, a blink's lids) are aligned
through relaxed points; each is named in a warning on stderr.
"""

import sys

from ._common import layout_from_files, require_usd_out, size_type

NAME = "build"
HELP = "example photos + points -> subject asset (USD component)"
ORDER = 20
EXAMPLES = (
    "usdexpr build sample/examples --layout ict134 --teeth sample/teeth --training sample/training "
    "--meshes sample/meshes --out subject/subject.usda",
    "usdexpr build photos/ --layout ict134 --neutral rest --out subject.usda",
    "usdexpr build photos/ --layout my_layout.json --size 300x400 --out small/subject.usda",
)


def add_arguments(p):
    p.add_argument("examples", metavar="EXAMPLES_DIR", help="folder of example photos and points files")
    p.add_argument("--layout", default=None, metavar="NAME|FILE",
                   help="feature point layout (default: the one named in the points files)")
    p.add_argument("--out", required=True, help="subject stage to write (.usda or .usdc)")
    p.add_argument("--neutral", default="neutral", help="name of the neutral example (default: neutral)")
    p.add_argument("--teeth", default=None, metavar="DIR", help="open-mouth teeth examples (sec. 8)")
    p.add_argument("--training", default=None, metavar="DIR", help="points-only expressions for the PCA bases")
    p.add_argument("--meshes", default=None, metavar="DIR",
                   help="3D example meshes NAME.usdc (Mesh /Face) and camera.json")
    p.add_argument("--size", type=size_type(), default=None, metavar="WxH", help="resample the examples to this size")
    from ._common import add_json_argument

    add_json_argument(p, "the subject written, its layout, size, example and basis counts, warnings, seconds")


def main(args):
    import time
    from pathlib import Path

    from ..io.layouts import load_layout
    from ..io.subject import write_subject
    from ..pipeline.build import build
    from ._common import refuse_stdio

    refuse_stdio(args, "examples", "out", "teeth", "training", "meshes")
    t0 = time.perf_counter()
    require_usd_out(args)
    layout = load_layout(args.layout or layout_from_files(args.examples))
    result = build(args.examples, layout, teeth_dir=args.teeth, training_dir=args.training,
                   neutral=args.neutral, size=args.size, meshes_dir=args.meshes)
    subject = result.subject
    write_subject(subject, Path(args.out))
    for line in result.warnings:
        print(f"usdexpr build: warning: {line}", file=sys.stderr)
    face, teeth = len(subject.face_examples()), len(subject.teeth_examples())
    comps = [b.basis.shape[1] for b in subject.bases.values()]
    if getattr(args, "json", False):
        from ._common import print_json

        print_json({"command": "build", "subject": args.out, "layout": layout.name, "points": layout.n,
                    "size": list(subject.size), "face_examples": face, "teeth_examples": teeth,
                    "regions": len(layout.regions), "pca_bases": len(subject.bases),
                    "meshes": len(subject.meshes["points"]) if subject.meshes else 0,
                    "warnings": list(result.warnings), "seconds": round(time.perf_counter() - t0, 3)})
        return 0
    print(f"{args.out}: layout {layout.name} ({layout.n} points), {subject.size[0]}x{subject.size[1]}, "
          f"{face} face + {teeth} teeth examples, {len(layout.regions)} regions, "
          f"{len(subject.bases)} PCA bases ({min(comps)}-{max(comps)} components)"
          + (f", {len(subject.meshes['points'])} meshes" if subject.meshes else ""), file=sys.stderr)
    return 0

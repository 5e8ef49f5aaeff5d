"""Synthesize the subject's face with the expression given by feature points (paper sec. 6-8).

POINTS is a points file of the subject's layout in the pixel coordinates of the
subject's example photos. Partial points (fewer rows than the layout, NaN/null
rows, or a JSON file with "indices") are completed by motion propagation
(sec. 10) first. The per-region convex weights come from the exact QP of
eq. 2 after removing the 2D similarity to the standard shape; the regions are
composited from the aligned examples, blended along their boundaries, the
mouth interior comes from the teeth examples, and the result is warped to the
input geometry and pasted onto the neutral photo. The image is written at the
subject's size (format by extension); --weights-out writes the weights.

3D (sec. 9): when POINTS holds 3D feature points (n, 3) in the subject's mesh
units and the subject was built with --meshes, the same per-region QP runs on
the 3D points and the example meshes are blended; --out is then a USD mesh
(.usda, .usdc or .usd) with points and normals.
"""

import json
import sys

from ..core.synthesis import METHODS, TEETH_FROM
from ..errors import InputError
from ..io.atomic import check_output_path, write_text
from ..io.images import IMAGE_EXTENSIONS, write_image
from ..io.points import check_points, read_known_points, read_points
from ..pipeline.settings import DEFAULTS
from ._common import add_inference_arguments, add_synthesis_arguments, settings_from_args

MESH_EXTENSIONS = (".usda", ".usdc", ".usd")

NAME = "synth"
HELP = "synthesize an expression image from feature points"
ORDER = 40
EXAMPLES = (
    "usdexpr synth subject/subject.usda heldout/smile.json --out smile.png",
    "usdexpr synth subject/subject.usda tracked17.json --out face.exr --weights-out weights.json",
    "usdexpr synth subject/subject.usda smile.json --out smile_global.png --method global",
    "usdexpr synth subject/subject.usda smile3d.json --out smile.usdc",
)


def add_arguments(parser):
    parser.add_argument("subject", metavar="SUBJECT", help="subject asset (subject.usda from usdexpr build)")
    parser.add_argument("points", metavar="POINTS", help="points file (.json, .pts, .csv, .npy); partial is completed")
    parser.add_argument("--out", required=True, metavar="IMAGE", help="output image (.png, .exr, .tif, ...)")
    parser.add_argument("--weights-out", metavar="FILE.json", default=None,
                        help="also write the per-region weights as JSON")
    parser.add_argument("--method", choices=METHODS, default=DEFAULTS.method,
                        help="usdexpr (the paper), or a baseline: global, warp_only (default %(default)s)")
    parser.add_argument("--teeth-from", choices=TEETH_FROM, default=DEFAULTS.teeth_from,
                        help="examples of the mouth interior: teeth examples only (the paper's sec. 8) or all "
                             "(teeth and face examples; default %(default)s)")
    add_inference_arguments(parser)
    add_synthesis_arguments(parser)


def check_outputs(args, mesh):
    """Refuse a bad --out or --weights-out before anything is computed or written (exit 1)."""
    from pathlib import Path

    check_output_path(args.out, MESH_EXTENSIONS if mesh else IMAGE_EXTENSIONS,
                      "--out mesh (3D points)" if mesh else "--out image")
    if args.weights_out:
        check_output_path(args.weights_out, (".json",), "--weights-out file")
        if Path(args.weights_out).resolve() == Path(args.out).resolve():
            raise InputError(f"{args.weights_out}: --weights-out names the same file as --out; valid: two files")


def write_outputs(args, write_first, weights):
    """Write the result (``write_first()``), then the weights JSON; when the weights cannot be written,
    a result file this call created is removed again, so a failed command leaves no half of its output."""
    from pathlib import Path

    existed = Path(args.out).exists()
    write_first()
    if args.weights_out:
        try:
            write_text(args.weights_out, json.dumps(weights, indent=2) + "\n")
        except BaseException:
            if not existed:
                Path(args.out).unlink(missing_ok=True)
            raise


def main(args):
    from ..io.checks import open_subject
    from ..pipeline.synthesize import synthesize_points, weights_record

    settings = settings_from_args(args)
    raw, _ = read_points(args.points)
    check_outputs(args, mesh=raw.shape[1] == 3)
    subject = open_subject(args.subject)
    if raw.shape[1] == 3:
        return _synth_mesh(args, subject, raw)
    idx, pts = read_known_points(args.points, subject.layout)
    # one frame: on this thread (threads=1), no worker pools to start for it and to join at exit
    syn = synthesize_points(subject, idx, pts, settings, source=args.points, subject_source=args.subject,
                            threads=1)
    write_outputs(args, lambda: write_image(args.out, syn.result.image),
                  weights_record(syn, args.subject, args.points) if args.weights_out else None)
    note = f" ({subject.layout.n - len(idx)} points inferred from {len(idx)})" if syn.completion is not None else ""
    print(f"wrote {args.out}{note} in {syn.result.timings['total'] * 1000:.0f} ms", file=sys.stderr)
    return 0


def _synth_mesh(args, subject, points3d):
    from pathlib import Path

    from ..io.subject import write_mesh
    from ..pipeline.synthesize import synthesize_mesh

    if not subject.meshes:
        raise InputError(f"{args.points}: 3D points need a subject built with --meshes; {args.subject} has no meshes")
    if Path(args.out).suffix.lower() not in MESH_EXTENSIONS:
        raise InputError(f"{args.out}: 3D synthesis writes a USD mesh; valid extensions: {', '.join(MESH_EXTENSIONS)}")
    check_points(points3d, args.points, subject.layout.n)
    points, normals, weights, names = synthesize_mesh(subject, points3d)
    payload = {"subject": str(args.subject), "points": str(args.points), "method": "usdexpr-3d",
               "examples": names, "weights": weights}
    write_outputs(args, lambda: write_mesh(args.out, points, subject.meshes["face_vertex_counts"],
                                           subject.meshes["face_vertex_indices"], normals=normals), payload)
    print(f"wrote {args.out} ({len(points)} vertices)", file=sys.stderr)
    return 0

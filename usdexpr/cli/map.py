"""Map a performer's driver onto a subject: a time-sampled USD shot stage.

Per frame: motion compensation (the 2D similarity between the frame and the
performer's neutral on the stable points, undone: sec. 12), expression
mapping (the compensated displacement, scaled by the ratio of the RMS radii
of the stable points of the two neutrals and rotated into the subject, added
to the subject's neutral: sec. 11), motion propagation to every point
(sec. 10), synthesis (sec. 6-8), then a texture file textures/face.####.png
and the frame's time samples (weights per region, points, head similarity
as expr:similarity and xformOps). The stage is written last, atomically.
Frames whose mapped geometry folds a triangle (noisy tracks) are repaired by
relaxing the folded part's displacement (--no-unfold keeps them as mapped).

3D head pose (sec. 12.1): the performer's head pose is estimated per frame
from the tracked 2D points with a generic face model (the layout's pose
points: hairline and inner eye corners) and written as the head's
translate/orient xformOps, relative to the neutral frame. The performer
camera's intrinsics come from --camera (a camera.json: width, height, fx, fy,
cx, cy), else the subject's camera, else --head-pose 2d is the only choice,
which lifts the 2D similarity to xformOps instead.

--frames A-B writes the chunk OUT.A-B.usda instead, for farms; assemble the
chunks with `usdexpr stitch OUT`. --smooth SIGMA smooths every trajectory
with a Gaussian of SIGMA frames before mapping (sec. 14.1).
"""

import sys

NAME = "map"
HELP = "driver + subject -> shot stage (time-sampled textures, weights, points, head motion)"
ORDER = 50
EXAMPLES = (
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --smooth 1.5",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --frames 1-48",
)


def add_arguments(p):
    from ..core.synthesis import METHODS
    from ..pipeline.settings import DEFAULTS
    from ._common import add_inference_arguments, add_synthesis_arguments

    p.add_argument("--subject", required=True, help="subject asset (usdexpr build)")
    p.add_argument("--driver", required=True, help="driver stage (usdexpr import-curves)")
    p.add_argument("--out", required=True, help="shot stage to write (.usda); with --frames, OUT.A-B.usda")
    p.add_argument("--frames", default=None, metavar="A-B", help="only frames A..B, into a chunk layer")
    p.add_argument("--smooth", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian smoothing of trajectories, sigma in frames (default 0: none)")
    p.add_argument("--textures", default=None, metavar="DIR",
                   help="folder for the per-frame textures (default: textures/ beside OUT)")
    p.add_argument("--no-unfold", action="store_true",
                   help="write folded geometry as mapped (default: relax folded triangles' displacements)")
    p.add_argument("--method", default=DEFAULTS.method, choices=METHODS,
                   help="synthesis method (baselines: global, warp_only)")
    p.add_argument("--head-pose", default="3d", choices=("3d", "2d"),
                   help="head transform: 3D pose from the 2D points (sec. 12.1) or the 2D similarity "
                        "(default %(default)s)")
    p.add_argument("--camera", default=None, metavar="FILE.json",
                   help="performer camera intrinsics (camera.json); default: the subject's camera")
    add_inference_arguments(p)
    add_synthesis_arguments(p)


def main(args):
    from tqdm import tqdm

    from ..io.driver import read_driver
    from ..io.shot import parse_frames
    from ..io.subject import read_subject
    from ..pipeline.map import check_compatible, head_pose_hook, map_shot
    from ._common import require_usd_out, settings_from_args

    if args.smooth < 0:
        args._parser.error(f"--smooth must be >= 0, got {args.smooth}")
    require_usd_out(args)
    settings = settings_from_args(args)
    frames = parse_frames(args.frames) if args.frames is not None else None
    track = read_driver(args.driver)
    subject = read_subject(args.subject)

    def progress(it, n):
        return tqdm(it, total=n, desc="map", unit="frame", file=sys.stderr, disable=None)

    check_compatible(subject, track)
    hook = None
    if args.head_pose == "3d":
        hook = head_pose_hook(subject, track, camera=args.camera, subject_path=args.subject, smooth=args.smooth)
    r = map_shot(subject, track, args.out, settings, frames=frames, smooth=args.smooth, texture_dir=args.textures,
                 subject_path=args.subject, driver_path=args.driver, progress=progress,
                 repair=not args.no_unfold, frame_hook=hook)
    print(f"{r['path']}: {r['frames']} frames ({r['first']}-{r['last']}) in {r['seconds']:.1f} s; "
          f"face scale {r['scale']:.3f}, rotation {r['rotation_deg']:.1f} deg; "
          f"{'propagated from ' + str(len(track.indices)) + ' points' if r['propagated'] else 'all points tracked'}; "
          f"{r['folded_frames']} frames had folded triangles"
          + (f", {r['left_folded']} still folded" if r['left_folded'] else (", repaired" if r['folded_frames'] else "")))
    if frames is not None:
        print(f"assemble the chunks with: usdexpr stitch {args.out}")
    return 0

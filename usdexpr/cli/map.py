"""Map a performer's driver onto a subject: a time-sampled USD shot stage.

Per frame: motion compensation (the 2D similarity between the frame and the
performer's neutral on the stable points, undone: sec. 12), expression
mapping (the compensated displacement, scaled by the ratio of the RMS radii
of the stable points of the two neutrals and rotated into the subject, added
to the subject's neutral: sec. 11), motion propagation to every point
(sec. 10), synthesis (sec. 6-8), then a texture file
textures/STEM.RUN/face.####.png (RUN: a hash of the inputs, so the same inputs
give the same files) and the frame's time samples (weights per region,
points, head similarity as expr:similarity and xformOps). The run is one
transaction: everything is staged under hidden names and switched in at the
end, the stage last, then the textures and layers the previous stage used and
this one does not are removed; an interrupted (Ctrl-C, SIGTERM) or failed run
leaves the previous stage whole and no file of its own.
Frames whose mapped geometry folds a triangle (noisy tracks) are repaired by
relaxing the folded part's displacement (--no-unfold keeps them as mapped).

3D head pose (sec. 12.1): the performer's head pose is estimated per frame
from the tracked 2D points with a generic face model (the layout's pose
points: hairline and inner eye corners) and written as the head's
translate/orient xformOps, relative to the neutral frame. The performer
camera's intrinsics come from --camera (a camera.json: width, height, fx, fy,
cx, cy), else the subject's camera, else --head-pose 2d is the only choice,
which lifts the 2D similarity to xformOps instead.

--frames SPEC writes a chunk instead, for farms: a frame list as farms write
them (1-48, 1-48x2 every other frame, 1:48, 1,5,10, or mixtures such as
1-24,30-48x2). The chunk is OUT.A-B.usda, A and B the first and last frame
listed, and holds exactly the listed frames (1-48x2 gives OUT.1-47.usda with
24 frames); assemble the chunks with `usdexpr stitch OUT`. Smoothing and the
neutral use the whole driver, so chunks equal the same frames of one map.
--smooth SIGMA smooths every trajectory with a Gaussian of SIGMA frames
before mapping (sec. 14.1).

--workers N synthesizes N frames at once on threads and encodes N textures
at once (default: the CPU cores, at most 4; 1: one frame after another);
frames are written in order and the files do not depend on N.

Progress: --progress (default: a bar on a terminal, else one JSON line per
finished frame on stderr: {"what", "frame", "done", "total", "seconds",
"output"}). --json prints one object on stdout: the stage written, the
frames, the texture folder, counts and seconds.
"""

NAME = "map"
HELP = "driver + subject -> shot stage (time-sampled textures, weights, points, head motion)"
ORDER = 50
EXAMPLES = (
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --smooth 1.5",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --frames 1-48",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --frames 1-48x2 "
    "--progress json --json",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --mesh",
    "usdexpr map --subject subject/subject.usda --driver driver.usda --out shot/shot.usda --texture-format exr",
)


def add_arguments(p):
    from ..core.synthesis import METHODS
    from ..pipeline.settings import DEFAULTS
    from ._common import (add_inference_arguments, add_json_argument, add_progress_argument, add_synthesis_arguments,
                          frames_type, smooth_type, workers_type)

    p.add_argument("--subject", required=True, help="subject asset (usdexpr build)")
    p.add_argument("--driver", required=True, help="driver stage (usdexpr import-curves)")
    p.add_argument("--out", required=True, help="shot stage to write (.usda); with --frames, OUT.A-B.usda")
    p.add_argument("--frames", type=frames_type, default=None, metavar="SPEC",
                   help="only these frames, into the chunk OUT.FIRST-LAST.usda: A-B, A-BxN (every Nth), A:B, "
                        "A,B,C or mixtures (1-24,30-48x2)")
    p.add_argument("--smooth", type=smooth_type, default=0.0, metavar="SIGMA",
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
    p.add_argument("--mesh", action="store_true",
                   help="write the deforming face as UsdSkel: the region x example blend shapes of the 3D "
                        "mesh synthesis (sec. 9) once, their weights per frame (a subject built with --meshes)")
    p.add_argument("--texture-format", default="png", choices=("png", "exr"),
                   help="per-frame textures: 8-bit sRGB PNG for review or half-float linear EXR for compositing "
                        "(default %(default)s; recorded in the shot)")
    p.add_argument("--camera", default=None, metavar="FILE.json",
                   help="performer camera intrinsics (camera.json); default: the subject's camera")
    p.add_argument("--workers", type=workers_type, default=None, metavar="N",
                   help="frames synthesized at once, and textures encoded at once, on threads (default: the "
                        "CPU cores, at most 4); the output is the same byte for byte whatever N")
    add_inference_arguments(p)
    add_synthesis_arguments(p)
    add_progress_argument(p)
    add_json_argument(p, "the stage written, its frames, the texture folder, counts and seconds")


def main(args):
    from pathlib import Path

    from ..io.driver import read_driver
    from ..io.shot import chunk_path, texture_pattern
    from ..io.checks import open_subject
    from ..pipeline.map import check_compatible, frame_selection, head_pose_hook, map_shot, run_id
    from ._common import print_json, progress_for, refuse_stdio, require_usd_out, settings_from_args

    refuse_stdio(args, "subject", "driver", "out", "textures", "camera")
    require_usd_out(args)
    settings = settings_from_args(args)
    track = read_driver(args.driver)
    subject = open_subject(args.subject)
    nums = track.frame_numbers
    textures = Path(args.textures) if args.textures is not None else Path(args.out).parent / "textures"
    check_compatible(subject, track)
    sel = frame_selection(track, args.frames)
    stage = Path(args.out) if args.frames is None else chunk_path(args.out, int(nums[sel[0]]), int(nums[sel[-1]]))
    run = run_id(subject, track, settings, args.frames, args.smooth, args.subject, not args.no_unfold, args.mesh,
                 args.texture_format)
    textures = textures / f"{stage.stem}.{run}"

    def describe(row):
        frame = int(nums[row])
        return frame, textures / texture_pattern(args.texture_format).format(frame=frame)

    hook = None
    if args.head_pose == "3d":
        hook = head_pose_hook(subject, track, camera=args.camera, subject_path=args.subject, smooth=args.smooth,
                              frames=args.frames)
    r = map_shot(subject, track, args.out, settings, frames=args.frames, smooth=args.smooth,
                 texture_dir=args.textures, subject_path=args.subject, driver_path=args.driver,
                 progress=progress_for(args, "map", describe), repair=not args.no_unfold, frame_hook=hook,
                 mesh=args.mesh, texture_format=args.texture_format, run=run, workers=args.workers)
    if args.json:
        print_json({"command": "map", "stage": r["path"], "chunk": args.frames is not None,
                    "frames": r["frames"], "first": r["first"], "last": r["last"],
                    "frame_list": args.frames if args.frames is not None else None, "textures": textures,
                    "folded_frames": r["folded_frames"], "left_folded": r["left_folded"],
                    "propagated": r["propagated"], "tracked_points": len(track.indices),
                    "scale": r["scale"], "rotation_deg": r["rotation_deg"], "seconds": round(r["seconds"], 3)})
        return 0
    print(f"{r['path']}: {r['frames']} frames ({r['first']}-{r['last']}) in {r['seconds']:.1f} s; "
          f"face scale {r['scale']:.3f}, rotation {r['rotation_deg']:.1f} deg; "
          f"{'propagated from ' + str(len(track.indices)) + ' points' if r['propagated'] else 'all points tracked'}; "
          f"{r['folded_frames']} frames had folded triangles"
          + (f", {r['left_folded']} still folded" if r['left_folded'] else (", repaired" if r['folded_frames'] else "")))
    if args.frames is not None:
        print(f"assemble the chunks with: usdexpr stitch {args.out}")
    return 0

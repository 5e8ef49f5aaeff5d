"""Render a shot stage with pyrender, headless (EGL): numbered PNG frames and an optional movie.

Reads only the stage: the face mesh (its points and normals at each time,
vertex or face-varying primvars:st), the time-sampled texture file of its
UsdPreviewSurface, the head's xformOps, and the stage camera (/Shot/Camera,
or --camera PATH) or else a default frontal one. Lit by a soft frontal light,
a key and a fill. Frames are DIR/<stage stem>.####.png (#### = time code);
the same stage renders the same pixels on the same machine. --movie writes an
H.264 .mp4 with imageio-ffmpeg's bundled ffmpeg.

--frames takes a farm's frame list (1-48, 1-48x2, 1:48, 1,5,10 or mixtures);
the listed frames inside the stage's range are rendered. Progress: --progress
(default: a bar on a terminal, else one JSON line per finished frame on
stderr: {"what", "frame", "done", "total", "seconds", "output"}; "seconds" is
that frame's). --json prints one object on stdout: the frames written, the
movie, seconds, first_frame_seconds (the start: stage, EGL context, shaders,
and the first frame) and seconds_per_frame (the frames after the first).
One renderer and one scene serve the whole shot: per frame only the head's
transform, the texture (when its file changes) and deforming points are
updated, and each frame's PNG is encoded on a second thread while the next
renders.
"""

from ._common import add_json_argument, add_progress_argument, frames_type, size_type

NAME = "render"
HELP = "render a shot stage to PNG frames (and an .mp4) with pyrender, headless"
ORDER = 70
EXAMPLES = (
    "usdexpr render out/shot.usda --out out/frames --movie out/shot.mp4",
    "usdexpr render shot.usda --out frames --frames 1-24 --size 300x400",
    "usdexpr render shot.usda --out frames --frames 1-48x4,72 --progress json --json",
    "usdexpr render shot.usda --out frames --camera /Shot/Camera",
)


def add_arguments(p):
    p.add_argument("stage", help="shot stage (.usda/.usdc) written by usdexpr map")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the numbered PNG frames")
    p.add_argument("--frames", type=frames_type, default=None, metavar="SPEC",
                   help="time codes to render: A-B, A-BxN (every Nth), A:B, A,B,C or mixtures (default: the whole "
                        "shot)")
    p.add_argument("--size", type=size_type(), default=None, metavar="WxH",
                   help="output size (default: the texture's height at the camera's aspect)")
    p.add_argument("--movie", default=None, metavar="FILE.mp4", help="also encode the frames as an H.264 movie")
    p.add_argument("--camera", default=None, metavar="PATH",
                   help="camera prim to render through (default /Shot/Camera, else a frontal camera)")
    add_progress_argument(p)
    add_json_argument(p, "the frames written, the movie, seconds and seconds a frame")


def main(args):
    import time
    from pathlib import Path

    from ..render.shot import frame_path, render_shot
    from ._common import print_json, progress_for, refuse_stdio

    refuse_stdio(args, "stage", "out", "movie")
    if args.movie is not None and not str(args.movie).lower().endswith((".mp4", ".mov", ".mkv")):
        args._parser.error(f"--movie must end in .mp4, .mov or .mkv, got {args.movie}")
    stem = Path(args.stage).stem
    shown = progress_for(args, "render", lambda t: (t, frame_path(args.out, stem, t)))
    finished = []   # when each frame was done (its file written)

    def progress(it, total):
        for item in shown(it, total):
            yield item
            finished.append(time.perf_counter())

    t0 = time.perf_counter()
    written = render_shot(args.stage, args.out, frame_range=args.frames, size=args.size, movie=args.movie,
                          camera=args.camera, progress=progress)
    seconds = time.perf_counter() - t0
    # the first frame also carries the start (stage, EGL context, shaders); the rest is the steady rate
    first = finished[0] - t0 if finished else seconds
    per_frame = (finished[-1] - finished[0]) / (len(finished) - 1) if len(finished) > 1 else first
    if args.json:
        print_json({"command": "render", "stage": args.stage, "out": args.out, "frames": len(written),
                    "first": written[0].name, "last": written[-1].name, "written": written,
                    "movie": args.movie, "seconds": round(seconds, 3), "first_frame_seconds": round(first, 3),
                    "seconds_per_frame": round(per_frame, 4)})
        return 0
    movie = f"; movie {args.movie}" if args.movie else ""
    print(f"{args.out}: {len(written)} frames ({written[0].name} .. {written[-1].name}){movie} in {seconds:.1f} s "
          f"({per_frame:.3f} s a frame after the first, which took {first:.2f} s)")
    return 0

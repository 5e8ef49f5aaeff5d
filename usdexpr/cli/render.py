"""Render a shot stage with pyrender, headless (EGL): numbered PNG frames and an optional movie.

Reads only the stage: the face mesh (its points and normals at each time,
vertex or face-varying primvars:st), the time-sampled texture file of its
UsdPreviewSurface, the head's xformOps, and the stage camera (/Shot/Camera,
or --camera PATH) or else a default frontal one. Lit by a soft frontal light,
a key and a fill. Frames are DIR/<stage stem>.####.png (#### = time code);
the same stage renders the same pixels on the same machine. --movie writes an
H.264 .mp4 with imageio-ffmpeg's bundled ffmpeg.
"""

import sys

from ._common import size_type

NAME = "render"
HELP = "render a shot stage to PNG frames (and an .mp4) with pyrender, headless"
ORDER = 70
EXAMPLES = (
    "usdexpr render out/shot.usda --out out/frames --movie out/shot.mp4",
    "usdexpr render shot.usda --out frames --frames 1-24 --size 300x400",
    "usdexpr render shot.usda --out frames --camera /Shot/Camera",
)


def add_arguments(p):
    p.add_argument("stage", help="shot stage (.usda/.usdc) written by usdexpr map")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the numbered PNG frames")
    p.add_argument("--frames", default=None, metavar="A-B", help="time codes to render (default: the whole shot)")
    p.add_argument("--size", type=size_type(), default=None, metavar="WxH",
                   help="output size (default: the texture's height at the camera's aspect)")
    p.add_argument("--movie", default=None, metavar="FILE.mp4", help="also encode the frames as an H.264 movie")
    p.add_argument("--camera", default=None, metavar="PATH",
                   help="camera prim to render through (default /Shot/Camera, else a frontal camera)")


def main(args):
    from tqdm import tqdm

    from ..render.shot import parse_frames, render_shot

    frames = parse_frames(args.frames) if args.frames is not None else None
    size = args.size
    if args.movie is not None and not str(args.movie).lower().endswith((".mp4", ".mov", ".mkv")):
        args._parser.error(f"--movie must end in .mp4, .mov or .mkv, got {args.movie}")

    def progress(it, total):
        return tqdm(it, total=total, desc="render", unit="frame", file=sys.stderr, disable=None)

    written = render_shot(args.stage, args.out, frame_range=frames, size=size, movie=args.movie,
                          camera=args.camera, progress=progress)
    movie = f"; movie {args.movie}" if args.movie else ""
    print(f"{args.out}: {len(written)} frames ({written[0].name} .. {written[-1].name}){movie}")
    return 0

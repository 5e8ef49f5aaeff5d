"""Track a real face: MediaPipe Face Mesh (478 points with irises) on a video or a folder of photos.

INPUT is a video (anything ffmpeg decodes: mp4, mov, mkv, ...) or a folder of
photos (NAME.png|jpg|jpeg|tif|tiff|exr).

A video is tracked in MediaPipe's video mode (each frame's face region follows
the previous frame's points) and gives --out OUT.json, a JSON sequence
{"layout": "mediapipe478", "fps": <the file's>, "frame_numbers": [...],
"frames": [[[x, y], ...] or null, ...]} (null: no face in that frame), which
`usdexpr import-curves` reads. Frame numbers are the 0-based source frame
index: --frames A-B tracks frames A..B inclusive, --every N keeps every N-th
of them (A, A+N, ...; every frame in between is still tracked, so the points
of a frame do not depend on N). --images-out DIR (absent or empty) also writes
each kept frame with a face as DIR/frame.NNNN.png beside DIR/frame.NNNN.json
({"layout": "mediapipe478", "points": [[x, y], ...]}): a capture folder that
`usdexpr select-examples` and `usdexpr build` read.

A folder of photos is tracked photo by photo (static mode) and gives NAME.json
beside each photo, or in --out DIR when given. A photo without a face is an
error naming it, and nothing is written.

Points are pixels, x right, y down, origin at the top-left pixel's corner
(MediaPipe's normalized coordinates times the image size, plus half a pixel:
MediaPipe puts the first pixel's centre at 0). MediaPipe's depth is not
written (the points readers are 2D). Where a frame shows several faces the
largest is tracked and a warning on stderr lists the frames.

Needs MediaPipe: pip install 'usdexpr[track]'.
"""

import itertools
import json
import sys
from pathlib import Path

from ._common import add_progress_argument, progress_for

NAME = "track"
HELP = "track a real face in a video or photo folder with MediaPipe Face Mesh (478 points)"
ORDER = 12
EXAMPLES = (
    "usdexpr track performance.mp4 --out performance.json",
    "usdexpr track capture.mp4 --out capture.json --frames 232-471 --every 4 --images-out capture/",
    "usdexpr track photos/",
    "usdexpr track photos/ --out points/ --json",
)


def add_arguments(p):
    from ..pipeline.track import LAYOUTS

    p.add_argument("input", metavar="INPUT", help="a video file or a folder of photos")
    p.add_argument("--out", default=None, metavar="OUT",
                   help="video: the JSON sequence to write (.json; required); photos: the folder for the NAME.json "
                        "files (default: beside each photo)")
    p.add_argument("--layout", default=LAYOUTS[0], choices=LAYOUTS, help="point layout (default %(default)s)")
    p.add_argument("--frames", default=None, metavar="A-B",
                   help="video: only source frames A..B, inclusive, 0-based (default: all)")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="video: keep every N-th frame from A (default 1: all)")
    p.add_argument("--images-out", default=None, metavar="DIR",
                   help="video: also write each kept frame with a face as DIR/frame.NNNN.png + .json "
                        "(DIR absent or empty)")
    p.add_argument("--json", action="store_true", help="print what was written as one JSON object")
    add_progress_argument(p)


def main(args):
    from ..io.shot import parse_frames
    from ..pipeline.track import track

    src = Path(args.input)
    if args.every < 1:
        args._parser.error(f"--every must be >= 1, got {args.every}")
    if src.is_dir():
        for flag, value in (("--frames", args.frames), ("--images-out", args.images_out)):
            if value is not None:
                args._parser.error(f"{flag} is for videos; {src} is a folder of photos")
        if args.every != 1:
            args._parser.error(f"--every is for videos; {src} is a folder of photos")
        if args.out is not None and args.out.lower().endswith(".json"):
            args._parser.error(f"--out for a folder of photos is a folder, got {args.out}")
    elif args.out is None:
        args._parser.error("--out OUT.json is required for a video")
    elif not args.out.lower().endswith(".json"):
        args._parser.error(f"--out for a video must be a .json file, got {args.out}")
    frames = parse_frames(args.frames) if args.frames is not None else None
    if frames is not None and frames[0] < 0:
        args._parser.error(f"--frames {args.frames}: frame numbers start at 0")

    photo_numbers = itertools.count()

    def describe(item):
        """A video frame's (number, image) or a photo -> (frame number, output): the photo's position in
        the folder; nothing is written before the whole input has tracked."""
        return (item[0], None) if isinstance(item, tuple) else (next(photo_numbers), None)

    progress = progress_for(args, "track", describe)

    s = track(src, args.out, images_out=args.images_out, layout=args.layout, frames=frames, every=args.every,
              progress=progress)
    if s.multiple_faces:
        shown = ", ".join(str(v) for v in s.multiple_faces[:20]) + (", ..." if len(s.multiple_faces) > 20 else "")
        what = "frames" if s.kind == "video" else "photos"
        print(f"usdexpr track: warning: more than one face in {len(s.multiple_faces)} {what}, the largest was "
              f"tracked: {shown}", file=sys.stderr)
    if args.json:
        print(json.dumps({
            "input": str(src), "kind": s.kind, "out": str(s.out),
            "images_out": None if s.images_out is None else str(s.images_out),
            "layout": args.layout, "frames": s.frames, "tracked": s.tracked, "null": len(s.null_frames),
            "null_frames": s.null_frames, "multiple_faces": s.multiple_faces,
            "first": s.frame_numbers[0] if s.frame_numbers else None,
            "last": s.frame_numbers[-1] if s.frame_numbers else None,
            "fps": s.fps, "size": None if s.size is None else list(s.size),
            "files": len(s.written), "seconds": round(s.seconds, 3)}, indent=1))
    else:
        span = f" ({s.frame_numbers[0]}-{s.frame_numbers[-1]})" if s.frame_numbers else ""
        size = f", {s.size[0]}x{s.size[1]}" if s.size else ""
        fps = f", {s.fps:.3f} fps" if s.fps else ""
        where = (f"{s.out}" + (f" and {s.images_out}/" if s.images_out else "") if s.kind == "video"
                 else f"{s.frames} points files in {s.out}/")
        print(f"{where}: {s.frames} {'frames' if s.kind == 'video' else 'photos'}{span}{size}{fps}; "
              f"{s.tracked} with a face, {len(s.null_frames)} without; {s.seconds:.1f} s")
    return 0

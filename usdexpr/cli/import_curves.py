"""Import a performer's tracked feature points as a USD driver stage.

Reads a folder of per-frame points files (frame number in each name), an
.npy of shape (frames, points, 2 or 3), an OpenFace 2.0 CSV (x_0..x_67,
y_0..y_67; rows with success 0 are lost), a JSON sequence or a driver stage.
A source layout that is a subset of LAYOUT (ibug68 into ict134) is mapped by
the layout's named correspondence. Lost frames and points are filled by
linear interpolation over time (edges held) and counted; a sequence with more
than half its frames lost is refused. The performer's neutral is the given
frame, or else chosen automatically: the frame whose similarity-aligned shape
is closest to the median aligned shape of the whole sequence, among the frames
with no lost point.
"""


NAME = "import-curves"
HELP = "tracked points (folder, .npy, OpenFace CSV, JSON) -> driver stage"
ORDER = 40
EXAMPLES = (
    "usdexpr import-curves sample/performer/tracked40.json --layout ict134 --out driver.usda",
    "usdexpr import-curves openface/video.csv --layout ict134 --out driver.usda --neutral-frame 1",
    "usdexpr import-curves tracks.npy --layout ict134 --source-layout ibug68 --fps 30 --out driver.usda",
)


def add_arguments(p):
    p.add_argument("source", help="folder of per-frame points files, .npy, OpenFace .csv, JSON sequence or .usda")
    p.add_argument("--layout", required=True, help="layout the driver drives (the subject's), e.g. ict134")
    p.add_argument("--out", required=True, help="driver stage to write (.usda/.usdc)")
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: the source's, else 24)")
    p.add_argument("--neutral-frame", type=int, default=None, metavar="K",
                   help="frame number of the performer's neutral (default: automatic choice)")
    p.add_argument("--source-layout", default=None, metavar="NAME",
                   help="layout of the source's rows when the file does not say (e.g. ibug68)")


def main(args):
    from ..io.driver import import_curves
    from ..io.layouts import load_layout
    from ._common import require_usd_out

    from ..io.atomic import check_output_path
    from ..io.points import MAX_FPS

    if args.fps is not None and not 0 < args.fps <= MAX_FPS:  # NaN and inf fail too
        args._parser.error(f"--fps must be a finite number of frames per second, 0 < fps <= {MAX_FPS:g}; "
                           f"got {args.fps}")
    require_usd_out(args)
    check_output_path(args.out, what="driver stage")
    layout = load_layout(args.layout)
    r = import_curves(args.source, layout, args.out, fps=args.fps, neutral_frame=args.neutral_frame,
                      source_layout=args.source_layout)
    fps_note = "" if r["fps_given"] else " (assumed; pass --fps)"
    print(f"{args.out}: {r['frames']} frames ({r['first']}-{r['last']}) of {r['points']} points "
          f"({r['source_layout']} -> {args.layout}) at {r['fps']:g} fps{fps_note}; "
          f"filled {r['lost_frames']} lost frames, {r['lost_points']} lost point samples; "
          f"neutral frame {r['neutral_frame']} ({r['neutral_choice']})")
    return 0

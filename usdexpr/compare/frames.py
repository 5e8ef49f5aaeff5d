"""Image and folder comparison on files: frame results, statistics lines and summaries.

:func:`compare_files` compares an image with a reference image;
:func:`compare_folders` a folder of numbered frames with a reference folder
(frames matched by file name without extension; a frame only in one of the two
is a failure named ``missing`` or ``extra``), writing a heat-colour diff image
for each failing frame; :func:`compare_paths` takes either, as ``usdexpr
compare`` does.
"""

from dataclasses import dataclass
from pathlib import Path

from ..errors import ImageReadError, InputError
from ..io.images import IMAGE_EXTENSIONS, read_image, write_image
from . import imagediff

#: Channel names used in messages.
CHANNEL_NAMES = "RGBA"

#: Frame statuses that count as passing.
PASSING = ("pass", "warn")

#: Exit statuses, idiff's: every frame passes; some warn and none fails; some fail (over the thresholds,
#: missing or extra); some differ in size; an input cannot be read. Usage errors exit :data:`EXIT_USAGE`.
EXIT_PASS, EXIT_WARN, EXIT_FAIL, EXIT_SIZE, EXIT_FILE = 0, 1, 2, 3, 4
#: The exit status of a usage error of ``compare`` and ``render-test`` (sysexits' EX_USAGE): idiff's own
#: usage errors exit 1, which is its warning; a status apart from all of idiff's keeps them apart.
EXIT_USAGE = 64

_FRAME_EXIT = {"pass": EXIT_PASS, "warn": EXIT_WARN, "fail": EXIT_FAIL, "missing": EXIT_FAIL, "extra": EXIT_FAIL,
               "size": EXIT_SIZE, "error": EXIT_FILE}


def exit_status(frames):
    """idiff's exit status of a comparison: the worst of its frames' (:data:`EXIT_PASS` .. :data:`EXIT_FILE`).

    ``pass`` 0, ``warn`` 1, ``fail``/``missing``/``extra`` 2, ``size`` 3,
    ``error`` 4; no frames at all is 2.
    """
    if not frames:
        return EXIT_FAIL
    return max(_FRAME_EXIT[f.status] for f in frames)


@dataclass
class FrameResult:
    """The outcome of one frame.

    Attributes
    ----------
    name : str
        The frame's file name without extension.
    status : {'pass', 'warn', 'fail', 'missing', 'extra', 'size', 'error'}
        ``missing``: in the reference only; ``extra``: in the result only;
        ``size``: the two differ in size; ``error``: unreadable (render tests).
    result, reference, diff : Path or None
    stats : imagediff.DiffStats or None
    message : str
    """

    name: str
    status: str
    result: Path = None
    reference: Path = None
    stats: imagediff.DiffStats = None
    diff: Path = None
    message: str = ""

    @property
    def passed(self):
        """True for status ``pass`` or ``warn``."""
        return self.status in PASSING

    def to_dict(self):
        """A JSON-safe dict of the frame, its paths and its statistics."""
        return {"name": self.name, "status": self.status, "passed": self.passed,
                "result": None if self.result is None else str(self.result),
                "reference": None if self.reference is None else str(self.reference),
                "diff": None if self.diff is None else str(self.diff),
                "message": self.message, "stats": None if self.stats is None else self.stats.to_dict()}


def image_files(folder):
    """The image files directly in ``folder``, by name without extension.

    Parameters
    ----------
    folder : Path

    Returns
    -------
    dict of str to Path, sorted by name

    Raises
    ------
    InputError
        When two files share a name with different extensions (ambiguous).
    """
    folder = Path(folder)
    found = {}
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.name.startswith(".") or p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        if p.stem in found:
            raise InputError(f"{folder}: frame {p.stem!r} is ambiguous ({found[p.stem].name} and {p.name}); "
                             "valid: one image file per frame name")
        found[p.stem] = p
    return dict(sorted(found.items()))


def reference_files(folder, variant=None):
    """Reference frames of ``folder``, preferring ``folder/variant/NAME.*`` when present.

    Parameters
    ----------
    folder : Path
    variant : str or None
        A renderer key (see :func:`usdexpr.compare.rendertest.renderer_key`).

    Returns
    -------
    dict of str to Path
        Every frame name of the default set and of the variant set.
    """
    refs = image_files(folder) if Path(folder).is_dir() else {}
    if variant:
        vdir = Path(folder) / variant
        if vdir.is_dir():
            refs.update(image_files(vdir))
    return dict(sorted(refs.items()))


def channel_name(c):
    """The name of channel ``c`` in messages: R, G, B, A, then ``channel N``."""
    return CHANNEL_NAMES[c] if c < len(CHANNEL_NAMES) else f"channel {c}"


def diff_path(diff_dir, name):
    """The diff image of frame ``name``: ``diff_dir/NAME.diff.png``."""
    return Path(diff_dir) / f"{name}.diff.png"


def _oiio_compare(result, reference, t):
    """OpenImageIO's ``ImageBufAlgo.compare`` of two files, as a FrameResult's pieces.

    Returns ``("size", message)``, ``("stats", DiffStats)``, or None where the
    numpy path must decide (a metric other than ``abs``, or a NaN or infinite
    value, which idiff skips and usdexpr counts as failing).
    """
    import OpenImageIO as oiio

    bufs = []
    for p in (result, reference):
        if not Path(p).is_file():
            raise ImageReadError(f"{p}: image file does not exist")
        buf = oiio.ImageBuf(str(p))
        if buf.has_error or not buf.read(0, 0, True, oiio.FLOAT):
            raise ImageReadError(f"{p}: cannot read the image ({buf.geterror().strip() or 'unknown format'})")
        bufs.append(buf)
    a, b = (x.spec() for x in bufs)
    if (a.width, a.height) != (b.width, b.height):
        return "size", f"size differs: result {a.width}x{a.height}, reference {b.width}x{b.height}"
    if t.metric != "abs":
        return None
    peak = 1.0
    for buf, spec in zip(bufs, (a, b)):
        if spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE):
            st = oiio.ImageBufAlgo.computePixelStats(buf)
            if any(st.nancount) or any(st.infcount):
                return None
            peak = max(peak, *(abs(v) for v in st.min), *(abs(v) for v in st.max))
    cr = oiio.ImageBufAlgo.compare(bufs[0], bufs[1], t.fail, t.warn, t.failrelative, t.warnrelative)
    if cr.error:
        return None
    return "stats", imagediff.stats_from_counts(a.width, a.height, max(a.nchannels, b.nchannels), cr.meanerror,
                                                cr.rms_error, cr.maxerror, cr.maxx, cr.maxy, cr.maxc, cr.nfail,
                                                cr.nwarn, peak, t)


def compare_files(result, reference, thresholds=None, diff_dir=None, name=None, diff_scale=None):
    """Compare one result image with its reference.

    The ``abs`` metric takes its numbers from OpenImageIO's
    ``ImageBufAlgo.compare`` (idiff's own code); the images are read into
    arrays only for the other metrics, for a pair with a NaN or infinite
    value, or for the diff image of a failing frame.

    Parameters
    ----------
    result, reference : Path
    thresholds : imagediff.Thresholds, optional
    diff_dir : Path, optional
        Where ``NAME.diff.png`` is written when the frame fails: the heat map
        (:func:`imagediff.diff_image`) with its legend (:func:`imagediff.with_legend`).
    name : str, optional
        Frame name; the result's file name without extension by default.
    diff_scale : float, optional
        The error the diff image shows as white (default ``tolerances.COMPARE_HARDFAIL``).

    Returns
    -------
    FrameResult
        Status ``pass``, ``warn``, ``fail`` or ``size``.

    Raises
    ------
    ImageReadError
        When either file cannot be read.
    """
    t = thresholds or imagediff.Thresholds()
    result, reference = Path(result), Path(reference)
    name = name or result.stem
    fast = _oiio_compare(result, reference, t)
    if fast is not None and fast[0] == "size":
        return FrameResult(name, "size", result, reference, message=fast[1])
    a = b = None
    if fast is not None:
        stats = fast[1]
    else:
        a = read_image(result, channels=None)
        b = read_image(reference, channels=None)
        stats = imagediff.compare(a, b, t)
    fr = FrameResult(name, stats.status, result, reference, stats, message="; ".join(stats.reasons))
    if diff_dir is not None and not fr.passed:
        if a is None:
            a, b = read_image(result, channels=None), read_image(reference, channels=None)
        fr.diff = write_image(diff_path(diff_dir, name),
                              imagediff.with_legend(imagediff.diff_image(a, b, diff_scale), diff_scale))
    return fr


def compare_folders(result_dir, reference_dir, thresholds=None, diff_dir=None, variant=None, on_error="raise",
                    diff_scale=None):
    """Compare a folder of frames with a reference folder, frame by frame.

    Parameters
    ----------
    result_dir, reference_dir : Path
    thresholds : imagediff.Thresholds, optional
    diff_dir : Path, optional
        Diff images of failing frames go here.
    variant : str, optional
        Renderer key: ``reference_dir/variant/NAME.*`` is preferred to
        ``reference_dir/NAME.*``.
    on_error : {'raise', 'record'}
        An unreadable image raises :class:`ImageReadError`, or is recorded as a
        frame with status ``error``.
    diff_scale : float, optional
        The error diff images show as white (:func:`compare_files`).

    Returns
    -------
    list of FrameResult
        Sorted by frame name.
    """
    results = image_files(result_dir)
    refs = reference_files(reference_dir, variant)
    frames = []
    for name in sorted(set(results) | set(refs)):
        if name not in results:
            frames.append(FrameResult(name, "missing", None, refs[name],
                                      message="missing from the result"))
        elif name not in refs:
            frames.append(FrameResult(name, "extra", results[name], None,
                                      message="extra: not in the reference"))
        else:
            try:
                frames.append(compare_files(results[name], refs[name], thresholds, diff_dir, name, diff_scale))
            except ImageReadError as exc:
                if on_error == "raise":
                    raise
                frames.append(FrameResult(name, "error", results[name], refs[name], message=str(exc)))
    return frames



def compare_paths(result, reference, thresholds, diff_out=None, diff_scale=None):
    """Compare two images, two folders of frames, or an image with its frame in a folder.

    Parameters
    ----------
    result, reference : Path
        Both images, both folders, or an image ``result`` and a folder
        ``reference`` (compared with the frame of the same name there).
    thresholds : imagediff.Thresholds
    diff_out : Path, optional
        Diff images of failing frames go here.
    diff_scale : float, optional
        The error diff images show as white (:func:`compare_files`).

    Returns
    -------
    list of FrameResult

    Raises
    ------
    ImageReadError
        A path does not exist, an image cannot be read, or two folders hold no images.
    InputError
        ``result`` is a folder and ``reference`` is not.
    """
    result, reference = Path(result), Path(reference)
    for p, what in ((result, "RESULT"), (reference, "REFERENCE")):
        if not p.exists():
            raise ImageReadError(f"{p}: {what} does not exist; valid: an image file or a folder of frames")
    if result.is_dir():
        if not reference.is_dir():
            raise InputError(f"{reference}: RESULT {result} is a folder, so REFERENCE must be a folder too")
        frames = compare_folders(result, reference, thresholds, diff_out, diff_scale=diff_scale)
        if not frames:
            raise ImageReadError(f"{result} and {reference}: no image files to compare "
                                 f"(valid extensions: {', '.join(IMAGE_EXTENSIONS)})")
        return frames
    if reference.is_dir():
        refs = image_files(reference)
        if result.stem not in refs:
            return [FrameResult(result.stem, "extra", result, None,
                                message=f"no frame {result.stem!r} in the reference folder {reference}")]
        reference = refs[result.stem]
    return [compare_files(result, reference, thresholds, diff_out, diff_scale=diff_scale)]


def format_frame(fr, show_diff=True):
    """One line of statistics for a frame (with the diff image's path when ``show_diff``)."""
    head = f"{fr.status.upper():<7} {fr.name}"
    s = fr.stats
    if s is None:
        return f"{head}  {fr.message}"
    line = (f"{head}  mean {s.mean_error:.3g}  rms {s.rms_error:.3g}  PSNR {s.psnr:.2f} dB  "
            f"max {s.max_error:.3g}")
    if s.max_error:
        line += f" @ ({s.max_x}, {s.max_y}, {channel_name(s.max_c)})"
    line += f"  {s.n_fail} px ({s.percent_fail:.3g}%) failing"
    if s.metric != "abs" and s.metric_value is not None:
        line += f"  {s.metric} {s.metric_value:.5g}"
    if fr.message:
        line += f"  [{fr.message}]"
    if show_diff and fr.diff is not None:
        line += f"  diff: {fr.diff}"
    return line


def summarize(frames):
    """Counts over frames and the overall verdict.

    Returns
    -------
    dict
        ``{"passed": bool, "frames": N, "failed": n, "warned": n, "missing": [...],
        "extra": [...], "line": "PASSED: ..." or "FAILED: ..."}``.
    """
    failed = [f for f in frames if not f.passed]
    missing = [f.name for f in frames if f.status == "missing"]
    extra = [f.name for f in frames if f.status == "extra"]
    warned = sum(f.status == "warn" for f in frames)
    passed = not failed and bool(frames)
    if passed:
        line = f"PASSED: {len(frames)} frame{'s' * (len(frames) != 1)}"
        if warned:
            line += f" ({warned} with warnings)"
    else:
        kinds = []
        if missing:
            kinds.append(f"{len(missing)} missing")
        if extra:
            kinds.append(f"{len(extra)} extra")
        over = sum(f.status == "fail" for f in failed)
        if over:
            kinds.append(f"{over} over thresholds")
        other = len(failed) - len(missing) - len(extra) - over
        if other:
            kinds.append(f"{other} of different size or unreadable")
        line = f"FAILED: {len(failed)} of {len(frames)} frames failed" + (f" ({', '.join(kinds)})" if kinds else "")
        if not frames:
            line = "FAILED: no frames to compare"
    return {"passed": passed, "frames": len(frames), "failed": len(failed), "warned": warned,
            "missing": missing, "extra": extra, "line": line}

"""Image comparison: per-pair statistics and pass/fail verdicts.

The default (``abs``) verdict follows OpenImageIO's ``idiff`` (3.2) exactly, so
a reference test that passes here passes there:

* the images are compared as float; 8-bit files are read the way OpenImageIO
  converts them (``value * (1/255)`` in float32, what
  :func:`usdexpr.io.images.read_image` returns), and the per-value error is
  ``|a - b|`` in float32;
* a pixel *fails* when any channel's error is ``> fail`` (and its relative error
  ``error / mean(|a|, |b|)`` is ``> failrelative``, 0 by default); likewise
  *warns* with ``warn``/``warnrelative``;
* the comparison passes when at most ``allowfailures`` pixels fail (0 by
  default); otherwise it fails when more than ``failpercent`` percent of the
  pixels fail or any error exceeds ``hardfail``; otherwise it *warns* when
  more than ``warnpercent`` percent of the pixels warn or any error exceeds
  ``hardwarn``; otherwise it passes. (As in idiff 3.2, a comparison with no
  failing pixel never warns.) A warning is a pass with a note.
* images with different channel counts are compared over the larger count,
  the missing channels read as 0 (idiff does the same).

One deliberate difference: idiff skips a value that is NaN or infinite in one
image and finite in the other without counting the pixel as failing (only the
maximum error becomes infinite). Here such a pixel fails.

Statistics (mean and RMS error over all values, maximum error with its pixel
and channel, PSNR ``20 log10(peak / rms)`` with ``peak = max(1, max |value|)``)
are idiff's. The ``ssim`` metric is :func:`usdexpr.core.imagestats.ssim`
(Wang et al. 2004, 11x11 Gaussian window, sigma 1.5); :func:`flip_error` wraps
NVIDIA's FLIP when the optional ``flip-evaluator`` package is installed.

Arrays in, statistics out: no files, no printing.
"""

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import tolerances
from ..core.imagestats import check_pair, ssim
from ..errors import InputError

#: Verdict strings, in increasing severity.
PASS, WARN, FAIL = "pass", "warn", "fail"

#: The metrics :func:`compare` understands.
METRICS = ("abs", "psnr", "ssim", "flip")


@dataclass(frozen=True)
class Thresholds:
    """Thresholds of a comparison; the ``abs`` fields mean what idiff's options mean.

    Attributes
    ----------
    fail, failrelative, failpercent, hardfail, allowfailures :
        idiff's ``-fail``, ``-failrelative``, ``-failpercent``, ``-hardfail``,
        ``-allowfailures``.
    warn, warnrelative, warnpercent, hardwarn :
        idiff's ``-warn``, ``-warnrelative``, ``-warnpercent``, ``-hardwarn``
        (defaults are idiff's: any failing pixel within ``failpercent`` warns).
    metric : {'abs', 'psnr', 'ssim', 'flip'}
        What decides the verdict. ``abs`` uses the fields above; the others
        compare one number with ``threshold``.
    threshold : float or None
        ``psnr``: minimum PSNR in dB; ``ssim``: minimum mean SSIM; ``flip``:
        maximum mean FLIP error. None means the metric's default in
        :mod:`usdexpr.tolerances`.
    """

    fail: float = tolerances.COMPARE_FAIL
    failpercent: float = tolerances.COMPARE_FAILPERCENT
    hardfail: float = tolerances.COMPARE_HARDFAIL
    failrelative: float = 0.0
    allowfailures: int = 0
    warn: float = 1e-6
    warnpercent: float = 0.0
    hardwarn: float = math.inf
    warnrelative: float = 0.0
    metric: str = "abs"
    threshold: float = None

    def __post_init__(self):
        if self.metric not in METRICS:
            raise InputError(f"unknown comparison metric {self.metric!r}; valid: {', '.join(METRICS)}")
        for name in ("fail", "failpercent", "hardfail", "failrelative", "warn", "warnpercent", "hardwarn",
                     "warnrelative"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and not math.isnan(value)):
                raise InputError(f"threshold {name} = {value!r} is invalid; valid: a number >= 0")
        if int(self.allowfailures) != self.allowfailures or self.allowfailures < 0:
            raise InputError(f"allowfailures = {self.allowfailures!r} is invalid; valid: an integer >= 0")
        if self.threshold is not None and (not isinstance(self.threshold, (int, float)) or math.isnan(self.threshold)):
            raise InputError(f"metric threshold {self.threshold!r} is invalid; valid: a number")

    @property
    def metric_threshold(self):
        """The threshold of a non-``abs`` metric, with its default filled in."""
        if self.threshold is not None:
            return float(self.threshold)
        return {"psnr": tolerances.COMPARE_MIN_PSNR, "ssim": tolerances.COMPARE_MIN_SSIM,
                "flip": tolerances.COMPARE_MAX_FLIP}.get(self.metric)

    def to_dict(self):
        d = {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in asdict(self).items()}
        d["threshold"] = self.metric_threshold
        return d


@dataclass
class DiffStats:
    """Statistics and verdict of one image pair (idiff's numbers).

    Attributes
    ----------
    width, height, channels, npixels : int
    mean_error, rms_error : float
        Over all ``npixels * channels`` values.
    psnr : float
        ``20 log10(peak / rms_error)``; ``inf`` for identical images.
    max_error : float
    max_x, max_y, max_c : int
        Pixel (column, row from the top) and channel of the first maximum.
    n_fail, n_warn : int
        Pixels with any channel over ``fail`` / ``warn``.
    percent_fail, percent_warn : float
    status : {'pass', 'warn', 'fail'}
    metric : str
    metric_value : float or None
        PSNR, mean SSIM or mean FLIP when that metric was asked for.
    reasons : list of str
        Why it failed or warned, in words.
    """

    width: int
    height: int
    channels: int
    npixels: int
    mean_error: float
    rms_error: float
    psnr: float
    max_error: float
    max_x: int
    max_y: int
    max_c: int
    n_fail: int
    n_warn: int
    percent_fail: float
    percent_warn: float
    status: str = PASS
    metric: str = "abs"
    metric_value: float = None
    reasons: list = field(default_factory=list)

    @property
    def passed(self):
        """True for ``pass`` and ``warn``."""
        return self.status != FAIL

    def to_dict(self):
        """A JSON-safe dict (non-finite numbers become None)."""
        out = {}
        for k, v in asdict(self).items():
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            out[k] = v
        return out


def _exceeds(err, rel, thresh, relthresh):
    # idiff: !(f <= thresh) && !(rel <= relthresh), thresholds as float32.
    return (err > np.float32(thresh)) & (rel > relthresh)


def verdict(n_fail, n_warn, max_error, npixels, thresholds):
    """idiff's pass/warn/fail decision from the counts.

    Parameters
    ----------
    n_fail, n_warn : int
        Failing and warning pixels.
    max_error : float
    npixels : int
    thresholds : Thresholds

    Returns
    -------
    status : {'pass', 'warn', 'fail'}
    reasons : list of str
    """
    t = thresholds
    npels = max(int(npixels), 1)
    hardfail, hardwarn = float(np.float32(t.hardfail)), float(np.float32(t.hardwarn))
    if n_fail <= int(t.allowfailures):
        return PASS, []
    reasons = []
    if n_fail > float(np.float32(t.failpercent)) / 100.0 * npels:
        reasons.append(f"{n_fail} pixels ({100.0 * n_fail / npels:.3g}%) over {t.fail:g}, "
                       f"more than {t.failpercent:g}%")
    if not max_error <= hardfail:
        reasons.append(f"max error {max_error:.6g} over hardfail {t.hardfail:g}")
    if reasons:
        return FAIL, reasons
    if n_warn > float(np.float32(t.warnpercent)) / 100.0 * npels:
        reasons.append(f"{n_warn} pixels ({100.0 * n_warn / npels:.3g}%) over warn {t.warn:g}")
    if not max_error <= hardwarn:
        reasons.append(f"max error {max_error:.6g} over hardwarn {t.hardwarn:g}")
    if reasons:
        return WARN, reasons
    return PASS, []


def abs_error(result, reference):
    """Per-value absolute error, float32 as idiff computes it.

    Parameters
    ----------
    result, reference : (H, W[, C]) float arrays of one size

    Returns
    -------
    err : (H, W, C) float32
        ``|result - reference|``; ``inf`` where exactly one of the two values is
        non-finite (or both are but of different kinds), 0 where both are NaN
        or both infinite.
    """
    a, b = check_pair(result, reference)
    with np.errstate(invalid="ignore", over="ignore"):
        err = np.abs(a - b)
    fa, fb = np.isfinite(a), np.isfinite(b)
    if not (fa.all() and fb.all()):
        bad = ~(fa & fb)
        same_kind = (np.isnan(a) == np.isnan(b)) & (np.isinf(a) == np.isinf(b))
        err[bad & same_kind] = 0.0
        err[bad & ~same_kind] = np.inf
    return err


def compare(result, reference, thresholds=None):
    """Compare two images; return their statistics and verdict.

    Parameters
    ----------
    result, reference : (H, W) or (H, W, C) float arrays
        Same width and height; 8-bit data scaled to [0, 1].
    thresholds : Thresholds, optional

    Returns
    -------
    DiffStats

    Examples
    --------
    >>> a = np.full((4, 4, 3), 0.5, np.float32)
    >>> b = a.copy(); b[1, 2, 0] += 0.1
    >>> s = compare(b, a, Thresholds(fail=0.004, failpercent=10, hardfail=0.2))
    >>> s.status, s.n_fail, (s.max_x, s.max_y, s.max_c)
    ('warn', 1, (2, 1, 0))
    """
    t = thresholds or Thresholds()
    a, b = check_pair(result, reference)
    h, w, c = a.shape
    err = abs_error(a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        meanabs = (np.abs(a) + np.abs(b)) * np.float32(0.5)
        rel = np.where(meanabs > 0, err / np.where(meanabs > 0, meanabs, 1), 0.0)
    rel[~np.isfinite(err)] = np.inf  # a non-finite mismatch fails (idiff only records it as max error)
    failing = _exceeds(err, rel, t.fail, t.failrelative).any(axis=2)
    warning = _exceeds(err, rel, t.warn, t.warnrelative).any(axis=2)
    n_fail, n_warn = int(failing.sum()), int(warning.sum())
    npix = h * w
    err64 = err.astype(np.float64)
    finite = np.isfinite(err64)
    nvals = max(err.size, 1)
    mean_err = float(err64[finite].sum() / nvals)
    rms = math.sqrt(float(np.square(err64[finite]).sum() / nvals))
    if err.size:
        flat = int(np.argmax(err.reshape(-1)))
        max_y, rem = divmod(flat, w * c)
        max_x, max_c = divmod(rem, c)
        max_err = float(err.reshape(-1)[flat])
    else:
        max_y = max_x = max_c = 0
        max_err = 0.0
    fin_a, fin_b = a[np.isfinite(a)], b[np.isfinite(b)]
    peak = max(1.0, float(np.abs(fin_a).max(initial=0.0)), float(np.abs(fin_b).max(initial=0.0)))
    psnr_db = math.inf if rms == 0 else 20.0 * math.log10(peak / rms)
    stats = DiffStats(width=w, height=h, channels=c, npixels=npix, mean_error=mean_err, rms_error=rms,
                      psnr=psnr_db, max_error=max_err, max_x=int(max_x), max_y=int(max_y), max_c=int(max_c),
                      n_fail=n_fail, n_warn=n_warn, percent_fail=100.0 * n_fail / max(npix, 1),
                      percent_warn=100.0 * n_warn / max(npix, 1), metric=t.metric)
    if t.metric == "abs":
        stats.status, stats.reasons = verdict(n_fail, n_warn, max_err, npix, t)
        return stats
    limit = t.metric_threshold
    if t.metric == "psnr":
        value = psnr_db
        ok = value >= limit
        why = f"PSNR {value:.2f} dB below {limit:g} dB"
    elif t.metric == "ssim":
        value = ssim(a, b)
        ok = value >= limit
        why = f"SSIM {value:.5f} below {limit:g}"
    else:
        value = flip_error(a, b)[0]
        ok = value <= limit
        why = f"mean FLIP error {value:.5f} above {limit:g}"
    stats.metric_value = float(value)
    stats.status = PASS if ok else FAIL
    stats.reasons = [] if ok else [why]
    return stats


def stats_from_counts(width, height, channels, mean_error, rms_error, max_error, max_x, max_y, max_c, n_fail,
                      n_warn, peak, thresholds=None):
    """:class:`DiffStats` and the ``abs`` verdict from counts computed elsewhere.

    For OpenImageIO's ``ImageBufAlgo.compare`` (``CompareResults``: meanerror,
    rms_error, maxerror, maxx, maxy, maxc, nfail, nwarn), the numbers idiff
    prints; ``peak`` is ``max(1, max |value|)`` of the two images, the PSNR's peak.

    Returns
    -------
    DiffStats
        With ``metric`` 'abs', its status and reasons from :func:`verdict`.
    """
    t = thresholds or Thresholds()
    npix = int(width) * int(height)
    rms = float(rms_error)
    stats = DiffStats(width=int(width), height=int(height), channels=int(channels), npixels=npix,
                      mean_error=float(mean_error), rms_error=rms,
                      psnr=math.inf if rms == 0 else 20.0 * math.log10(float(peak) / rms),
                      max_error=float(max_error), max_x=int(max_x), max_y=int(max_y), max_c=int(max_c),
                      n_fail=int(n_fail), n_warn=int(n_warn), percent_fail=100.0 * int(n_fail) / max(npix, 1),
                      percent_warn=100.0 * int(n_warn) / max(npix, 1), metric="abs")
    stats.status, stats.reasons = verdict(stats.n_fail, stats.n_warn, stats.max_error, npix, t)
    return stats


def psnr(result, reference, peak=None):
    """Peak signal-to-noise ratio in dB.

    Parameters
    ----------
    result, reference : (H, W[, C]) float arrays
    peak : float, optional
        The peak value; idiff's ``max(1, max |value|)`` by default.

    Returns
    -------
    float
        ``inf`` for identical images.
    """
    a, b = check_pair(result, reference)
    err = abs_error(a, b).astype(np.float64)
    rms = math.sqrt(float(np.mean(np.square(err)))) if err.size else 0.0
    if peak is None:
        peak = max(1.0, float(np.abs(a).max(initial=0.0)), float(np.abs(b).max(initial=0.0)))
    return math.inf if rms == 0 else 20.0 * math.log10(peak / rms)


def flip_available():
    """True when the optional ``flip-evaluator`` package can be imported."""
    try:
        import flip_evaluator  # noqa: F401
    except ImportError:
        return False
    return True


def flip_error(result, reference):
    """NVIDIA FLIP (LDR) between two [0, 1] sRGB images.

    Needs the optional ``flip-evaluator`` package. FLIP is not symmetric; the
    reference is the second argument.

    Parameters
    ----------
    result, reference : (H, W, 3) float arrays in [0, 1]

    Returns
    -------
    mean : float
    error_map : (H, W) float32
    """
    try:
        import flip_evaluator
    except ImportError:
        raise InputError("metric 'flip' needs the optional package flip-evaluator "
                         "(pip install flip-evaluator); valid metrics without it: abs, psnr, ssim") from None
    a, b = check_pair(result, reference)
    if a.shape[2] < 3:
        a, b = np.repeat(a[:, :, :1], 3, axis=2), np.repeat(b[:, :, :1], 3, axis=2)
    a = np.ascontiguousarray(np.clip(a[:, :, :3], 0, 1), dtype=np.float32)
    b = np.ascontiguousarray(np.clip(b[:, :, :3], 0, 1), dtype=np.float32)
    emap, mean, _ = flip_evaluator.evaluate(b, a, "LDR", applyMagma=False)
    emap = np.asarray(emap, np.float32)
    if emap.ndim == 3:
        emap = emap[:, :, 0]
    return float(mean), emap


def heat_colors(t):
    """Map values in [0, 1] to heat colours: black, red, yellow, white.

    Parameters
    ----------
    t : (H, W) float array

    Returns
    -------
    rgb : (H, W, 3) float32 in [0, 1]
    """
    t = np.clip(np.nan_to_num(np.asarray(t, np.float32), nan=1.0, posinf=1.0), 0.0, 1.0)
    r = np.clip(3.0 * t, 0, 1)
    g = np.clip(3.0 * t - 1.0, 0, 1)
    b = np.clip(3.0 * t - 2.0, 0, 1)
    return np.stack([r, g, b], axis=2).astype(np.float32)


def diff_image(result, reference, scale=None, context=0.25):
    """A visible difference image: the amplified per-pixel maximum error in heat colours.

    Parameters
    ----------
    result, reference : (H, W[, C]) float arrays of one size
    scale : float, optional
        The error shown as white; default ``tolerances.COMPARE_HARDFAIL`` (a
        pixel over the default hard limit saturates; 1 code value is dark red).
    context : float
        The reference's grey, times this, shows under pixels without error so
        the viewer can see where the differences are.

    Returns
    -------
    rgb : (H, W, 3) float32 in [0, 1]
    """
    a, b = check_pair(result, reference)
    err = abs_error(a, b).max(axis=2)
    scale = float(scale) if scale else tolerances.COMPARE_HARDFAIL
    t = err / scale
    heat = heat_colors(t)
    grey = np.clip(np.nan_to_num(b[:, :, :3].mean(axis=2)), 0, 1) * np.float32(context)
    return np.clip(heat + (1.0 - np.clip(t, 0, 1))[:, :, None] * grey[:, :, None], 0, 1).astype(np.float32)


#: Height in pixels of the legend strip :func:`with_legend` adds.
LEGEND_HEIGHT = 18


def with_legend(diff, scale=None):
    """``diff`` (a :func:`diff_image`) with a legend strip below: the heat colours from 0 to ``scale``.

    The strip shows the colour of every error from 0 (left) to ``scale``
    (right, white: that error and more), labelled with both numbers, so a
    diff image says what its colours mean.

    Parameters
    ----------
    diff : (H, W, 3) float32
    scale : float, optional
        The error shown as white (as given to :func:`diff_image`).

    Returns
    -------
    (H + LEGEND_HEIGHT, W, 3) float32 in [0, 1]
    """
    import cv2

    scale = float(scale) if scale else tolerances.COMPARE_HARDFAIL
    h, w = diff.shape[:2]
    ramp = heat_colors(np.tile(np.linspace(0.0, 1.0, max(w, 1), dtype=np.float32), (LEGEND_HEIGHT, 1)))
    strip = np.ascontiguousarray((ramp * 255 + 0.5).astype(np.uint8))
    for text, right in (("0", False), (f"{scale:.3g}", True)):
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_PLAIN, 1.0, 1)
        x = max(w - tw - 2, 0) if right else 2
        ink = (0, 0, 0) if right else (255, 255, 255)
        cv2.putText(strip, text, (x, LEGEND_HEIGHT - 4), cv2.FONT_HERSHEY_PLAIN, 1.0, ink, 1, cv2.LINE_8)
    return np.concatenate([np.asarray(diff, np.float32), strip.astype(np.float32) / 255.0], axis=0)

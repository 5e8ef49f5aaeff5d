"""Choose the example expressions of a capture session (paper sec. 14).

A capture folder holds the captured expressions of one subject, photos beside
points files (:func:`usdexpr.io.examples.find_examples`), the neutral among
them; or the tracked frames of a video, ``PREFIX.NNNN.png`` beside
``PREFIX.NNNN.json`` (what ``usdexpr track`` writes), a *frame sequence*.
:func:`select_capture` chooses the examples by subregion cover
(:func:`usdexpr.core.selection.select_examples`) of the captured expressions'
displacements from the neutral after removing the head motion (the 2D
similarity of the layout's stable points), plus those of optional points-only
expressions to cover that are not candidates (e.g. the subject's tracked
performance). It can also choose teeth examples among the open mouths
(:func:`teeth_picks`) and copy the split into folders ready for ``usdexpr
build`` and ``usdexpr eval`` (:func:`write_split`).

On a frame sequence, frames a person rules out (hands over the face) are
excluded by number (:func:`parse_frames`); a sequence without a frame named
``neutral`` takes the frame closest to its median shape
(:func:`usdexpr.core.mapping.auto_neutral_frame`). Neighbouring video frames
are near-copies of each other, so a held-out frame must be more than
``heldout_gap`` frames away from every chosen example; the frames kept as
training points (PCA, ``usdexpr build --training``) must in turn be more than
``heldout_gap`` away from every held-out frame. Only the expressions the
build can align to the neutral are candidates (:func:`alignable`): on a
video, the frames whose head is not turned far from the neutral's.
"""

import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import tolerances
from ..core.mapping import auto_neutral_frame
from ..core.selection import mouth_openings, select_examples
from ..core.standard import aligned_displacements, fit_standard, repair_folds, standard_shape
from ..errors import InputError
from ..io.examples import find_examples, read_layout_points
from ..io.images import image_size

__all__ = ["Selection", "FRAME_SEQUENCE_GAP", "frame_numbers", "parse_frames", "build_standard", "alignable",
           "select_capture",
           "teeth_picks", "spread_heldout", "write_split"]

#: Default ``heldout_gap`` of a frame sequence (frames); other captures have 0.
FRAME_SEQUENCE_GAP = 2

#: Rounds of choosing the examples again without those the build cannot align to the standard shape.
MAX_ALIGN_ROUNDS = 8

_NUMBERED = re.compile(r"^(.*?)(\d+)$")


@dataclass
class Selection:
    """The examples chosen from a capture.

    Attributes
    ----------
    names : list of str
        The capture's expressions that were considered (excluded frames left
        out), sorted.
    examples : list of int
        Indices into ``names`` of the chosen examples in pick order, the neutral first.
    teeth : list of int
        Indices into ``names`` of the chosen teeth examples.
    uncovered : list of float
        The share of the motion left outside the examples' hulls: with the
        neutral alone, then after each further pick.
    held : list of int
        Indices into ``names`` of the held-out ground truth.
    training : list of int
        Indices into ``names`` of the frames kept as points-only training
        expressions (empty unless some frames are neither chosen nor held out).
    neutral : str
        Name of the neutral (``names[examples[0]]``).
    frames : (len(names),) int64 or None
        The frame numbers of a frame sequence, else None.
    excluded : list of str
        Names of the capture's frames left out by ``exclude``.
    alignable : (len(names),) bool or None
        Which expressions the build can align to the standard shape of the
        neutral and the chosen teeth examples (:func:`alignable`); only those
        were candidates.
    openings : (len(names),) float64 or None
        With teeth examples: each expression's inner-mouth area over the face's.
    """

    names: list
    examples: list
    teeth: list
    uncovered: list
    held: list = None
    training: list = field(default_factory=list)
    neutral: str = None
    frames: np.ndarray = None
    excluded: list = field(default_factory=list)
    openings: np.ndarray = None
    alignable: np.ndarray = None

    def heldout(self):
        """Indices into ``names`` of the held-out ground truth (every unchosen one unless ``held`` says)."""
        if self.held is not None:
            return list(self.held)
        taken = set(self.examples) | set(self.teeth)
        return [i for i in range(len(self.names)) if i not in taken]


def frame_numbers(names):
    """The frame numbers of a frame sequence's names, or None when the names are not one.

    A frame sequence's names are one prefix followed by digits
    (``frame.0012``, ``shot_7``), the numbers distinct.

    Parameters
    ----------
    names : sequence of str

    Returns
    -------
    (N,) int64 or None
    """
    parts = [_NUMBERED.match(n) for n in names]
    if not names or any(m is None for m in parts) or len({m.group(1) for m in parts}) != 1:
        return None
    nums = np.array([int(m.group(2)) for m in parts], dtype=np.int64)
    return nums if len(set(nums.tolist())) == len(nums) else None


def parse_frames(spec, what="--exclude"):
    """Frame numbers from ``"64-231,300"`` (ranges inclusive) or ``"@FILE"`` (numbers or ranges, any separator).

    Parameters
    ----------
    spec : str or None
    what : str
        Named in the errors.

    Returns
    -------
    set of int
    """
    if spec is None or spec == "":
        return set()
    text = str(spec)
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            text = path.read_text()
        except OSError as exc:
            raise InputError(f"{what} {spec}: cannot read {path} ({exc.strerror or exc}); valid: @FILE of frame "
                             "numbers") from None
        text = re.sub(r"#.*", "", text)
    out = set()
    for tok in re.split(r"[,\s]+", text.strip()):
        if not tok:
            continue
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", tok)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise InputError(f"{what} {spec}: {tok!r} is not a frame number or range; valid: e.g. 64-231,300 "
                             "or @FILE")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        out.update(range(a, b + 1))
    return out


def spread_heldout(candidates, count):
    """``count`` of the sorted ``candidates`` spread evenly over them (all when ``count`` is None).

    Parameters
    ----------
    candidates : sequence of int
    count : int or None

    Returns
    -------
    list of int
        A subset of ``candidates`` in their order.
    """
    cand = list(candidates)
    if count is None or count >= len(cand):
        return cand
    if count <= 0:
        return []
    pos = np.unique(np.rint(np.linspace(0, len(cand) - 1, count)).astype(np.int64))
    return [cand[i] for i in pos]


def build_standard(layout, neutral, teeth_points=(), size=None):
    """The standard shape ``usdexpr build`` makes of a neutral and teeth examples, ``(n, 2) float64``.

    The neutral with the widest teeth example's mouth
    (:func:`usdexpr.core.standard.standard_shape`), fitted into the frame
    when ``size`` is known (:func:`~usdexpr.core.standard.fit_standard`) and
    relaxed where it folds against the layout's reference
    (:func:`~usdexpr.core.standard.repair_folds`), as the build does.
    """
    std, _ = standard_shape(layout, np.asarray(neutral, dtype=np.float64), list(teeth_points))
    if size is not None:
        std = fit_standard(layout, std, size)
    if layout.reference is not None:
        std = repair_folds(layout, std, layout.reference).points
    return std


def alignable(layout, points, standard=None):
    """Which expressions ``usdexpr build`` can align to ``standard``.

    The build relaxes the triangles an example folds against the standard
    shape and refuses it when that fails or moves a point too far
    (:func:`usdexpr.core.standard.repair_folds`): a head turned well away
    from the neutral's pose, whose far cheek the silhouette hides. With
    ``standard`` None each expression is checked as a neutral, against the
    layout's reference.

    Parameters
    ----------
    layout : Layout
    points : sequence of (n, 2) float64
    standard : (n, 2) float64 or None
        :func:`build_standard`'s shape.

    Returns
    -------
    (N,) bool
    """
    ref = standard if standard is not None else layout.reference
    if ref is None:
        return np.ones(len(points), bool)
    return np.array([repair_folds(layout, p, ref).usable for p in points])


def _far(nums, idx, ref, gap):
    """Which of ``idx`` lie more than ``gap`` frames from every frame of ``ref`` (numbers ``nums``)."""
    if not len(ref) or gap <= 0:
        return [i for i in idx if i not in set(ref)]
    r = nums[np.asarray(list(ref), dtype=np.int64)]
    return [i for i in idx if np.abs(r - nums[i]).min() > gap]


def select_capture(capture, layout, count=15, neutral=None, teeth=0, cover=None, out=None, exclude=None,
                   heldout_gap=None, heldout=None):
    """Choose ``count`` examples (and ``teeth`` teeth examples) of a capture folder.

    Parameters
    ----------
    capture : str or Path
        Folder of captured photos and their points files.
    layout : Layout
    count : int
        Examples to choose, the neutral included.
    neutral : str or None
        Name of the neutral expression; None: ``neutral``, or in a frame
        sequence without one the frame closest to the median shape.
    teeth : int
        Teeth examples to choose among the open mouths.
    cover : str or Path or None
        Folder of points files of more expressions to cover (not candidates).
    out : str or Path or None
        Write the split there (:func:`write_split`); it must not exist.
    exclude : set of int or None
        Frame numbers of a frame sequence to leave out (neither chosen,
        covered, held out nor trained on).
    heldout_gap : int or None
        A held-out frame is more than this many frames from every chosen
        example, a training frame more than this from every held-out one
        (default :data:`FRAME_SEQUENCE_GAP` for a frame sequence, else 0).
    heldout : int or None
        How many held-out frames, spread evenly over the eligible ones (the
        rest far enough from them become training frames); None: all eligible.

    Returns
    -------
    Selection
    """
    capture = Path(capture)
    items = find_examples(capture, images=out is not None)
    all_names = [n for n, _, _ in items]
    nums = frame_numbers(all_names)
    exclude = set(exclude or ())
    excluded = []
    if exclude:
        if nums is None:
            raise InputError(f"--exclude: {capture} is not a frame sequence (names such as frame.0012); "
                             "valid only for the tracked frames of a video")
        keep = [i for i, k in enumerate(nums) if int(k) not in exclude]
        excluded = [all_names[i] for i, k in enumerate(nums) if int(k) in exclude]
        if not keep:
            raise InputError(f"--exclude: leaves none of the {len(items)} frames of {capture}")
        items = [items[i] for i in keep]
        nums = nums[keep]
    names = [n for n, _, _ in items]
    if heldout_gap is None:
        heldout_gap = FRAME_SEQUENCE_GAP if nums is not None else 0
    if heldout_gap < 0:
        raise InputError(f"--heldout-gap {heldout_gap}: must be >= 0")
    if heldout_gap and nums is None:
        raise InputError(f"--heldout-gap {heldout_gap}: {capture} is not a frame sequence (names such as "
                         "frame.0012); valid: 0")
    if heldout is not None and heldout < 0:
        raise InputError(f"--heldout {heldout}: must be >= 0")
    if not 2 <= count <= len(names):
        raise InputError(f"--count {count}: {capture} has {len(names)} expressions"
                         f"{' left after --exclude' if exclude else ''}; valid: 2..{len(names)}")
    if out is not None and Path(out).exists():
        raise InputError(f"--out {out}: already exists; give a new folder")
    points = [read_layout_points(p, layout) for _, p, _ in items]
    if neutral is None and "neutral" in names:
        neutral = "neutral"
    if neutral is None:
        if nums is None:
            raise InputError(f"{capture}: no neutral expression 'neutral' (names: {', '.join(names[:8])}"
                             f"{', ...' if len(names) > 8 else ''}); pass --neutral NAME")
        k0 = auto_neutral_frame(np.array(points), np.asarray(layout.stable, dtype=np.int64),
                                candidates=alignable(layout, points))
    elif neutral not in names:
        raise InputError(f"{capture}: no neutral expression {neutral!r}"
                         f"{' (it is excluded)' if neutral in excluded else ''} (names: {', '.join(names[:8])}"
                         f"{', ...' if len(names) > 8 else ''}); pass --neutral NAME")
    else:
        k0 = names.index(neutral)
    disp = aligned_displacements(layout, points[k0], points)
    if cover is not None:
        more = [read_layout_points(p, layout) for _, p, _ in find_examples(Path(cover), images=False)]
        if not more:
            raise InputError(f"--cover {cover}: no points files (NAME.json|pts|csv|npy)")
        disp = np.concatenate([disp, aligned_displacements(layout, points[k0], more)])
    size = next((tuple(image_size(img)) for _, _, img in items if img is not None), None)
    regions = [r.points for r in layout.regions if not r.teeth]
    # candidates: the expressions the build can align to the standard, which depends on the teeth examples
    # chosen: first checked against the neutral's standard, then the choice is repeated without the chosen
    # ones that the standard of the choice cannot align, until all align
    std = build_standard(layout, points[k0], (), size)
    ok = alignable(layout, points, std)
    ok[k0] = True
    for _ in range(MAX_ALIGN_ROUNDS):
        if int(ok.sum()) < count:
            raise InputError(f"--count {count}: only {int(ok.sum())} of the {len(names)} expressions of {capture} "
                             f"can be aligned to the neutral {names[k0]}'s standard shape (the others fold too "
                             f"far: a head turned away); valid: 2..{int(ok.sum())}, or another --neutral")
        picks, left = select_examples(disp, regions, count, start=k0, candidates=np.flatnonzero(ok),
                                      with_uncovered=True)
        chosen_teeth, openings = [], None
        if teeth:
            chosen_teeth, openings = teeth_picks(layout, points, disp, picks, teeth, capture, with_openings=True,
                                                 allowed=ok)
        std = build_standard(layout, points[k0], [points[i] for i in chosen_teeth], size)
        bad = [i for i in picks + chosen_teeth if i != k0 and not repair_folds(layout, points[i], std).usable]
        if not bad:
            break
        ok[bad] = False
    else:
        raise InputError(f"{capture}: no choice of examples found that the build can align to the neutral "
                         f"{names[k0]} in {MAX_ALIGN_ROUNDS} rounds (e.g. {names[bad[0]]} folds); choose another "
                         "--neutral or --exclude the turned frames")
    taken = picks + chosen_teeth
    rest = [i for i in range(len(names)) if i not in set(taken)]
    if nums is None:
        held, training = rest, []
    else:
        eligible = _far(nums, rest, taken, heldout_gap)
        held = spread_heldout(eligible, heldout)
        training = _far(nums, [i for i in rest if i not in set(held)], held, heldout_gap)
    if heldout is not None and len(held) < heldout:
        raise InputError(f"--heldout {heldout}: only {len(held)} frames of {capture} are more than {heldout_gap} "
                         f"frames from every example; valid: --heldout 0..{len(held)} (or a smaller --heldout-gap)")
    sel = Selection(names=names, examples=picks, teeth=chosen_teeth, uncovered=left, held=held, training=training,
                    neutral=names[k0], frames=nums, excluded=excluded, openings=openings,
                    alignable=ok)
    if out is not None:
        write_split(Path(out), items, picks, chosen_teeth, held=held, training=training)
    return sel


def teeth_picks(layout, points, disp, picks, count, capture, with_openings=False, allowed=None):
    """Indices of ``count`` teeth examples: open mouths covering the teeth region with ``picks``.

    The opening of a mouth is the area of the teeth region's polygon over the
    face outline's (:func:`usdexpr.core.selection.mouth_openings`): in ict134
    the teeth and the inner lip, in ibug68 and mediapipe478 (no teeth points)
    the inner lip alone. Candidates open more than
    ``tolerances.OPEN_MOUTH_AREA_FRACTION``.

    Parameters
    ----------
    layout : Layout
    points : list of (n, 2) float64
        The capture's expressions.
    disp : (N, n, 2) float64
        Their displacements (and those of the expressions to cover) from the
        neutral, head motion removed.
    picks : list of int
        The chosen face examples.
    count : int
    capture : str or Path
        Named in the errors.
    with_openings : bool
        Also return every expression's opening.
    allowed : (len(points),) bool or None
        The expressions that may be chosen (default: all).

    Returns
    -------
    list of int
    (len(points),) float64
        With ``with_openings``.
    """
    teeth = [r for r in layout.regions if r.teeth]
    if not teeth:
        raise InputError(f"--teeth {count}: layout {layout.name!r} has no teeth region")
    if count < 0:
        raise InputError(f"--teeth {count}: must be >= 0")
    opening = mouth_openings(layout, points, teeth[0])
    chosen = set(picks)
    cand = [i for i in np.flatnonzero(opening > tolerances.OPEN_MOUTH_AREA_FRACTION)
            if i not in chosen and (allowed is None or allowed[i])]
    if len(cand) < count:
        raise InputError(f"--teeth {count}: {capture} has {len(cand)} open-mouth expressions besides the chosen "
                         f"examples that the build can align (opening over {100 * tolerances.OPEN_MOUTH_AREA_FRACTION:g}% of the face); "
                         f"valid: --teeth 0..{len(cand)}")
    regions = [r.points for r in teeth]
    got = [int(i) for i in select_examples(disp, regions, len(picks) + count, picks, candidates=cand)[len(picks):]]
    return (got, opening) if with_openings else got


def write_split(out, items, picks, teeth=(), held=None, training=()):
    """Copy the chosen expressions to out/examples (out/teeth), the held-out to out/heldout; all or nothing.

    The neutral (``picks[0]``) is copied as ``neutral.*`` when no item is
    named ``neutral``, so that ``usdexpr build out/examples`` finds it.
    Training frames are copied to out/training, points only.

    Parameters
    ----------
    out : Path
        Folder to create.
    items : list of (name, points_path, image_path)
        The capture (:func:`usdexpr.io.examples.find_examples`).
    picks, teeth : sequence of int
        Indices into ``items`` of the examples and the teeth examples.
    held : sequence of int or None
        Indices of the held-out expressions (None: all the others).
    training : sequence of int
        Indices of the points-only training expressions.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    rename = not any(n == "neutral" for n, _, _ in items)
    try:
        chosen, teeth = set(picks), set(teeth)
        held = None if held is None else set(held)
        training = set(training)
        for i, (_, pts, img) in enumerate(items):
            if i in chosen:
                dst = "examples"
            elif i in teeth:
                dst = "teeth"
            elif held is None or i in held:
                dst = "heldout"
            elif i in training:
                dst = "training"
            else:
                continue
            dst = tmp / dst
            dst.mkdir(exist_ok=True)
            for f in ((pts,) if dst.name == "training" else (pts, img)):
                name = Path(f).name
                if rename and i == picks[0]:
                    name = "neutral" + Path(f).suffix
                shutil.copy2(f, dst / name)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

"""Choose the example expressions of a capture session (paper sec. 14).

A capture folder holds the captured expressions of one subject, photos beside
points files (:func:`usdexpr.io.examples.find_examples`), the neutral among
them. :func:`select_capture` chooses the examples by subregion cover
(:func:`usdexpr.core.selection.select_examples`) of the captured expressions'
displacements from the neutral after removing the head motion (the 2D
similarity of the layout's stable points), plus those of optional points-only
expressions to cover that are not candidates (e.g. the subject's tracked
performance). It can also choose teeth examples among the open mouths
(:func:`teeth_picks`) and copy the split into folders ready for ``usdexpr
build`` and ``usdexpr eval`` (:func:`write_split`).
"""

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import tolerances
from ..core.selection import mouth_openings, select_examples
from ..core.standard import aligned_displacements
from ..errors import InputError
from ..io.examples import find_examples, read_layout_points

__all__ = ["Selection", "select_capture", "teeth_picks", "write_split"]


@dataclass
class Selection:
    """The examples chosen from a capture.

    Attributes
    ----------
    names : list of str
        The capture's expressions, sorted.
    examples : list of int
        Indices into ``names`` of the chosen examples in pick order, the neutral first.
    teeth : list of int
        Indices into ``names`` of the chosen teeth examples.
    uncovered : list of float
        The share of the motion left outside the examples' hulls: with the
        neutral alone, then after each further pick.
    """

    names: list
    examples: list
    teeth: list
    uncovered: list

    def heldout(self):
        """Indices into ``names`` of the expressions not chosen (held-out ground truth)."""
        taken = set(self.examples) | set(self.teeth)
        return [i for i in range(len(self.names)) if i not in taken]


def select_capture(capture, layout, count=15, neutral="neutral", teeth=0, cover=None, out=None):
    """Choose ``count`` examples (and ``teeth`` teeth examples) of a capture folder.

    Parameters
    ----------
    capture : str or Path
        Folder of captured photos and their points files.
    layout : Layout
    count : int
        Examples to choose, the neutral included.
    neutral : str
        Name of the neutral expression.
    teeth : int
        Teeth examples to choose among the open mouths.
    cover : str or Path or None
        Folder of points files of more expressions to cover (not candidates).
    out : str or Path or None
        Write the split there (:func:`write_split`); it must not exist.

    Returns
    -------
    Selection
    """
    capture = Path(capture)
    items = find_examples(capture, images=out is not None)
    names = [n for n, _, _ in items]
    if neutral not in names:
        raise InputError(f"{capture}: no neutral expression {neutral!r} (names: {', '.join(names[:8])}"
                         f"{', ...' if len(names) > 8 else ''}); pass --neutral NAME")
    if not 2 <= count <= len(names):
        raise InputError(f"--count {count}: {capture} has {len(names)} expressions; valid: 2..{len(names)}")
    if out is not None and Path(out).exists():
        raise InputError(f"--out {out}: already exists; give a new folder")
    points = [read_layout_points(p, layout) for _, p, _ in items]
    k0 = names.index(neutral)
    disp = aligned_displacements(layout, points[k0], points)
    if cover is not None:
        more = [read_layout_points(p, layout) for _, p, _ in find_examples(Path(cover), images=False)]
        if not more:
            raise InputError(f"--cover {cover}: no points files (NAME.json|pts|csv|npy)")
        disp = np.concatenate([disp, aligned_displacements(layout, points[k0], more)])
    regions = [r.points for r in layout.regions if not r.teeth]
    picks, left = select_examples(disp, regions, count, start=k0, candidates=np.arange(len(names)),
                                  with_uncovered=True)
    chosen_teeth = teeth_picks(layout, points, disp, picks, teeth, capture) if teeth else []
    if out is not None:
        write_split(Path(out), items, picks, chosen_teeth)
    return Selection(names=names, examples=picks, teeth=chosen_teeth, uncovered=left)


def teeth_picks(layout, points, disp, picks, count, capture):
    """Indices of ``count`` teeth examples: open mouths covering the teeth region with ``picks``.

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

    Returns
    -------
    list of int
    """
    teeth = [r for r in layout.regions if r.teeth]
    if not teeth:
        raise InputError(f"--teeth {count}: layout {layout.name!r} has no teeth region")
    if count < 0:
        raise InputError(f"--teeth {count}: must be >= 0")
    opening = mouth_openings(layout, points, teeth[0])
    chosen = set(picks)
    cand = [i for i in np.flatnonzero(opening > tolerances.OPEN_MOUTH_AREA_FRACTION) if i not in chosen]
    if len(cand) < count:
        raise InputError(f"--teeth {count}: {capture} has {len(cand)} open-mouth expressions besides the chosen "
                         f"examples (opening over {100 * tolerances.OPEN_MOUTH_AREA_FRACTION:g}% of the face); "
                         f"valid: --teeth 0..{len(cand)}")
    regions = [r.points for r in teeth]
    return select_examples(disp, regions, len(picks) + count, picks, candidates=cand)[len(picks):]


def write_split(out, items, picks, teeth=()):
    """Copy the chosen expressions to out/examples (out/teeth), the others to out/heldout; all or nothing.

    Parameters
    ----------
    out : Path
        Folder to create.
    items : list of (name, points_path, image_path)
        The capture (:func:`usdexpr.io.examples.find_examples`).
    picks, teeth : sequence of int
        Indices into ``items`` of the examples and the teeth examples.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        chosen, teeth = set(picks), set(teeth)
        for i, (_, pts, img) in enumerate(items):
            dst = tmp / ("examples" if i in chosen else "teeth" if i in teeth else "heldout")
            dst.mkdir(exist_ok=True)
            for f in (pts, img):
                shutil.copy2(f, dst / Path(f).name)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

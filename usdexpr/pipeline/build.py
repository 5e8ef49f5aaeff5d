"""Build a subject from raw examples: the offline part of paper Fig. 1.

:func:`build_subject`:

1. reads and checks every example (:mod:`usdexpr.io.examples`: point count,
   NaN, points inside the image give or take
   ``tolerances.POINTS_OFF_IMAGE_FRACTION`` for a face cropped by the frame,
   one image size for all);
2. defines the standard shape (sec. 5.2, :mod:`usdexpr.core.standard`): the
   neutral geometry, with the mouth taken from the teeth standard (the teeth
   example with the widest mouth opening, mapped onto the neutral by the 2D
   similarity of the stable points). Per point the weight of the teeth
   standard ramps linearly from 0 at the eyes' height to 1 at the mouth's,
   so the upper face is exactly the neutral and the mouth exactly the teeth
   standard; where the face outline would leave the frame (an open jaw's
   chin below the photo), the whole shape is moved, and if need be shrunk,
   into it (:func:`~usdexpr.core.standard.fit_standard`). Triangles of the
   standard that fold against the layout's reference shape (a real neutral's
   head turned a few degrees presses the points behind the cheek's silhouette
   over it) are relaxed (:func:`~usdexpr.core.standard.repair_folds`), with a
   warning;
3. aligns every example photo to the standard shape with the layout's
   piecewise-affine warp (pixels beyond the margin keep the photo's own
   pixels); an example whose triangles fold (a turned head's silhouette, a
   blink) is aligned through its relaxed points, with a warning naming it
   and the triangles; only folds that a small move cannot relax (points that
   cross each other) refuse the example; for a layout with
   layered regions (ict134: the teeth and the eyeballs) it also samples each
   example's layers through their anchor maps onto the standard frame, with
   visibility (:func:`usdexpr.core.layers.layer_texture`);
4. rasterises the subregion mask and the boundary weight map on the standard;
5. fits the PCA bases of the 21 feature sets from the training points plus
   the examples' points, as displacements from the neutral after removing
   each shape's 2D similarity to it (sec. 12), like the runtime does, and one
   PCA of all points' displacements with its variances and every
   expression's coefficients (the shape prior of ``usdexpr infer --inference
   prior``, beyond the paper).

:func:`usdexpr.io.subject.write_subject` writes the result as a USD asset.
:func:`build` returns the subject with the build's warnings
(:class:`BuildResult`); :func:`build_subject` the subject alone.
"""

from dataclasses import dataclass, field

import numpy as np

from ..core import regions
from ..core.layers import layer_texture
from ..core.model import Example, Layout, Subject
from ..core.pca import fit_bases, prior_basis
from ..core.standard import (align_examples, aligned_displacements, fit_standard, repair_folds, standard_shape,
                             triangle_text)
from ..errors import GeometryError, InputError
from ..io.examples import read_example_set, read_meshes, read_training_points
from ..io.layouts import load_layout

__all__ = ["BuildResult", "build", "build_subject"]


@dataclass
class BuildResult:
    """What :func:`build` made.

    Attributes
    ----------
    subject : Subject
    warnings : list of str
        One line per repaired input (an example or the standard shape whose
        folded triangles were relaxed), naming the file and the triangles.
    """

    subject: Subject
    warnings: list = field(default_factory=list)


def build_subject(examples_dir, layout, teeth_dir=None, training_dir=None, neutral="neutral", size=None,
                  meshes_dir=None):
    """The :class:`Subject` of :func:`build` (its warnings dropped); same parameters."""
    return build(examples_dir, layout, teeth_dir, training_dir, neutral, size, meshes_dir).subject


def build(examples_dir, layout, teeth_dir=None, training_dir=None, neutral="neutral", size=None, meshes_dir=None):
    """Build a :class:`Subject` from the raw input format (see the module docstring).

    Parameters
    ----------
    examples_dir : str or Path
    layout : Layout or str
        A layout or its name/path.
    teeth_dir, training_dir, meshes_dir : str or Path or None
    neutral : str
        Name of the neutral example in ``examples_dir``.
    size : (int, int) or None
        Resample the examples to (width, height), points scaled alike.

    Returns
    -------
    BuildResult
    """
    if not isinstance(layout, Layout):
        layout = load_layout(layout)
    face, size_ref = read_example_set(examples_dir, layout, "face", size)
    names = [it["name"] for it in face]
    if neutral not in names:
        raise InputError(f"{examples_dir}: no neutral example {neutral!r}; valid (--neutral): {', '.join(names)}")
    if len(face) < 2:
        raise InputError(f"{examples_dir}: needs at least two examples (the neutral and one expression)")
    teeth = read_example_set(teeth_dir, layout, "teeth", size, size_ref)[0] if teeth_dir else []
    clash = sorted(set(names) & {it["name"] for it in teeth})
    if clash:
        raise InputError(f"{teeth_dir}: teeth example {clash[0]!r} has the name of a face example; "
                         "names must be unique")
    size = tuple(size) if size is not None else tuple(size_ref[0])
    neutral_item = face[names.index(neutral)]
    std, _ = standard_shape(layout, neutral_item["points"], [t["points"] for t in teeth])
    std = fit_standard(layout, std, size)
    warnings = []
    if layout.reference is not None:
        fix = repair_folds(layout, std, layout.reference)
        if not fix.usable:
            t = layout.triangles[fix.folded[0]]
            raise GeometryError(f"{neutral_item['points_path']}: the standard shape (neutral with the teeth standard's "
                                f"mouth) folds {len(fix.folded)} triangles of layout {layout.name} (first: points "
                                f"{triangle_text(layout, t)}) and relaxing them would move a point by {fix.moved:.1f} px; the "
                                f"points are not in layout {layout.name}'s order, or the neutral is not a face "
                                "seen from the front: check --layout, or choose another --neutral")
        if len(fix.folded):
            warnings.append(fix.describe(layout, f"{neutral_item['points_path']}: the standard shape"))
            std = fix.points
    items = face + teeth
    textures, more = align_examples(layout, std, [it["image"] for it in items], [it["points"] for it in items], size,
                                    labels=[str(it["points_path"]) for it in items])
    warnings += more
    mask = regions.rasterize_mask(std, layout, size)
    r, a, b = regions.boundary_weights(mask, layout)
    shapes = [it["points"] for it in items]
    if training_dir:
        for pts in read_training_points(training_dir, layout):
            if tuple(size) != tuple(size_ref[0]):
                pts = pts * (np.array(size, float) / np.array(size_ref[0], float))
            shapes.append(pts)
    tn = neutral_item["points"]
    disp = aligned_displacements(layout, tn, shapes)
    bases = fit_bases(layout, disp)
    prior = prior_basis(disp)
    meshes = camera = None
    if meshes_dir:
        meshes = read_meshes(meshes_dir, layout, [it["name"] for it in items])
        camera = meshes["camera"]
    examples = []
    for it, tex in zip(items, textures):
        p3 = None if meshes is None else meshes["points"][it["name"]][layout.vertex_ids].astype(np.float64)
        lt = layer_texture(layout, std, it["image"], it["points"], size) if layout.layered_regions() else None
        examples.append(Example(name=it["name"], role=it["role"], points=it["points"], texture=tex, points3d=p3,
                                layer_texture=lt))
    bits = max(it["bits"] for it in items)
    subject = Subject(layout=layout, size=size, standard=std, neutral=neutral, neutral_image=neutral_item["image"],
                      examples=examples, mask=mask, blend_weight=r, blend_a=a, blend_b=b, bases=bases,
                      training_neutral=tn.copy(), meshes=meshes, camera=camera, source_bits=bits, prior=prior)
    return BuildResult(subject=subject, warnings=warnings)

"""Geometry-driven expression synthesis (paper sec. 6-8) and its two baselines.

:class:`Synthesizer` does, once per subject, everything that depends only on
the subject:

- the examples' points, similarity-normalised to the standard shape on the
  layout's ``stable`` points (so head position, size and roll never decide
  weights), and one :class:`~usdexpr.core.qp.RegionSolver` for the face
  regions over the face examples and one for the teeth region over the teeth
  examples (sec. 8);
- the face pixels of the standard image, sorted so that every region's
  unblended pixels, and every blended pair of regions' pixels, are one
  contiguous slice;
- the example textures restricted to those pixels, ``(m, P, 3) float32``;
- the standard image outside the face (the neutral's aligned texture, the
  neutral photo beyond the triangulation) and the warp source geometry.

Per frame (:meth:`Synthesizer.synthesize`):

1. remove the 2D similarity between the input and the standard shape (eq. 8-9);
2. per region, the exact convex weights of eq. 2 with a locality term (the
   teeth region over the teeth examples, and by default the face examples
   too: see ``teeth_from``; ``locality``), on the region's points aligned
   onto the standard's by their own similarity (:mod:`usdexpr.core.qp`,
   region alignment; the global baseline aligns all its points likewise);
3. composite each region's slice with its weights (eq. 6), skipping weights
   below ``tolerances.NEGLIGIBLE_WEIGHT`` (the kept ones renormalised);
4. blended slices: ``r I^a + (1 - r) I^b`` (eq. 7);
5. warp the standard-shape image to the input geometry and paste it onto the
   neutral photo outside the triangulation; the pixels that show a layered
   region's opening (the teeth: :mod:`usdexpr.core.layers`)
   come instead from that layer's composite (``sum w_i v_i T_i / sum w_i v_i``
   over the examples whose own opening shows the pixel), through the layer's
   rigid anchor maps, computed only where the warp samples it; where an
   opening's contour crosses a pixel, the pixel mixes layer and skin by the
   opening's share of its 4 x 4 samples (``antialias``);
6. beyond the triangulation, the neutral photo follows the face: each pixel
   within ``surround`` face widths of the warped face samples the neutral
   photo displaced by the warp's displacement at the nearest warped pixel,
   faded smoothly to none at that distance, so the hair, ears, neck and
   collar move with the head instead of being cut off at the margin.

Baselines: ``method="global"`` (one convex combination over all points, the
same weights at every face pixel: Pighin-style, no subregions, no teeth
examples) and ``method="warp_only"`` (the neutral photo warped to the input:
traditional expression mapping).
"""

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .. import tolerances
from ..errors import GeometryError, InputError, SolverError
from .layers import (PIECES, apply_affine, layer_domains, layer_map, layer_pieces, layer_triangles, paint_order,
                     piece_anchors, pixel_centres)
from .qp import RegionSolver, kept_weights
from .similarity import apply_similarity, similarity
from .distance import nearest_features, squared_distances
from .warp import Warp, gather_rows, raster_ids, remap_footprint, sample_remap, scatter_rows

__all__ = ["Synthesizer", "SynthesisResult", "METHODS", "INTERPOLATIONS", "TEETH_FROM"]

#: The synthesis methods :meth:`Synthesizer.synthesize` knows.
METHODS = ("usdexpr", "global", "warp_only")

#: How :class:`Synthesizer` can sample in its warp to the target (``interpolation``).
INTERPOLATIONS = ("cubic", "linear")

#: Which examples the teeth region is composited from: every example, or the teeth examples only.
TEETH_FROM = ("all", "teeth")


_WORKERS = {}
# a forked child has none of the parent's threads: it makes its own pools on first use
os.register_at_fork(after_in_child=_WORKERS.clear)


def _worker(name):
    """The process-wide one-worker thread pool ``name`` (``'composite'``, ``'surround'``), made on first use.

    A frame's composite and its surround run on two of them, beside the caller's thread and the remap's.
    """
    if name not in _WORKERS:
        # imported here: a synthesizer with threads=1 needs no pool (nor concurrent.futures and logging)
        from concurrent.futures import ThreadPoolExecutor

        _WORKERS[name] = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"usdexpr-{name}")
    return _WORKERS[name]


def _distinct(values):
    """The distinct values of a 1-D array, sorted: ``np.unique(values)`` without its first call's import
    of ``numpy.ma`` (milliseconds of a one-frame process)."""
    s = np.sort(np.asarray(values).reshape(-1))
    return s[np.concatenate(([True], s[1:] != s[:-1]))] if len(s) else s


class _Done:
    """A job :class:`_Inline` ran: :meth:`result` gives its value or raises its exception, as a finished
    ``concurrent.futures.Future`` does."""

    __slots__ = ("_value", "_error")

    def __init__(self, value, error):
        self._value, self._error = value, error

    def result(self):
        if self._error is not None:
            raise self._error
        return self._value


class _Inline:
    """An executor that runs each job at once, on the calling thread (``Synthesizer(threads=1)``)."""

    @staticmethod
    def submit(fn, *args, **kwargs):
        try:
            return _Done(fn(*args, **kwargs), None)
        except BaseException as exc:           # handed to whoever asks for the result, as a pool would
            return _Done(None, exc)


_INLINE = _Inline()


@dataclass
class SynthesisResult:
    """One synthesized frame.

    Attributes
    ----------
    image : (H, W, 3) float32
        At the subject's size, in the input points' pixel coordinates.
    weights : dict str -> (m,) float64
        Per region name, the convex weights over ``example_names`` (zeros for
        the examples of the other role). For ``global`` every region has the
        one global weight vector; for ``warp_only`` the neutral's one-hot.
    example_names : list of str
        The subject's examples, in ``subject.examples`` order.
    similarity : (a, b, tx, ty)
        Input -> standard-frame similarity removed before the weights.
    covered : (H, W) bool
        Pixels inside the input geometry's triangulation (synthesized).
    timings : dict str -> float
        Seconds (wall): ``weights``, ``composite``, ``blend``, ``layers``, ``warp``, ``total``. The
        composite and blend run on a worker thread during the warp (which includes any wait for
        them), so the stages add up to more than ``total``.
    standard_image : (H, W, 3) float32 or None
        The composite in the standard shape, before the warp (when requested).
    labels : (H, W) int16 or None
        Region id of each output pixel (the mask carried by the warp, nearest
        pixel; 0 outside), when requested.
    """

    image: np.ndarray
    weights: dict
    example_names: list
    similarity: tuple
    covered: np.ndarray
    timings: dict = field(default_factory=dict)
    standard_image: np.ndarray = None
    labels: np.ndarray = None


class Synthesizer:
    """Per-subject precomputation and per-frame synthesis.

    Parameters
    ----------
    subject : Subject
        With textures loaded (``Example.texture`` aligned to ``subject.standard``).
    teeth_from : {'all', 'teeth'}
        The examples the teeth region (mouth interior) is composited from:
        ``'teeth'`` only the teeth examples, as in the paper's sec. 8 (whose
        face examples have closed mouths); ``'all'`` (default) the teeth
        examples and the face examples, since face examples with an open
        mouth carry mouth-interior texture too. Closed-mouth examples cannot
        spoil it: their weight is only large when the target mouth is closed,
        and then the mouth interior is hidden behind the lips.
    locality : float
        lambda of the convex weights' locality term (:mod:`usdexpr.core.qp`),
        for every region and the ``global`` baseline alike; 0 is the paper's
        eq. 2. Default ``tolerances.QP_LOCALITY``.
    antialias : bool
        Mix layer and skin where an opening's contour (lid line, inner lip)
        crosses a pixel, by the opening's share of the pixel's
        ``tolerances.EDGE_SUPERSAMPLE`` squared samples, as a camera or a
        multisampling renderer does (default). False draws every pixel from
        the one triangle its centre falls in, the contours stepping pixel by
        pixel. Every method alike.
    interpolation : {'cubic', 'linear'}
        How the warp to the target geometry samples the standard image and
        the layers, with OpenCV's remap (:func:`~usdexpr.core.warp.sample_remap`):
        bicubic (default) or bilinear. Every resampling blurs what falls
        between pixel centres, and the warp is the second one each output
        pixel goes through (the build aligns the examples with Keys' cubic);
        bicubic blurs less for a few milliseconds more per frame
        (``tools/bench_synthesis.py`` times both). Every method alike.
    surround : float
        How far beyond the warped face (the margin) the neutral photo is
        displaced with it, as a fraction of the face outline's width: the
        displacement of the nearest warped pixel, faded by a smoothstep to 0
        at that distance. 0 pastes the warped face onto the neutral photo as
        it lies. Default ``tolerances.SURROUND_FADE``. Every method alike.
    prepared : dict or None
        The per-subject arrays :meth:`prepared` returned for this subject (e.g. from the
        subject cache); None makes them.
    threads : int or None
        None: a frame's composite and surround run on worker threads beside the warp, and the
        remap in ``cv2.getNumThreads()`` row bands. 1: all of a frame's work on the calling
        thread, for callers that run frames on threads of their own (``usdexpr map``), where
        the hand-offs cost more CPU than they save. The pixels are the same either way.

    Examples
    --------
    >>> syn = Synthesizer(subject)                         # doctest: +SKIP
    >>> res = syn.synthesize(points)                        # doctest: +SKIP
    >>> res.image.shape, sorted(res.weights)[:2]            # doctest: +SKIP
    """

    def __init__(self, subject, teeth_from="all", locality=tolerances.QP_LOCALITY, antialias=True,
                 interpolation="cubic", surround=tolerances.SURROUND_FADE, prepared=None, threads=None):
        if threads not in (None, 1):
            raise InputError(f"threads={threads!r}; valid: None (worker threads) or 1 (the calling thread)")
        self.threads = threads
        self.subject = subject
        lay = subject.layout
        self.layout = lay
        self.width, self.height = int(subject.size[0]), int(subject.size[1])
        w, h = self.width, self.height
        self.example_names = [e.name for e in subject.examples]
        face = [i for i, e in enumerate(subject.examples) if e.role == "face"]
        teeth = [i for i, e in enumerate(subject.examples) if e.role == "teeth"]
        if not face:
            raise InputError("subject has no face examples; synthesis needs at least one")
        for e in subject.examples:
            if e.texture is None:
                raise InputError(f"example {e.name!r} has no texture loaded; read the subject with its textures")
            if e.texture.shape[:2] != (h, w):
                raise InputError(f"example {e.name!r} texture is {e.texture.shape[1]}x{e.texture.shape[0]}, "
                                 f"the subject is {w}x{h}")
        self.face_idx = np.array(face, dtype=np.int64)
        self.teeth_idx = np.array(teeth, dtype=np.int64)
        self.m = len(subject.examples)
        self.stable = np.asarray(lay.stable, dtype=np.int64)
        self.standard = np.asarray(subject.standard, dtype=np.float64)
        self.std_m = lay.with_margin(self.standard)
        self.triangles = paint_order(lay)
        neutral = subject.example(subject.neutral)
        self.neutral_points = np.asarray(neutral.points, dtype=np.float64)
        self.neutral_m = lay.with_margin(self.neutral_points)
        self.neutral_index = self.example_names.index(subject.neutral)

        # examples' points in the standard frame (sec. 12: similarity on the stable points)
        norm = np.stack([self.normalise(np.asarray(e.points, dtype=np.float64))[0] for e in subject.examples])
        self.normalised_examples = norm
        self.regions = list(lay.regions)
        self.face_regions = [k for k, r in enumerate(self.regions) if not r.teeth]
        self.teeth_regions = [k for k, r in enumerate(self.regions) if r.teeth]
        if teeth_from not in TEETH_FROM:
            raise InputError(f"teeth_from must be 'all' or 'teeth', got {teeth_from!r}")
        self.teeth_from = teeth_from
        # the example ids the teeth region's weights range over, (k,) int64
        if teeth_from == "all" or not len(self.teeth_idx):
            self.teeth_examples = np.concatenate([self.face_idx, self.teeth_idx])
        else:
            self.teeth_examples = self.teeth_idx
        # every convex projection aligns the points it solves over onto the standard's (core.qp, region alignment);
        # the aligned example geometries (most of set-up) come from prepared() when it has them for these examples
        std = self.standard
        kept = prepared.get("solver_geometries") if isinstance(prepared, dict) else None
        kept = kept if isinstance(kept, dict) else {}
        teeth_kept = (kept.get("teeth") if isinstance(kept.get("teeth_examples"), np.ndarray)
                      and np.array_equal(kept["teeth_examples"], self.teeth_examples) else None)
        try:
            self.face_solver = RegionSolver(norm[self.face_idx], [self.regions[k].points for k in self.face_regions],
                                            locality, std, geometries=kept.get("face"))
            self.teeth_solver = (RegionSolver(norm[self.teeth_examples],
                                              [self.regions[k].points for k in self.teeth_regions], locality, std,
                                              geometries=teeth_kept)
                                 if self.teeth_regions else None)
            self.global_solver = RegionSolver(norm[self.face_idx], [np.arange(lay.n)], locality, std,
                                              geometries=kept.get("global"))
        except SolverError:
            if not kept:
                raise
            raise InputError("prepared synthesizer arrays do not fit the subject; prepare them from this subject") \
                from None
        self.locality = self.face_solver.locality
        self.antialias = antialias
        self.surround = float(surround)
        if interpolation not in INTERPOLATIONS:
            raise InputError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
        self.interpolation = interpolation
        cubic = interpolation == "cubic"
        self._sample = lambda image, xy: sample_remap(image, xy, cubic)                   # noqa: E731
        self._footprint = lambda xy, width, height: remap_footprint(xy, width, height, cubic)  # noqa: E731

        if prepared is not None:
            self._restore(prepared)
        else:
            made = set(vars(self))
            # the solvers' example geometries, each a list of (m, d) float64 per region (core.qp.RegionSolver)
            self.solver_geometries = {
                "face": self.face_solver.geometries, "global": self.global_solver.geometries,
                "teeth": None if self.teeth_solver is None else self.teeth_solver.geometries,
                "teeth_examples": self.teeth_examples}
            self._prepare_pixels()
            self._prepare_layers()
            # textures restricted to the face pixels, in slice order: (m, P, 3) float32
            self.textures = np.empty((self.m, len(self.flat), 3), dtype=np.float32)
            for i, e in enumerate(subject.examples):
                self.textures[i] = gather_rows(np.ascontiguousarray(e.texture, dtype=np.float32).reshape(-1, 3),
                                               self.flat)
            # the standard image outside the face: neutral aligned texture, neutral photo beyond the warp's reach
            ids, _ = raster_ids(self.std_m, self.triangles, w, h)
            base = np.ascontiguousarray(subject.neutral_image, dtype=np.float32).reshape(-1, 3).copy()
            inside = ids >= 0
            base[inside] = np.ascontiguousarray(neutral.texture, dtype=np.float32).reshape(-1, 3)[inside]
            self.base = base
            self._prepared_names = sorted(set(vars(self)) - made)   # what prepared() hands out
        self.neutral_photo = np.ascontiguousarray(subject.neutral_image, dtype=np.float32)
        self._frame = threading.local()           # per calling thread: the standard image buffer its frames reuse
        self.mask = np.asarray(subject.mask, dtype=np.int16)
        self.neutral_texture = np.ascontiguousarray(neutral.texture, dtype=np.float32)

    # ------------------------------------------------------------------ precompute
    def prepared(self):
        """The per-subject arrays set-up derives from the subject's textures and maps, to save and give back.

        They depend on the subject alone (none of the constructor's options) and on this module's code;
        ``Synthesizer(subject, ..., prepared=syn.prepared())`` skips making them (the gathering of the
        textures and layers, the nearest-seen fill: most of set-up) and synthesizes the same pixels.

        Returns
        -------
        dict
            Every attribute the set-up's preparation sets, by name, as it holds it (not copies):
            among them ``flat`` (P,) int64, the pure and blend slices, ``layers`` (see
            :meth:`_prepare_layers`), ``textures`` (m, P, 3) float32, ``base`` (H*W, 3) float32 and
            ``solver_geometries`` (the QP solvers' aligned example geometries,
            :attr:`usdexpr.core.qp.RegionSolver.geometries`; the teeth solver's are used again only for
            the same teeth examples, ``teeth_examples``, i.e. the same ``teeth_from``).
        """
        return {k: getattr(self, k) for k in self._prepared_names}

    def _restore(self, prepared):
        """Take :meth:`prepared`'s arrays instead of making them; InputError when they do not fit the subject."""
        w, h = self.width, self.height
        try:
            flat, textures, base = prepared["flat"], prepared["textures"], prepared["base"]
            ok = (isinstance(prepared["layers"], list) and flat.ndim == 1 and flat.dtype == np.int64
                  and textures.shape == (self.m, len(flat), 3) and textures.dtype == np.float32
                  and base.shape == (w * h, 3) and base.dtype == np.float32
                  and all(isinstance(k, str) and k.isidentifier() and k not in vars(self) for k in prepared))
        except (KeyError, TypeError, AttributeError):
            ok = False
        if not ok:
            raise InputError("prepared synthesizer arrays do not fit the subject; prepare them from this subject")
        for k, v in prepared.items():
            setattr(self, k, v)
        self._prepared_names = sorted(prepared)

    def _prepare_layers(self):
        """Per layered region and piece: its domain pixels, the examples' layer texels and visibility.

        ``self.layers`` holds ``(k, piece, flat (D,), tex (m, D, 3), vis (m, D), seen (D, 3), seen_any (D,))``:
        ``seen`` is the visibility-weighted mean over all examples, the fallback
        where no example with weight sees a pixel (where no example at all
        sees it, that of the nearest pixel one sees: :meth:`_fill_unseen`).
        """
        s, lay = self.subject, self.layout
        self.layers = []
        self._layer_tris = layer_triangles(lay, self.triangles)
        if not self._layer_tris:
            return
        missing = [e.name for e in s.examples if e.layer_texture is None]
        if missing:
            raise InputError(f"layout {lay.name!r} has layered regions but example {missing[0]!r} has no layer "
                             "texture; rebuild the subject with usdexpr build")
        for k, flat in layer_domains(lay, self.standard, (self.width, self.height)):
            r = self.regions[k]
            for piece in range(len(piece_anchors(r))):
                lt = np.empty((len(s.examples), len(flat), 4), dtype=np.float32)
                for i, e in enumerate(s.examples):
                    lt[i] = gather_rows(np.ascontiguousarray(e.layer_texture[piece], dtype=np.float32).reshape(-1, 4),
                                        flat)
                tex = np.ascontiguousarray(lt[..., :3])
                vis = np.ascontiguousarray(lt[..., 3])
                den = vis.sum(axis=0)
                seen = np.einsum("md,mdc->dc", vis, tex) / np.maximum(den, 1e-12)[:, None]
                self.layers.append((k, piece, flat, tex, vis, *self._fill_unseen(flat, seen, den > 0)))

    def _fill_unseen(self, flat, seen, seen_any):
        """``seen`` (D, 3) with the pixels no example's opening shows taken from the nearest pixel one does.

        A target opening wider than every example's (a scream's mouth corners)
        shows layer pixels no example has seen; the examples' texture there
        is what covered them (the lips), so they take the nearest seen pixel
        instead. Returns ``(seen float32, known (D,) bool)``: ``known`` is
        all True unless no example sees any pixel of the layer.
        """
        seen = seen.astype(np.float32)
        if seen_any.all() or not seen_any.any():
            return seen, seen_any
        w, h = self.width, self.height
        img = np.zeros(h * w, dtype=bool)                # True where seen
        img[flat[seen_any]] = True
        img = img.reshape(h, w)
        lost = np.flatnonzero(~seen_any)
        r, c = np.divmod(flat[lost], w)
        sq = squared_distances(img, flat[lost])
        nr, nc = nearest_features(img, r, c, sq)
        at = np.full(h * w, -1, dtype=np.int64)
        at[flat] = np.arange(len(flat))
        near = np.arange(len(flat))
        near[lost] = at[nr * w + nc]
        return seen[near], np.ones(len(flat), dtype=bool)

    def _prepare_pixels(self):
        """Sort the face pixels into per-region and per-blend-pair contiguous slices."""
        s = self.subject
        mask = np.asarray(s.mask).reshape(-1).astype(np.int64)
        a = np.asarray(s.blend_a).reshape(-1).astype(np.int64)
        b = np.asarray(s.blend_b).reshape(-1).astype(np.int64)
        r = np.asarray(s.blend_weight, dtype=np.float32).reshape(-1)
        nreg = len(self.regions)
        for name, arr in (("mask", mask), ("blend_a", a), ("blend_b", b)):
            if arr.size != self.width * self.height:
                raise InputError(f"subject {name} has {arr.size} pixels, the subject is {self.width}x{self.height}")
            if arr.max(initial=0) > nreg or arr.min(initial=0) < 0:
                raise InputError(f"subject {name} holds region id {int(arr.max())}; valid ids are 0..{nreg}")
        a = np.where(a > 0, a, mask)
        b = np.where(b > 0, b, a)
        face = (a > 0) | (b > 0)
        pure_a = face & ((a == b) | (r >= 1.0))
        pure_b = face & ~pure_a & (r <= 0.0)
        blend = face & ~pure_a & ~pure_b
        home = np.where(pure_a, a, np.where(pure_b, b, 0))
        order_pure = np.flatnonzero(pure_a | pure_b)
        order_pure = order_pure[np.argsort(home[order_pure], kind="stable")]
        bl = np.flatnonzero(blend)
        key = a[bl] * (nreg + 1) + b[bl]
        bl = bl[np.argsort(key, kind="stable")]
        self.flat = np.concatenate([order_pure, bl]).astype(np.int64)
        self.n_pure = len(order_pure)
        # region slices (0-based region index k = id - 1)
        hp = home[order_pure]
        self.pure_slices = []
        for rid in _distinct(hp):
            lo, hi = np.searchsorted(hp, [rid, rid + 1])
            self.pure_slices.append((int(rid) - 1, int(lo), int(hi)))
        self.blend_slices = []
        kb = a[bl] * (nreg + 1) + b[bl]
        for k in _distinct(kb):
            lo, hi = np.searchsorted(kb, [k, k + 1])
            ra, rb = divmod(int(k), nreg + 1)
            rr = r[bl[lo:hi]].astype(np.float32)[:, None]
            self.blend_slices.append((ra - 1, rb - 1, self.n_pure + int(lo), self.n_pure + int(hi), rr))

    # ------------------------------------------------------------------ per frame
    def normalise(self, points):
        """Similarity-normalise ``points`` onto the standard shape (eq. 8-9 on the stable points).

        Parameters
        ----------
        points : (n, 2) float64

        Returns
        -------
        pts : (n, 2) float64
            ``points`` in the standard frame.
        similarity : (a, b, tx, ty)
            The similarity applied (:mod:`usdexpr.core.similarity`).
        """
        try:
            t = similarity(points[self.stable], self.standard[self.stable])
        except GeometryError as exc:
            raise GeometryError(f"cannot align the input to the standard shape: {exc}") from None
        return apply_similarity(t, points), t

    def region_weight_matrix(self, points):
        """Per-region weights over all examples, ``(R, m) float64``, and the similarity.

        Parameters
        ----------
        points : (n, 2) float64
            Input geometry (any head position, scale and roll).
        """
        norm, t = self.normalise(points)
        W = np.zeros((len(self.regions), self.m))
        if self.face_regions:
            W[np.ix_(self.face_regions, self.face_idx)] = self.face_solver.solve(norm)
        if self.teeth_regions:
            W[np.ix_(self.teeth_regions, self.teeth_examples)] = self.teeth_solver.solve(norm)
        return W, t

    def global_weights(self, points):
        """One convex combination over all points and the face examples, ``(m,) float64``."""
        norm, t = self.normalise(points)
        w = np.zeros(self.m)
        w[self.face_idx] = self.global_solver.solve(norm)[0]
        return w, t

    def combine_textures(self, weights, lo, hi):
        """Eq. 6 on one slice of the face pixels: ``sum_i w_i tex_i[lo:hi]``, ``(hi - lo, 3) float32``.

        Only the weights :func:`~usdexpr.core.qp.kept_weights` keeps (the
        non-negligible ones, renormalised) are used.

        Parameters
        ----------
        weights : (m,) float64
            Convex weights over the examples.
        lo, hi : int
            Slice of the face pixels (slice order of ``self.flat``).
        """
        return self._combine_into(np.empty((hi - lo, 3), dtype=np.float32), kept_weights(weights), lo, hi)

    def _combine_into(self, out, kept, lo, hi, tmp=None):
        """:meth:`combine_textures` with :func:`kept_weights` ``kept`` written into ``out`` ``(hi - lo, 3) float32``.

        ``tmp`` is scratch of ``out``'s shape.
        """
        keep, wk = kept
        np.multiply(self.textures[keep[0], lo:hi], np.float32(wk[0]), out=out)
        if len(keep) > 1:
            tmp = np.empty_like(out) if tmp is None else tmp
            for i, wi in zip(keep[1:], wk[1:]):
                np.multiply(self.textures[i, lo:hi], np.float32(wi), out=tmp)
                out += tmp
        return out

    def composite(self, W):
        """Eq. 6 and 7 on the face pixels: ``(P, 3) float32`` in slice order.

        Parameters
        ----------
        W : (R, m) float64
            Weights per region (row k = region id k + 1).

        Returns
        -------
        comp : (P, 3) float32
        seconds : (float, float)
            Time spent on the unblended slices and on the blended ones.
        """
        t0 = time.perf_counter()
        comp = np.empty((len(self.flat), 3), dtype=np.float32)
        big = max([hi - lo for _, lo, hi in self.pure_slices] + [len(self.flat) - self.n_pure])
        scratch = np.empty((2, big, 3), dtype=np.float32)
        kept = [kept_weights(row) for row in W]                  # once per region, for all its slices
        for k, lo, hi in self.pure_slices:
            self._combine_into(comp[lo:hi], kept[k], lo, hi, scratch[0, :hi - lo])
        t1 = time.perf_counter()
        # the blended slices are sorted by their first region: each first region's I^a over all its slices at
        # once (the same arithmetic per pixel as slice by slice), then I^b and eq. 7 slice by slice
        sl = self.blend_slices
        g = 0
        while g < len(sl):
            e = g
            while e < len(sl) and sl[e][0] == sl[g][0] and (e == g or sl[e][2] == sl[e - 1][3]):
                e += 1
            lo, hi = sl[g][2], sl[e - 1][3]
            self._combine_into(comp[lo:hi], kept[sl[g][0]], lo, hi, scratch[0, :hi - lo])
            g = e
        for ka, kb, lo, hi, rr in sl:
            ia = comp[lo:hi]
            ib = self._combine_into(scratch[1, :hi - lo], kept[kb], lo, hi, scratch[0, :hi - lo])
            ia -= ib
            ia *= rr
            ia += ib
        return comp, (t1 - t0, time.perf_counter() - t1)

    def composite_layers(self, W, needed=None):
        """The layered regions' composite in the standard frame, ``(PIECES, H*W, 3) float32`` (None without layers).

        ``needed`` (per piece, ascending flat standard-image pixel indices)
        restricts the work to those pixels, the ones a warp samples; the rest
        stay zero.

        Per domain pixel ``sum w_i v_i T_i / sum w_i v_i`` over the region's kept
        weights ``w`` and the examples' visibility ``v``: an example whose
        opening does not show a pixel (lips closed over the teeth) gives no
        colour there. A floor of ``tolerances.LAYER_VISIBILITY_FLOOR`` pulls
        pixels no weighted example sees towards what any example shows.
        """
        if not self.layers:
            return None
        out = np.zeros((PIECES, self.width * self.height, 3), dtype=np.float32)
        floor = np.float32(tolerances.LAYER_VISIBILITY_FLOOR)
        wanted = {}                                   # piece -> ascending unique pixels the warp samples
        for k, piece, flat, tex, vis, seen, seen_any in self.layers:
            at = None
            if needed is not None:
                if piece not in wanted:
                    want = np.asarray(needed.get(piece, ()), dtype=np.int64).reshape(-1)
                    wanted[piece] = want if (np.diff(want) > 0).all() else _distinct(want)
                # the domain pixels (flat, ascending) among them, in ascending order
                want = wanted[piece]
                pos = np.minimum(np.searchsorted(flat, want), max(len(flat) - 1, 0))
                at = pos[flat[pos] == want] if len(flat) else pos[:0]
                if not len(at):
                    continue
                flat, seen, seen_any = flat[at], seen[at], seen_any[at]
            keep, wk = kept_weights(W[k])
            num = np.zeros((len(flat), 3), dtype=np.float32)
            plain = np.zeros((len(flat), 3), dtype=np.float32)
            den = np.full(len(flat), floor, dtype=np.float32)
            tmp = np.empty((len(flat), 3), dtype=np.float32)
            for i, wi in zip(keep, wk.astype(np.float32)):
                ti = tex[i] if at is None else gather_rows(tex[i], at)     # only the examples with weight
                wv = (vis[i] if at is None else np.take(vis[i], at)) * wi
                np.multiply(wv[:, None], ti, out=tmp)
                num += tmp
                den += wv
                np.multiply(wi, ti, out=tmp)
                plain += tmp
            # pixels no example sees take the plain weighted texture, the rest what any example shows
            fb = np.where(seen_any[:, None], seen, plain)
            fb *= floor
            num += fb
            num /= den[:, None]
            scatter_rows(out[piece], flat, num)
        return out

    def standard_image(self, comp, out=None):
        """The composite pasted into the standard image, ``(H*W, 3) float32``.

        ``out`` is a buffer that already holds ``base`` outside the face pixels (one this method filled
        before): only the face pixels are written into it.
        """
        img = self.base.copy() if out is None else out
        scatter_rows(img, self.flat, comp)
        return img

    def _worker(self, name):
        """Where a frame's ``name`` job runs: the process-wide worker :func:`_worker`, or inline (``threads=1``)."""
        return _INLINE if self.threads == 1 else _worker(name)

    def _standard_buffer(self):
        """The calling thread's standard image buffer (base outside the face), made on its first frame.

        A thread runs one frame at a time, and a frame is done with the buffer when :meth:`synthesize`
        returns, so each thread's frames can write into the same one.
        """
        buf = getattr(self._frame, "standard", None)
        if buf is None:
            buf = self._frame.standard = self.base.copy()
        return buf

    def warp_to(self, std_image, points, src_points=None, labels=False, layer_image=None):
        """Warp a standard-shape image (flat ``(H*W, 3)``) to ``points``; paste onto the neutral photo.

        With ``layer_image`` (``(PIECES, H*W, 3)``, the layered regions' pieces
        in the frame of ``src_points``), the pixels that show a layered
        region's opening are sampled from their piece's image through its
        anchor map instead of the triangulation. ``layer_image`` may be a
        callable ``f(needed) -> (PIECES, H*W, 3)`` that is told which pixels of
        each piece the samples touch (``{piece: flat indices}``). ``std_image``
        may be a callable that returns the image (e.g. a future's ``result``):
        it is called from the remap's worker threads once their maps are made.

        Returns ``(image (H, W, 3), covered (H, W), labels or None)``.
        """
        w, h = self.width, self.height
        dst = self.layout.with_margin(points)
        src = self.std_m if src_points is None else src_points
        warp = Warp(dst, self.triangles, (w, h))
        covered = warp.covered
        # the surround depends on the geometry only: made on its own worker thread, beside the composite
        moved = self._worker("surround").submit(self._surround, warp, dst) if self.surround > 0 else None

        def image():
            return np.asarray(std_image() if callable(std_image) else std_image).reshape(h, w, 3)

        # the remap's bands make their maps (the geometry's alone) while the composite may still be running
        remapped = warp.remap_start(image, src, cubic=self.interpolation == "cubic", threads=self.threads)
        lab = self._carry_mask(warp, warp.positions(src)) if labels else None
        pieces = []                                   # (piece, flat pixel indices, layer-image positions)
        centre = None                                 # (H*W,) int16: the layered region (k + 1) drawing each pixel
        edge = None
        if layer_image is not None:
            maps = {}                                 # (region, piece) -> anchor map, once per frame

            def piece_map(k, piece):
                if (k, piece) not in maps:
                    maps[k, piece] = layer_map(self.regions[k], dst, src, piece, self.std_m)
                return maps[k, piece]

            centre = np.zeros(h * w, dtype=np.int16)  # layered region (k + 1) whose opening holds each centre
            for k, tri_in in self._layer_tris:
                sel = warp.pixels(tri_in)
                if not len(sel):
                    continue
                centre[sel] = k + 1
                side, lpos = self._layer_positions(k, dst, sel, piece_map)
                pieces += [(int(piece), sel[side == piece], lpos[side == piece]) for piece in _distinct(side)]
            if self.antialias:
                edge = self._opening_edges(dst, centre, piece_map)
        # while the remap runs on the worker threads: every sample that does not read its output
        if (pieces or edge is not None) and callable(layer_image):
            want = {}
            for q, _, at in pieces:
                want.setdefault(q, []).append(at)
            if edge is not None:
                for q in _distinct(edge["piece"]):
                    want.setdefault(int(q), []).append(edge["pos"][edge["piece"] == q])
            layer_image = layer_image({p: self._footprint(np.concatenate(v), w, h) for p, v in want.items()})
        # Margin triangles can reach beyond the standard image (the neck below a
        # low chin); clamped samples there would smear its border row, and the
        # neutral photo as it lies would show the neutral's own jaw line below the
        # target's. Those pixels take the neutral photo warped to the target, as
        # the standard image holds it inside the frame. Only a triangle with a
        # source vertex beyond the image can hold such a pixel.
        sv = src[self.triangles]
        reach_out = ((sv < 0) | (sv > (w, h))).any(axis=(1, 2))
        cand = warp.pixels(reach_out)
        cand = cand[centre[cand] == 0] if centre is not None else cand    # not drawn from a layer
        flats, poss = [cand], [warp.positions_at(src, cand)]
        layer_values = []
        for piece, fl, at in pieces:
            layer_values.append(self._sample(layer_image[piece].reshape(h, w, 3), at))
            flats.append(fl)
            poss.append(at)
        cand, pos = np.concatenate(flats), np.concatenate(poss)
        outside = cand[(pos[:, 0] < 0) | (pos[:, 0] > w) | (pos[:, 1] < 0) | (pos[:, 1] > h)]
        if len(outside):
            outside.sort()
            beyond = self._sample(self.neutral_photo, warp.positions_at(self.neutral_m, outside))
        out = remapped().reshape(-1, 3)
        for (_, fl, _), v in zip(pieces, layer_values):
            scatter_rows(out, fl, v)
        if len(outside):
            scatter_rows(out, outside, beyond)
        uncovered = np.flatnonzero(~covered)
        scatter_rows(out, uncovered, gather_rows(self.neutral_photo.reshape(-1, 3), uncovered))
        moved = None if moved is None else moved.result()
        if moved is not None:
            scatter_rows(out, *moved)
        if edge is not None and len(edge["flat"]):
            self._blend_opening_edges(out, edge, layer_image)
        return out.reshape(h, w, 3), covered, lab

    def _surround(self, warp, dst):
        """The neutral photo beyond the warp, displaced with the face: ``(flat (S,) int64, values (S, 3))`` or None.

        A pixel at distance ``t`` (pixels) from the nearest warped pixel
        ``q``, with ``t`` under ``F = surround * face width``, samples the
        neutral photo at its centre minus ``s(t / F) * (q - q_n)``, where
        ``q_n`` is where ``q`` lies in the neutral photo (the warp's
        triangle map onto the neutral's geometry) and ``s`` falls smoothly
        from 1 to 0 (``1 - 3u^2 + 2u^3``). At the margin the photo then
        continues the warped face without a step, and far from it it lies
        as it was. A position beyond the photo's edge is mirrored back into it.
        None when no pixel is within reach; the caller pastes the values onto the uncovered pixels ``flat``.
        """
        w, h = self.width, self.height
        ring = dst[np.asarray(self.layout.outline)]
        reach = self.surround * float(np.ptp(ring[:, 0]))
        bx0, by0, bx1, by1 = warp.bounds()
        if reach <= 0 or bx1 <= bx0:
            return None
        g = int(np.ceil(reach)) + 1
        y0, y1 = max(by0 - g, 0), min(by1 + g, h)
        x0, x1 = max(bx0 - g, 0), min(bx1 + g, w)
        sub = np.ascontiguousarray(warp.covered[y0:y1, x0:x1])
        free = np.flatnonzero(~sub)
        sq = squared_distances(sub, free)
        dist = np.sqrt(sq.astype(np.float64))
        keep = dist < reach
        if not keep.all():
            if not keep.any():
                return None
            free, dist, sq = free[keep], dist[keep], sq[keep]
        tr, tc = np.divmod(free, x1 - x0)
        tr += y0
        tc += x0
        target = tr * w + tc
        xy = np.empty((len(target), 2))                        # the pixel centres
        np.add(tc, 0.5, out=xy[:, 0])
        np.add(tr, 0.5, out=xy[:, 1])
        # the head's motion (the stable points' similarity to the neutral) fades over the whole reach, the
        # expression's own displacement at the margin (a dropped jaw) much sooner
        head = xy - apply_similarity(similarity(dst[self.stable], self.neutral_points[self.stable]), xy)
        u = dist / reach
        slow = 1.0 - u * u * (3.0 - 2.0 * u)
        # src = xy - slow head - fast (shift - head): fast = 1 - v^2 (3 - 2 v), v = min(u ratio, 1), is 0 where
        # v is 1, and the nearest warped pixel (shift) matters only where fast > 0 (a band along the face)
        src = xy - slow[:, None] * head
        v = u * tolerances.SURROUND_EXPRESSION_RATIO
        near = np.flatnonzero(v < 1.0)
        v = v[near]
        fast = 1.0 - v * v * (3.0 - 2.0 * v)
        band = near[fast != 0.0]
        if len(band):
            fast = fast[fast != 0.0]
            nr, nc = nearest_features(sub, tr[band] - y0, tc[band] - x0, sq[band])
            uniq, inv = np.unique((nr + y0) * w + (nc + x0), return_inverse=True)
            shift = (pixel_centres(uniq, w) - warp.positions_at(self.neutral_m, uniq))[inv]
            shift -= head[band]
            shift *= fast[:, None]
            src[band] -= shift
        # beyond the photo's edge, its mirror image (hair and collar), not its edge pixels drawn out in streaks
        for d, size in ((0, w), (1, h)):
            src[:, d] = np.abs(src[:, d])
            src[:, d] = size - np.abs(size - src[:, d])
        return target, self._sample(self.neutral_photo, src)

    def _opening_edges(self, dst, centre, piece_map):
        """The pixels an opening's contour crosses, with the opening's share of each (supersampled).

        Every pixel of the output is drawn from the one triangle its centre
        falls in, so the contour of an opening (the eye lids, the inner lip)
        would step from layer to skin pixel by pixel where a camera (and the
        sample's renderer, which multisamples) averages across it. Around
        each layered region the triangles are rasterised again at
        ``tolerances.EDGE_SUPERSAMPLE`` samples a side; a pixel whose samples
        are split between the opening and the skin gets the opening's share.

        ``centre`` (H*W,) int16 is the layered region (``k + 1``) whose
        opening holds each pixel centre, 0 for skin; ``piece_map(k, piece)``
        gives a piece's anchor map for this frame.

        Returns a dict: ``flat`` (E,) pixel indices, ``cover`` (E,) float32
        (the opening's share, in (0, 1)), ``inside`` (E,) bool (the centre is
        in the opening), ``piece`` and ``pos`` (E,), (E, 2): the layer piece
        and layer-image position at the pixel centre; ``opening`` (H*W,) bool,
        every centre in an opening.
        """
        w, h = self.width, self.height
        ss = tolerances.EDGE_SUPERSAMPLE
        tris = self.triangles
        tp = dst[tris]                                           # (t, 3, 2)
        lo_t, hi_t = tp.min(axis=1), tp.max(axis=1)
        out = {"flat": [], "cover": [], "inside": [], "piece": [], "pos": []}
        for k, tri_in in self._layer_tris:
            if not tri_in.any():
                continue
            lo = np.floor(lo_t[tri_in].min(axis=0)) - 1
            hi = np.ceil(hi_t[tri_in].max(axis=0)) + 1
            x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
            x1, y1 = int(min(hi[0], w)), int(min(hi[1], h))
            if x1 <= x0 or y1 <= y0:
                continue
            near = np.flatnonzero((hi_t[:, 0] >= x0) & (lo_t[:, 0] <= x1) & (hi_t[:, 1] >= y0) & (lo_t[:, 1] <= y1))
            bw, bh = x1 - x0, y1 - y0
            ids, _ = raster_ids((dst - (x0, y0)) * ss, tris[near], bw * ss, bh * ss)
            mine = np.zeros(len(near) + 1, dtype=bool)           # id -1 (uncovered) maps to the last slot
            mine[:-1] = tri_in[near]
            # the opening's share of each pixel's ss x ss samples: their count (exact in uint8) / ss^2
            inner = np.take(mine.view(np.uint8), ids, mode="wrap").reshape(bh * ss, bw, ss)
            count = inner.sum(axis=2, dtype=np.uint8).reshape(bh, ss, bw).sum(axis=1, dtype=np.uint8)
            cover = count.astype(np.float32) / np.float32(ss * ss)
            rows, cols = np.nonzero((cover > 0) & (cover < 1))
            if not len(rows):
                continue
            flat = (rows + y0) * w + (cols + x0)
            inside = centre[flat] == k + 1
            side, pos = self._layer_positions(k, dst, flat, piece_map)
            for key, v in (("flat", flat), ("cover", cover[rows, cols]), ("inside", inside), ("piece", side),
                           ("pos", pos)):
                out[key].append(v)
        if not out["flat"]:
            return None
        res = {key: np.concatenate(v) for key, v in out.items()}
        res["opening"] = centre > 0
        return res

    def _layer_positions(self, k, dst, flat, piece_map):
        """Layered region ``k``'s piece and layer-image position at the centres of pixels ``flat``.

        Returns ``(side (P,) int64, pos (P, 2) float64)``; ``piece_map(k, piece)`` as in :meth:`warp_to`.
        """
        xy = pixel_centres(flat, self.width)
        side = layer_pieces(self.regions[k], dst, xy)
        pieces = _distinct(side)
        if len(pieces) == 1:                                     # every pixel on one piece (an eye)
            return side, apply_affine(piece_map(k, int(pieces[0])), xy)
        pos = np.empty((len(flat), 2))
        for piece in pieces:
            at = side == piece
            pos[at] = apply_affine(piece_map(k, int(piece)), xy[at])
        return side, pos

    def _blend_opening_edges(self, out, edge, layer_image):
        """Mix layer and skin at the contour pixels by the opening's share (in place on flat ``out``)."""
        w, h = self.width, self.height
        flat, cover, inside = edge["flat"], edge["cover"][:, None], edge["inside"]
        layer = np.empty((len(flat), 3), dtype=np.float32)
        for piece in _distinct(edge["piece"]):
            at = edge["piece"] == piece
            layer[at] = self._sample(layer_image[piece].reshape(h, w, 3), edge["pos"][at])
        layer[inside] = out[flat[inside]]
        # skin at a centre inside the opening: the mean of its neighbours whose centre is skin
        skin = out[flat].copy()
        img = out.reshape(h, w, 3)
        acc = np.zeros((int(inside.sum()), 3), dtype=np.float32)
        cnt = np.zeros(int(inside.sum()), dtype=np.float32)
        r, c = np.divmod(flat[inside], w)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == dc == 0:
                    continue
                rr, cc = np.clip(r + dr, 0, h - 1), np.clip(c + dc, 0, w - 1)
                ok = ~edge["opening"][rr * w + cc]
                acc[ok] += img[rr[ok], cc[ok]]
                cnt[ok] += 1
        have = cnt > 0
        sk = skin[inside]
        sk[have] = acc[have] / cnt[have, None]
        skin[inside] = sk
        out[flat] = cover * layer + (1 - cover) * skin

    def _carry_mask(self, warp, pos):
        """The region mask at the (clamped) source positions ``pos`` of ``warp``'s pixels: ``(H, W) int16``."""
        w, h = self.width, self.height
        col = np.clip(np.floor(pos[:, 0]).astype(np.int64), 0, w - 1)
        row = np.clip(np.floor(pos[:, 1]).astype(np.int64), 0, h - 1)
        lab = np.zeros(h * w, dtype=np.int16)
        lab[warp.flat] = self.mask.reshape(-1)[row * w + col]
        return lab.reshape(h, w)

    def labels(self, points):
        """Region id of each pixel of the geometry ``points`` (the standard-image mask carried by the warp).

        Parameters
        ----------
        points : (n, 2) float64

        Returns
        -------
        (H, W) int16
            1-based region ids, 0 outside every region.
        """
        warp = Warp(self.layout.with_margin(self.check_points(points)), self.triangles, (self.width, self.height))
        return self._carry_mask(warp, warp.positions(self.std_m))

    def check_points(self, points):
        """``(n, 2) float64`` finite input points, or an :class:`InputError`."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape != (self.layout.n, 2):
            raise InputError(f"synthesis needs ({self.layout.n}, 2) points of layout {self.layout.name!r}, "
                             f"got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise InputError("synthesis needs finite points; complete partial points by propagation first")
        return pts

    def synthesize(self, points, method="usdexpr", keep_standard=False, labels=False, weights_from=None):
        """Synthesize the expression with geometry ``points``.

        Parameters
        ----------
        points : (n, 2) float64
            All layout points, in the subject photos' pixel coordinates.
        method : {'usdexpr', 'global', 'warp_only'}
        weights_from : (n, 2) float64 or None
            Compute the weights from this geometry instead of ``points`` (the
            image is still warped to ``points``): separates what a geometry
            error costs in expression detail from what it costs in placement.
        keep_standard : bool
            Also return the composite in the standard shape.
        labels : bool
            Also return the region id of each output pixel.

        Returns
        -------
        SynthesisResult
        """
        if method not in METHODS:
            raise InputError(f"unknown synthesis method {method!r}; valid: {', '.join(METHODS)}")
        pts = self.check_points(points)
        t0 = time.perf_counter()
        tm = {}
        names = [r.name for r in self.regions]
        if method == "warp_only":
            _, sim = self.normalise(pts)
            tm["weights"] = tm["composite"] = tm["blend"] = 0.0
            t1 = time.perf_counter()
            photo = self.neutral_photo.reshape(-1, 3)
            img, covered, lab = self.warp_to(photo, pts, src_points=self.neutral_m,
                                             layer_image=[photo] * PIECES if self.layers else None)
            if labels:
                lab = self.labels(pts)
            tm["warp"] = time.perf_counter() - t1
            onehot = np.eye(self.m)[self.neutral_index]
            weights = {n: onehot.copy() for n in names}
            std = None
        else:
            wpts = pts if weights_from is None else self.check_points(weights_from)
            if method == "usdexpr":
                W, sim = self.region_weight_matrix(wpts)
            else:
                g, sim = self.global_weights(wpts)
                W = np.repeat(g[None], len(self.regions), axis=0)
            t1 = time.perf_counter()
            tm["weights"] = t1 - t0
            tm["layers"] = 0.0
            buffer = self._standard_buffer()

            def standard():
                comp, (tc, tb) = self.composite(W)
                tm["composite"], tm["blend"] = tc, tb
                return self.standard_image(comp, out=buffer)

            def layers(needed):
                t = time.perf_counter()
                out = self.composite_layers(W, needed)
                tm["layers"] = time.perf_counter() - t
                return out

            # the composite runs on a worker thread while the warp's geometry and maps are made
            t2 = time.perf_counter()
            pending = self._worker("composite").submit(standard)
            img, covered, lab = self.warp_to(pending.result, pts, labels=labels,
                                             layer_image=layers if self.layers else None)
            std = pending.result()
            tm["warp"] = time.perf_counter() - t2 - tm["layers"]
            weights = {n: W[k].copy() for k, n in enumerate(names)}
        tm["total"] = time.perf_counter() - t0
        return SynthesisResult(
            image=img, weights=weights, example_names=list(self.example_names), similarity=sim,
            covered=covered, timings=tm,
            standard_image=(None if (std is None or not keep_standard)
                            else std.reshape(self.height, self.width, 3).copy()),     # the buffer is reused
            labels=lab)

"""One expression from its feature points: complete them, synthesize the image or the mesh (secs. 6-9)."""

from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError, InputError
from .complete import Completer
from .settings import DEFAULTS

__all__ = ["Synthesis", "subject_synthesizer", "synthesize_points", "weights_record", "synthesize_mesh"]

#: Name of the synthesizer's per-subject arrays in the subject cache (:func:`usdexpr.io.cache.store_derived`).
PREPARED = "synthesizer"


@dataclass
class Synthesis:
    """An expression synthesized from (possibly partial) points.

    Attributes
    ----------
    result : usdexpr.core.synthesis.SynthesisResult
        The image, the per-region weights, the similarity, timings.
    points : (n, 2) float64
        The complete geometry it was synthesized at.
    completion : usdexpr.core.propagation.PropagationResult or None
        How the missing points were inferred; None when all were given.
    known : int
        How many points were given.
    settings : SynthesisSettings
    inference : str
        The inference method the settings resolved to for the subject.
    """

    result: object
    points: np.ndarray
    completion: object
    known: int
    settings: object
    inference: str


def subject_synthesizer(subject, settings=DEFAULTS, threads=None):
    """``settings.synthesizer(subject, threads=threads)``, its per-subject arrays kept in the subject cache.

    For a subject from its cache (:func:`usdexpr.io.checks.open_subject`), the arrays the
    synthesizer's set-up gathers from the textures and layers
    (:meth:`usdexpr.core.synthesis.Synthesizer.prepared`) are taken from the cache when a
    synthesizer of the same code made them before, else made and stored there
    (:func:`usdexpr.io.cache.store_derived`, keyed by the subject's data, the source of
    ``usdexpr.core`` and the numpy and OpenCV versions). Any other subject: made as always. The
    synthesizer is the same either way.

    Returns
    -------
    usdexpr.core.synthesis.Synthesizer
    """
    import cv2

    from .. import core
    from ..io.cache import load_derived, source_hash, store_derived

    code = source_hash(core, cv2)
    prepared = load_derived(subject, PREPARED, code)
    if prepared is not None:
        try:
            return settings.synthesizer(subject, prepared=prepared, threads=threads)
        except InputError:
            pass    # arrays that do not fit (a foreign cache): made again below
    syn = settings.synthesizer(subject, threads=threads)
    store_derived(subject, PREPARED, code, syn.prepared())
    return syn


def synthesize_points(subject, idx, pts, settings=DEFAULTS, source="points", subject_source="the subject",
                      threads=None):
    """Complete known points ``(idx (k,) int64, pts (k, 2) float64)`` and synthesize the subject's image there.

    ``threads``: the synthesizer's (:class:`usdexpr.core.synthesis.Synthesizer`): None (worker threads)
    or 1 (the frame on the calling thread, for a process that synthesizes one frame: no pools to start
    and join, less CPU, the same wall time on two cores). The pixels are the same either way."""
    completer = Completer(subject, settings, source=subject_source)
    try:
        full, completion = completer.points(idx, pts, source=source)
        result = subject_synthesizer(subject, settings, threads=threads).synthesize(full, method=settings.method)
    except GeometryError as e:   # degenerate geometry: name the points file it came from
        raise GeometryError(f"{source}: {e}") from None
    return Synthesis(result=result, points=full, completion=completion, known=int(len(idx)), settings=settings,
                     inference=completer.inference)


def weights_record(synthesis, subject_path, points_path):
    """The JSON record of a synthesis' weights (``usdexpr synth --weights-out``)."""
    out, s = synthesis.result, synthesis.settings
    propagated = synthesis.completion is not None
    return {
        "subject": str(subject_path),
        "points": str(points_path),
        "method": s.method,
        "locality": float(s.locality),
        "interpolation": s.interpolation,
        "examples": out.example_names,
        "weights": {k: [round(float(v), 9) for v in w] for k, w in out.weights.items()},
        "similarity": [float(v) for v in out.similarity],
        "propagated": propagated,
        "inference": synthesis.inference if propagated else None,
        "known": synthesis.known,
    }


def synthesize_mesh(subject, points3d):
    """The subject's face mesh at 3D feature points (sec. 9).

    Parameters
    ----------
    subject : usdexpr.core.model.Subject
        Built with meshes.
    points3d : (n, 3) float64
        Feature points in the subject's mesh units.

    Returns
    -------
    points : (V, 3) float64
    normals : (V, 3) float64
    weights : dict str -> list of float
        Per region, the weight of every example (order ``example_names``).
    example_names : list of str
    """
    from ..core.mesh_synthesis import subject_mesh_synthesizer

    synth = subject_mesh_synthesizer(subject)
    points, normals = synth(points3d)
    weights = {}
    for reg, ex, w in zip(synth.regions, synth.region_examples, synth.weights(points3d)):
        row = np.zeros(len(synth.example_names))
        row[ex] = w
        weights[reg.name] = [round(float(v), 9) for v in row]
    return points, normals, weights, list(synth.example_names)

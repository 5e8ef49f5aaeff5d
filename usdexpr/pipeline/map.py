"""Map a performer's driver onto a subject, frame by frame: the shot stage (paper secs. 10-12, 14.1).

The steps of :func:`map_shot`:

1. :func:`prepare_mapping`: motion compensation and expression mapping
   (:func:`usdexpr.core.mapping.map_expression`) for the whole driver, so
   smoothing and the results do not depend on chunking, and the
   performer-to-subject similarity that carries the head motion into the
   subject's image;
2. per frame, :func:`complete_frame`: the tracked points' mapped positions,
   the rest completed (:class:`usdexpr.pipeline.complete.Completer`) when the
   driver tracks a subset;
3. :func:`repair_folds`: triangles the mapped geometry folds are relaxed
   (:func:`usdexpr.core.mapping.unfold`);
4. synthesis (:meth:`usdexpr.core.synthesis.Synthesizer.synthesize`), then the
   frame's texture and time samples (:class:`usdexpr.io.shot.ShotWriter`).

The 3D head pose is a ``frame_hook`` (:func:`head_pose_hook`) with the
performer camera of :func:`performer_camera`.
"""

import hashlib
import json
import os
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.blendshapes import blend_shape_weights, mesh_blend_shapes
from ..core.mapping import map_expression, unfold
from ..core.mesh_synthesis import subject_mesh_synthesizer
from ..core.similarity import compose_similarity, invert_similarity, similarity
from ..core.warp import folded_triangles
from ..errors import InputError, LayoutError, StageError
from ..io.shot import ShotWriter, chunk_path, shot_data_path
from ..io.transaction import stage_files
from .complete import Completer, is_full_set
from .settings import DEFAULTS
from .synthesize import subject_synthesizer

__all__ = ["run_id", "check_compatible", "frame_selection", "subject_mesh", "performer_camera", "head_pose_hook",
           "subject_blend_shapes", "ShotMapping", "prepare_mapping", "complete_frame", "repair_folds",
           "default_workers", "map_shot"]

#: The intrinsics a camera.json must give (pixels).
CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy")


def check_compatible(subject, track):
    """Raise :class:`LayoutError` unless the driver's layout and indices fit the subject.

    Raises
    ------
    LayoutError
        The driver drives another layout, or an index is outside the subject's.
    StageError
        The driver has no performer neutral.
    """
    lay = subject.layout
    if track.layout and track.layout != lay.name:
        raise LayoutError(f"{track.source}: the driver drives layout {track.layout!r} but the subject's layout is "
                          f"{lay.name!r}; re-import the track with `usdexpr import-curves SOURCE --layout {lay.name}`")
    if len(track.indices) and (track.indices.min() < 0 or track.indices.max() >= lay.n):
        raise LayoutError(f"{track.source}: driver point index {int(track.indices.max())} is outside layout "
                          f"{lay.name!r} (valid: 0..{lay.n - 1})")
    if track.neutral_points is None:
        raise StageError(f"{track.source}: the driver has no performer neutral; re-import it with --neutral-frame K")


def frame_selection(track, frames):
    """0-based indices (k,) int64 of the driver frames that ``frames`` names; errors when empty.

    Parameters
    ----------
    track : usdexpr.io.trackers.Track
    frames : None, (int, int) tuple, or iterable of int
        None: every frame; a tuple ``(A, B)``: the range A..B; any other
        iterable (list, range, array): those frame numbers
        (:func:`usdexpr.io.shot.parse_frame_list` of a farm's frame list).

    Raises
    ------
    InputError
        The range is empty, it selects no driver frame, or it reaches before the driver's first
        frame or past its last (a frame between them that the driver lacks is skipped).
    """
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    if frames is None:
        return np.arange(len(nums))
    valid = f"valid: {int(nums[0])}-{int(nums[-1])}"
    if isinstance(frames, tuple) and len(frames) == 2:
        a, b = (int(v) for v in frames)
        if b < a:
            raise InputError(f"--frames {a}-{b} is an empty frame range")
        wanted, label = np.arange(a, b + 1, dtype=np.int64), f"{a}-{b}"
    else:
        wanted = np.unique(np.asarray(list(frames), dtype=np.int64))
        if len(wanted) == 0:
            raise InputError("--frames names no frame")
        label = f"{int(wanted[0])}-{int(wanted[-1])}" if len(wanted) > 1 else f"{int(wanted[0])}"
    sel = np.flatnonzero(np.isin(nums, wanted))
    if len(sel) == 0:
        raise InputError(f"--frames {label} selects no frame of the driver; {valid}")
    outside = wanted[(wanted < nums[0]) | (wanted > nums[-1])]
    if len(outside):
        raise InputError(f"--frames {label} reaches outside the driver's frames (frame {int(outside[0])}); {valid}")
    return sel


def subject_mesh(subject):
    """The subject's neutral face mesh and camera for the shot, or (None, None) for a card.

    Returns
    -------
    mesh : dict or None
        ``points`` (V, 3) cm, ``face_vertex_counts``, ``face_vertex_indices``.
    camera : dict or None
        OpenCV-convention camera (``meshes/camera.json``) when the subject records one.
    """
    meshes = subject.meshes
    camera = getattr(subject, "camera", None) or (meshes or {}).get("camera")
    if not meshes:
        return None, None
    pts = meshes.get("points", {}).get(subject.neutral)
    if pts is None or camera is None or "face_vertex_counts" not in meshes:
        return None, None
    return ({"points": np.asarray(pts, dtype=np.float64), "face_vertex_counts": meshes["face_vertex_counts"],
             "face_vertex_indices": meshes["face_vertex_indices"]}, camera)


def performer_camera(subject, camera=None, subject_path=None):
    """The performer camera's intrinsics for the 3D head pose: a camera.json, else the subject's camera.

    Parameters
    ----------
    subject : Subject
    camera : str or Path or None
        A camera.json with ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy``.
    subject_path : str or Path or None
        Names the subject in errors.

    Returns
    -------
    dict
        The six intrinsics as floats (from ``camera``), or the subject's camera dict.

    Raises
    ------
    InputError
        ``camera`` is not such a file, or neither it nor the subject's camera is there.
    """
    if camera is not None:
        try:
            doc = json.loads(Path(camera).read_text())
            return {k: float(doc[k]) for k in CAMERA_KEYS}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{camera}: not a camera.json with width, height, fx, fy, cx, cy ({exc})") from None
    if subject.camera is not None:
        return subject.camera
    raise InputError(f"{subject_path}: has no camera and no --camera was given; 3D head pose needs the "
                     "performer camera's intrinsics (give --camera FILE.json, or use --head-pose 2d)")


def head_pose_hook(subject, track, camera=None, subject_path=None, smooth=0.0, frames=None):
    """The 3D head pose ``frame_hook`` of :func:`map_shot`, with the camera of :func:`performer_camera`.

    See :func:`usdexpr.pipeline.headpose.map_frame_hook`; ``smooth`` (sigma in
    frames) smooths the poses as :func:`map_shot` smooths the points. ``frames``
    (as :func:`map_shot` takes them) limits the poses estimated to those the frames
    mapped need (the driver up to the last of them, the neutral and the smoothing's
    reach), the same poses as for the whole driver; None: every frame.
    """
    from .headpose import map_frame_hook

    intrinsics = performer_camera(subject, camera, subject_path)
    rows = None if frames is None else frame_selection(track, frames)
    hook, _ = map_frame_hook(subject, track, intrinsics=intrinsics, smooth=smooth, rows=rows)
    return hook


def subject_blend_shapes(subject, face_mesh, subject_path=None):
    """The subject's mesh synthesizer and its blend shapes over the shot's face mesh.

    Returns
    -------
    synth : usdexpr.core.mesh_synthesis.MeshSynthesizer
    shapes : list of usdexpr.core.blendshapes.BlendShape

    Raises
    ------
    InputError
        The subject has no meshes and camera (built without ``--meshes``).
    """
    if face_mesh is None:
        raise InputError(f"{subject_path or 'the subject'}: --mesh needs a subject built with --meshes "
                         "(example meshes and meshes/camera.json)")
    synth = subject_mesh_synthesizer(subject)
    rest, shapes = mesh_blend_shapes(synth, subject.neutral)
    if not np.array_equal(rest, face_mesh["points"]):
        raise InputError(f"{subject_path or 'the subject'}: the neutral example's mesh differs from the "
                         "subject's face mesh; rebuild the subject")
    return synth, shapes


@dataclass
class ShotMapping:
    """The whole driver mapped into the subject (before completion and synthesis).

    Attributes
    ----------
    neutral : (n, 2) float64
        The subject's neutral points.
    result : usdexpr.core.mapping.MappingResult
        Per-frame mapped points and displacements of the tracked rows, head similarities, scale, rotation.
    to_subject : (4,) float64
        The performer -> subject similarity on the rows used (``result.rows``).
    from_subject : (4,) float64
        Its inverse.
    full_set : bool
        Whether the driver tracks every point of the layout.
    """

    neutral: np.ndarray
    result: object
    to_subject: np.ndarray
    from_subject: np.ndarray
    full_set: bool

    def subject_similarity(self, row):
        """The head motion of driver row ``row`` moved into the subject's image: (4,) float64."""
        return compose_similarity(compose_similarity(self.from_subject, self.result.similarity[row]),
                                  self.to_subject)


def prepare_mapping(subject, track, smooth=0.0):
    """Motion compensation and expression mapping of every driver frame (secs. 11, 12, 14.1).

    Parameters
    ----------
    subject : Subject
    track : usdexpr.io.trackers.Track
        With ``neutral_points``.
    smooth : float
        Gaussian sigma in frames; 0 = none.

    Returns
    -------
    ShotMapping
    """
    lay = subject.layout
    neutral = np.asarray(subject.example(subject.neutral).points, dtype=np.float64)
    res = map_expression(track.frames, track.indices, track.neutral_points, neutral, lay.stable, smooth)
    A = similarity(np.asarray(track.neutral_points)[res.rows, :2], neutral[track.indices[res.rows]])
    return ShotMapping(neutral=neutral, result=res, to_subject=A, from_subject=invert_similarity(A),
                       full_set=is_full_set(lay, track.indices))


def complete_frame(mapping, idx, row, completer):
    """All points of driver row ``row``: the tracked ones as mapped, the rest completed.

    Parameters
    ----------
    mapping : ShotMapping
    idx : (k,) int64
        The driver's layout indices.
    row : int
    completer : Completer or None
        Completes the untracked points' displacements (unused for a full set).

    Returns
    -------
    (n, 2) float64
    """
    res = mapping.result
    if mapping.full_set:
        pts = mapping.neutral.copy()
    else:
        pts = mapping.neutral + completer.displacements(idx, res.displacements[row])
    pts[idx] = res.points[row]
    return pts


def repair_folds(pts, neutral, layout, reference, collapsible, repair=True):
    """Relax the displacement of triangles ``pts`` folds (other than the collapsible ones).

    Parameters
    ----------
    pts, neutral : (n, 2) float64
    layout : Layout
    reference : (n + margin, 2) float64
        The standard shape with its margin, whose orientation defines a fold.
    collapsible : set of int
        Triangles allowed to fold (they may collapse).
    repair : bool
        False reports folds and keeps ``pts``.

    Returns
    -------
    pts : (n, 2) float64
    folded : bool
        Whether the geometry folded as mapped.
    left_folded : bool
        Whether it still folds as returned.
    """
    folded = set(folded_triangles(layout.with_margin(pts), layout.triangles, reference).tolist()) - collapsible
    was_folded = bool(folded)
    if folded and repair:
        pts, _ = unfold(pts, neutral, layout, reference)
        folded = set(folded_triangles(layout.with_margin(pts), layout.triangles, reference).tolist()) - collapsible
    return pts, was_folded, bool(folded)


def _hash_arrays(h, *arrays):
    for a in arrays:
        if a is None:
            h.update(b"-")
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())


def run_id(subject, track, settings=DEFAULTS, frames=None, smooth=0.0, subject_path=None, repair=True, mesh=False,
           texture_format="png", length=12):
    """The name of a map run: a hash of everything its textures depend on (deterministic).

    The textures of a stage go to ``textures/STEM.RUN/`` (:class:`usdexpr.io.shot.ShotWriter`
    ``run``), so a new run never writes over a file the previous stage uses, and the same
    inputs give the same names, hence byte-identical stages.

    Parameters
    ----------
    subject : Subject
    track : usdexpr.io.trackers.Track
    settings, frames, smooth, repair, mesh, texture_format
        As :func:`map_shot` takes them.
    subject_path : str or Path or None
        The subject asset; given, the bytes of every file it uses are hashed, else the
        subject's arrays.
    length : int
        Hex digits kept.

    Returns
    -------
    str
        ``length`` lower-case hex digits of a sha256.
    """
    from .. import __version__

    h = hashlib.sha256()
    h.update(f"usdexpr {__version__}\n{settings!r}\n{smooth!r} {bool(repair)} {bool(mesh)} {texture_format}\n".encode())
    sel = frame_selection(track, frames)
    _hash_arrays(h, sel, track.frames, track.indices, track.neutral_points, np.asarray(track.frame_numbers),
                 np.float64(track.fps))
    files = sorted(stage_files(subject_path)) if subject_path is not None else []
    if files:
        for p in files:
            h.update(f"{p.name}\n".encode())
            with open(p, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
    else:
        h.update(f"{subject.layout.name} {subject.size} {subject.neutral}\n".encode())
        _hash_arrays(h, subject.standard, subject.neutral_image, subject.mask, subject.blend_weight)
        for e in subject.examples:
            h.update(f"{e.name} {e.role}\n".encode())
            _hash_arrays(h, e.points, e.texture)
    return h.hexdigest()[:length]


def map_shot(subject, track, out, settings=DEFAULTS, frames=None, smooth=0.0, texture_dir=None, subject_path=None,
             driver_path=None, progress=None, frame_hook=None, repair=True, mesh=False, texture_format="png",
             run=None, workers=None):
    """Map a driver onto a subject and write the shot stage (or one chunk of it).

    At most ``2 * workers + 2`` frames' images are held at a time: ``workers + 1`` being
    synthesized or waiting to be written, and ``workers + 1`` whose textures
    :class:`usdexpr.io.shot.ShotWriter` is still making and encoding on its writer threads.

    Parameters
    ----------
    subject : Subject
        With textures.
    track : usdexpr.io.trackers.Track
        From :func:`usdexpr.io.driver.read_driver`.
    out : str or Path
        The shot stage; with ``frames`` the chunk :func:`usdexpr.io.shot.chunk_path` ``(out, A, B)``.
    settings : SynthesisSettings
        The synthesis method, locality, interpolation, and how a tracked
        subset is completed (inference, prior_noise, iterations, tolerance).
    frames : None, (int, int) tuple or iterable of int
        The frames to map (:func:`frame_selection`); given, the stage is a chunk named after
        the first and last of them, holding only those frames.
    smooth : float
        Gaussian sigma in frames (sec. 14.1); 0 = none.
    texture_dir : str or Path or None
    subject_path, driver_path : str or Path or None
        Recorded in the stage; ``subject_path`` also names the subject in errors.
    progress : callable or None
        Wraps the frame iterator (e.g. ``lambda it, n: tqdm(it, total=n)``).
    frame_hook : callable or None
        ``frame_hook(frame_number, points, synthesis_result, mapping_row) -> dict`` with any
        of ``head_xform`` (4, 4), ``mesh_points`` (V, 3), ``mesh_normals`` (V, 3)
        passed to :meth:`usdexpr.io.shot.ShotWriter.write_frame` (e.g. :func:`head_pose_hook`).
    repair : bool
        Repair folded triangles of the mapped geometry (:func:`repair_folds`).
    mesh : bool
        Write the deforming face as UsdSkel blend shapes (the region-weighted
        mesh synthesis of sec. 9, :func:`usdexpr.core.blendshapes.mesh_blend_shapes`):
        the shapes once, one weight vector per frame. Needs a subject built
        with meshes.
    texture_format : {'png', 'exr'}
        Per-frame textures as 8-bit sRGB PNG or half-float linear EXR
        (:data:`usdexpr.io.shot.TEXTURE_FORMATS`), recorded in the stage.
    run : str or None
        The run's name, the textures' folder ``STEM.RUN``; default :func:`run_id` of the inputs
        (a ``frame_hook`` that changes the mesh points should pass its own).
    workers : int or None
        Frames synthesized at once on threads, and textures made and encoded at once
        (default :func:`default_workers`); 1 does everything on the calling thread but the
        texture files, which one writer thread makes. The output is the same byte for byte
        whatever the count. Run numpy's OpenBLAS on one thread (``OPENBLAS_NUM_THREADS=1``
        before numpy is imported, as the ``usdexpr`` command does): its threads wait for cores
        the frame threads hold.

    Returns
    -------
    dict
        ``path``, ``frames`` (count), ``first``, ``last``, ``folded_frames``
        (frames whose mapped geometry had a folded non-collapsible triangle,
        before repair), ``left_folded`` (frames still folded as written),
        ``scale``, ``rotation_deg``, ``propagated`` (bool), ``seconds``, ``textures`` (the folder of
        this run's textures, :meth:`usdexpr.io.shot.ShotWriter.run_folder`).

    The stage is one transaction: an interrupted or failed call leaves the
    previous stage at that path, and every file it uses, as it was, and no
    file of its own.
    """
    t0 = time.perf_counter()
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"--workers {workers}: valid: 1 or more threads")
    check_compatible(subject, track)
    sel = frame_selection(track, frames)
    lay = subject.layout
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    first, last = int(nums[sel[0]]), int(nums[sel[-1]])
    path = chunk_path(out, first, last) if frames is not None else Path(out)
    if run is None:
        run = run_id(subject, track, settings, frames, smooth, subject_path, repair, mesh, texture_format)
    mapping = prepare_mapping(subject, track, smooth)
    completer = None
    if not mapping.full_set:
        completer = Completer(subject, settings, source=subject_path or "the subject")
        completer.prepare()
    # frames on threads of their own: each frame's work on its thread (fewer hand-offs, the same pixels)
    syn = subject_synthesizer(subject, settings, threads=1 if workers > 1 else None)
    face_mesh, camera = subject_mesh(subject)
    synth3d = shapes = None
    if mesh:
        synth3d, shapes = subject_blend_shapes(subject, face_mesh, subject_path)
    ref = lay.with_margin(np.asarray(subject.standard, dtype=np.float64))
    collapsible = set(np.asarray(lay.collapsible, dtype=np.int64).tolist())
    writer = ShotWriter(path, subject.size, track.fps, (first, last), [r.name for r in lay.regions],
                        syn.example_names, texture_dir=texture_dir, camera=camera, mesh=face_mesh,
                        subject=subject_path, driver=driver_path,
                        chunk=(first, last) if frames is not None else None, blend_shapes=shapes,
                        data_path=shot_data_path(out), texture_format=texture_format, run=run,
                        texture_workers=workers)
    it = progress(sel, len(sel)) if progress is not None else sel
    res = mapping.result
    try:
        folded_frames, left_folded = _write_frames(writer, it, sel, mapping, track, nums, completer, lay, ref,
                                                   collapsible, repair, syn, settings, frame_hook, synth3d, shapes,
                                                   workers)
        writer.close()
    finally:
        writer.abort()   # nothing after a close; after a failure or an interrupt, what the run staged goes
    return {"path": path, "frames": len(sel), "first": first, "last": last, "folded_frames": folded_frames,
            "left_folded": left_folded, "textures": writer.run_folder(),
            "scale": res.scale, "rotation_deg": float(np.degrees(res.rotation)), "propagated": not mapping.full_set,
            "seconds": time.perf_counter() - t0}


def default_workers():
    """The frames :func:`map_shot` synthesizes at once by default: the CPU cores, at most 4 (int >= 1)."""
    return max(1, min(4, os.cpu_count() or 1))


def _write_frames(writer, it, sel, mapping, track, nums, completer, lay, ref, collapsible, repair, syn, settings,
                  frame_hook, synth3d, shapes, workers):
    """Complete, repair, synthesize and write every frame of ``it``; returns the counts of frames that
    folded as mapped and that are still folded as written.

    With ``workers`` > 1, frames are completed, repaired and synthesized on that many threads (numpy and
    OpenCV release the GIL), at most ``workers + 1`` frames ahead of the one written; the frame hook,
    the blend-shape weights and the writer see every frame in order on the calling thread, so the
    output does not depend on ``workers``.
    """
    res = mapping.result
    folded_frames = left_folded = 0

    def frame(f):
        pts = complete_frame(mapping, track.indices, f, completer)
        pts, folded, still = repair_folds(pts, mapping.neutral, lay, ref, collapsible, repair)
        return pts, folded, still, syn.synthesize(pts, method=settings.method)

    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="usdexpr-map") if workers > 1 else None
    ahead, pending = iter(sel), deque()
    try:
        for f in it:
            if pool is None:
                done = frame(f)
            else:
                while len(pending) <= workers:
                    g = next(ahead, None)
                    if g is None:
                        break
                    pending.append((g, pool.submit(frame, g)))
                g, fut = pending.popleft()
                if g != f:
                    raise RuntimeError(f"frame {g} synthesized for frame {f}; the progress wrapper must yield "
                                       "the frames it is given, in order")
                done = fut.result()
            pts, folded, still, out_res = done
            folded_frames += folded
            left_folded += still
            extra = dict(frame_hook(int(nums[f]), pts, out_res, f) or {}) if frame_hook is not None else {}
            if shapes is not None:
                extra["blend_shape_weights"] = blend_shape_weights(synth3d, shapes, out_res.weights,
                                                                   out_res.example_names)
            writer.write_frame(int(nums[f]), out_res.image, pts, out_res.weights, res.similarity[f],
                               subject_similarity=mapping.subject_similarity(f), **extra)
            del out_res, done
    finally:
        if pool is not None:
            for _, fut in pending:
                fut.cancel()
            pool.shutdown(wait=True)   # a frame being synthesized finishes (well under a second)
    return folded_frames, left_folded

"""Driver stages: a performer's tracked points as time-sampled USD.

Layout of a driver stage (``usdexpr import-curves`` writes it)::

    #usda 1.0  (defaultPrim = "Driver", timeCodesPerSecond = fps,
                startTimeCode = first frame, endTimeCode = last frame)
    def Scope "Driver" (apiSchemas = ["ExprDriverAPI"])
        string expr:layoutName              layout the indices refer to (the subject's)
        uniform string expr:sourceLayout    layout of the tracker's own rows
        int[]  expr:indices                 layout index of each tracked row
        float2[]       expr:points          time-sampled tracked points (pixels)
        float3[]       expr:points3d        time-sampled, only when the source is 3D
        bool[]         expr:filled          time-sampled: which rows were interpolated
        float2[] expr:neutralPoints         the performer's neutral (same rows)
        int    expr:neutralFrame            its frame (time code)
        int    expr:filledFrames            frames with at least one interpolated point
        uniform token  expr:neutralChoice   "given" or "auto" (see core.mapping.auto_neutral_frame)
        uniform int    expr:lostFrames, expr:lostPoints   what fill_lost interpolated
        uniform string expr:source          the file it was imported from

The stage is a readable text layer (``driver.usda``, with ``assetInfo`` on
``/Driver``) over ``driver.data.usdc``, a crate layer holding every time
sample and every array of more than 64 values.

Time codes are the source's frame numbers (1-based when it has none).
The ExprDriverAPI properties (``schemas/``) are the schema's; the rest are
custom attributes in the same ``expr:`` namespace.
"""

from pathlib import Path

import numpy as np

from ..errors import InputError, StageError
from .points import check_fps
from .crate import export_with_data
from .stages import open_stage, set_stage_units
from .trackers import USD_EXTENSIONS, Track, fill_lost, read_track, to_layout, with_overrides

PRIM = "/Driver"

#: Applied API schema of driver prims (``schemas/``); applied when the plugin is registered.
DRIVER_API = "ExprDriverAPI"

#: The properties ExprDriverAPI defines (the rest are custom attributes).
SCHEMA_PROPERTIES = ("expr:layoutName", "expr:indices", "expr:points", "expr:neutralPoints",
                     "expr:neutralFrame", "expr:filledFrames")

__all__ = ["write_driver", "read_driver", "read_driving_sequence", "import_curves", "describe_driver",
           "check_driver", "PRIM"]


def _apply_schema(prim):
    from pxr import Usd

    reg = Usd.SchemaRegistry()
    if reg.FindAppliedAPIPrimDefinition(DRIVER_API) is None:
        return None
    prim.ApplyAPI(DRIVER_API)
    return DRIVER_API


def write_driver(path, track, neutral_frame, neutral_choice="given"):
    """Write ``track`` (filled, re-indexed to its layout) as a driver stage, atomically.

    Parameters
    ----------
    path : str or Path
        ``.usda`` / ``.usdc`` / ``.usd``.
    track : usdexpr.io.trackers.Track
        Finite frames (after :func:`usdexpr.io.trackers.fill_lost`), ``layout`` set.
    neutral_frame : int
        0-based index into ``track.frames`` of the performer's neutral.
    neutral_choice : {'given', 'auto'}
    """
    from pxr import Sdf, Usd, Vt

    path = Path(path)
    if not np.isfinite(track.frames).all():
        raise InputError(f"{track.source}: the driver needs finite points; fill lost frames first")
    F = track.n_frames
    if not 0 <= neutral_frame < F:
        raise InputError(f"neutral frame index {neutral_frame} is outside the {F} frames")
    nums = [int(n) for n in track.frame_numbers]
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    check_fps(track.fps, f"{track.source}: fps")
    stage.SetTimeCodesPerSecond(float(track.fps))
    stage.SetFramesPerSecond(float(track.fps))
    stage.SetStartTimeCode(nums[0])
    stage.SetEndTimeCode(nums[-1])
    # the points are pixels, not scene units; the metadata is set so that generic USD validators pass
    set_stage_units(stage)
    prim = stage.DefinePrim(PRIM, "Scope")
    stage.SetDefaultPrim(prim)
    applied = _apply_schema(prim)
    U = Sdf.VariabilityUniform

    def attr(name, tname, value=None, uniform=True):
        # properties of the ExprDriverAPI schema are created as its (varying, non-custom) properties
        in_schema = applied is not None and name in SCHEMA_PROPERTIES
        a = prim.CreateAttribute(name, tname, custom=not in_schema,
                                 variability=U if uniform and not in_schema else Sdf.VariabilityVarying)
        if value is not None:
            a.Set(value)
        return a

    fill = track.filled if track.filled is not None else np.zeros(track.frames.shape[:2], bool)
    attr("expr:layoutName", Sdf.ValueTypeNames.String, track.layout or "")
    attr("expr:sourceLayout", Sdf.ValueTypeNames.String, track.source_layout or "")
    attr("expr:indices", Sdf.ValueTypeNames.IntArray, Vt.IntArray([int(i) for i in track.indices]))
    attr("expr:neutralPoints", Sdf.ValueTypeNames.Float2Array,
         Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(track.frames[neutral_frame, :, :2], dtype=np.float32)))
    attr("expr:neutralFrame", Sdf.ValueTypeNames.Int, nums[neutral_frame])
    attr("expr:neutralChoice", Sdf.ValueTypeNames.Token, neutral_choice)
    attr("expr:filledFrames", Sdf.ValueTypeNames.Int, int(fill.any(axis=1).sum()))
    attr("expr:lostFrames", Sdf.ValueTypeNames.Int, int(track.lost_frames))
    attr("expr:lostPoints", Sdf.ValueTypeNames.Int, int(track.lost_points))
    attr("expr:source", Sdf.ValueTypeNames.String, Path(track.source).name)
    pts = attr("expr:points", Sdf.ValueTypeNames.Float2Array, uniform=False)
    p3 = attr("expr:points3d", Sdf.ValueTypeNames.Float3Array, uniform=False) if track.frames.shape[2] == 3 else None
    filled = attr("expr:filled", Sdf.ValueTypeNames.BoolArray, uniform=False)
    with Sdf.ChangeBlock():
        for f, t in enumerate(nums):
            pts.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(track.frames[f, :, :2], dtype=np.float32)),
                    Usd.TimeCode(t))
            if p3 is not None:
                p3.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(track.frames[f], dtype=np.float32)),
                       Usd.TimeCode(t))
            filled.Set(Vt.BoolArray([bool(v) for v in fill[f]]), Usd.TimeCode(t))
    export_with_data(layer, path, "driver stage", asset_name=path.stem)
    return path


def _open(path):
    return open_stage(path, "driver stage")


def read_driver(path, require_neutral=True):
    """Read a driver stage.

    Returns
    -------
    usdexpr.io.trackers.Track
        ``frames`` (F, k, 2) float64 (or 3 when ``expr:points3d`` exists),
        ``indices``, ``layout``, ``fps``, ``frame_numbers``, ``neutral_points``
        (k, 2), ``neutral_frame``, ``lost_frames``, ``lost_points``, ``filled``.

    Raises
    ------
    StageError
        No ``/Driver`` prim (or defaultPrim), no points, or (with
        ``require_neutral``) no neutral points.
    """
    from pxr import Usd

    path = Path(path)
    stage = _open(path)
    prim = stage.GetDefaultPrim() or stage.GetPrimAtPath(PRIM)
    if not prim or not prim.GetAttribute("expr:points"):
        raise StageError(f"{path}: not a driver stage (no {PRIM} prim with expr:points); "
                         "make one with `usdexpr import-curves`")
    pa = prim.GetAttribute("expr:points")
    times = [int(round(t)) for t in pa.GetTimeSamples()]
    if not times:
        raise StageError(f"{path}: {prim.GetPath()}.expr:points has no time samples; the driver has no frames")
    ind = prim.GetAttribute("expr:indices")
    if not ind or ind.Get() is None:
        raise StageError(f"{path}: {prim.GetPath()} has no expr:indices")
    indices = np.array(ind.Get(), dtype=np.int64)
    p3 = prim.GetAttribute("expr:points3d")
    use3 = bool(p3) and bool(p3.GetTimeSamples())
    src = p3 if use3 else pa
    frames = np.array([np.asarray(src.Get(Usd.TimeCode(t)), dtype=np.float64) for t in times])
    k = len(indices)
    if frames.ndim != 3 or frames.shape[1] != k:
        raise StageError(f"{path}: expr:points samples do not all have {k} points (the length of expr:indices)")
    filled = prim.GetAttribute("expr:filled")
    fill = None
    if filled and filled.GetTimeSamples():
        fill = np.array([np.asarray(filled.Get(Usd.TimeCode(t)), dtype=bool) for t in times])
    na = prim.GetAttribute("expr:neutralPoints")
    neutral = None if not na or na.Get() is None or len(na.Get()) == 0 else np.array(na.Get(), dtype=np.float64)
    if neutral is None and require_neutral:
        raise StageError(f"{path}: the driver has no performer neutral (expr:neutralPoints); re-import it with "
                         "`usdexpr import-curves SOURCE --neutral-frame K`")
    if neutral is not None and neutral.shape != (k, 2):
        raise StageError(f"{path}: expr:neutralPoints has shape {neutral.shape}, expected ({k}, 2)")

    def get(name, default=None):
        a = prim.GetAttribute(name)
        v = a.Get() if a else None
        return default if v is None else v

    if not np.isfinite(frames).all():
        raise StageError(f"{path}: expr:points has NaN or infinite values; re-import the driver")
    fps = check_fps(stage.GetTimeCodesPerSecond(), f"{path}: timeCodesPerSecond")
    return Track(frames=frames, indices=indices, fps=fps,
                 frame_numbers=np.array(times, dtype=np.int64), source_layout=get("expr:sourceLayout") or None,
                 layout=get("expr:layoutName") or get("expr:layout") or None, source=str(path), fps_given=True,
                 lost_frames=int(get("expr:lostFrames", 0)), lost_points=int(get("expr:lostPoints", 0)),
                 filled=fill, neutral_points=neutral,
                 neutral_frame=None if get("expr:neutralFrame") is None else int(get("expr:neutralFrame")),
                 extra={"neutral_choice": get("expr:neutralChoice")})


def read_driving_sequence(source, fps=None, source_layout=None):
    """Read a driver stage or anything :func:`usdexpr.io.trackers.read_track` reads.

    Parameters
    ----------
    source : str or Path
        A USD driver stage (``.usda``, ``.usdc``, ``.usd``), a folder of
        per-frame points files, ``.npy``, OpenFace ``.csv`` or JSON sequence.
    fps : float or None
        Overrides the source's frame rate.
    source_layout : str or None
        The layout the source's rows are numbered in, for sources that do not say.

    Returns
    -------
    usdexpr.io.trackers.Track
    """
    path = Path(source)
    if path.exists() and not path.is_dir() and path.suffix.lower() in USD_EXTENSIONS:
        return with_overrides(read_driver(path), path, fps=fps, source_layout=source_layout)
    return read_track(source, fps=fps, source_layout=source_layout)


def describe_driver(path):
    """A short human description of a driver stage (list of str lines), for ``usdexpr inspect``."""
    t = read_driver(path, require_neutral=False)
    lines = [
        f"driver stage {path}",
        f"  layout: {t.layout} (tracked from {t.source_layout or t.layout})",
        f"  tracked points: {len(t.indices)}  indices: {' '.join(str(int(i)) for i in t.indices[:20])}"
        + (" ..." if len(t.indices) > 20 else ""),
        f"  frames: {t.n_frames} ({int(t.frame_numbers[0])}-{int(t.frame_numbers[-1])}) at {t.fps:g} fps",
        f"  dimension: {t.frames.shape[2]}D",
        f"  lost and interpolated: {t.lost_frames} frames, {t.lost_points} point samples",
    ]
    if t.neutral_points is None:
        lines.append("  neutral: MISSING")
    else:
        lines.append(f"  neutral: frame {t.neutral_frame} ({t.extra.get('neutral_choice') or 'given'})")
    return lines


def check_driver(path, layout=None):
    """Validate a driver stage; collect findings rather than stop at the first.

    Parameters
    ----------
    path : str or Path
    layout : Layout or None
        When given, the indices must exist in it and its name must match.

    Returns
    -------
    list of (severity, message)
        severity is "error" or "warning"; empty when the driver is valid.
    """
    from pxr import Usd

    out = []
    try:
        t = read_driver(path, require_neutral=False)
    except (StageError, InputError) as exc:
        return [("error", str(exc))]
    stage = Usd.Stage.Open(str(path))
    if t.neutral_points is None:
        out.append(("error", f"{path}: no performer neutral (expr:neutralPoints)"))
    if not np.isfinite(t.frames).all():
        out.append(("error", f"{path}: expr:points has NaN or infinite values"))
    if len(set(t.indices.tolist())) != len(t.indices):
        out.append(("error", f"{path}: expr:indices repeats a point"))
    if (t.indices < 0).any():
        out.append(("error", f"{path}: expr:indices has negative values"))
    if not t.layout:
        out.append(("warning", f"{path}: expr:layout is empty; the driver does not say which layout it drives"))
    if layout is not None:
        if t.layout and t.layout != layout.name:
            out.append(("error", f"{path}: driver layout {t.layout!r} is not {layout.name!r}"))
        if (t.indices >= layout.n).any():
            out.append(("error", f"{path}: expr:indices go up to {int(t.indices.max())}, layout "
                                 f"{layout.name!r} has {layout.n} points"))
    if stage.GetStartTimeCode() != t.frame_numbers[0] or stage.GetEndTimeCode() != t.frame_numbers[-1]:
        out.append(("warning", f"{path}: startTimeCode/endTimeCode ({stage.GetStartTimeCode():g}-"
                               f"{stage.GetEndTimeCode():g}) differ from the sampled frames "
                               f"({t.frame_numbers[0]}-{t.frame_numbers[-1]})"))
    gaps = np.flatnonzero(np.diff(t.frame_numbers) != 1)
    if len(gaps):
        out.append(("warning", f"{path}: frames are not consecutive after frame {int(t.frame_numbers[gaps[0]])}"))
    if t.n_frames and t.lost_frames > 0.5 * t.n_frames:
        out.append(("warning", f"{path}: {t.lost_frames} of {t.n_frames} frames were interpolated"))
    return out


def import_curves(source, layout, out, fps=None, neutral_frame=None, source_layout=None):
    """Read any driving sequence, re-index it into ``layout``, fill lost samples, write a driver stage.

    Parameters
    ----------
    source : str or Path
        Anything :func:`read_driving_sequence` reads.
    layout : Layout
        The layout the driver drives (the subject's).
    out : str or Path
        Driver stage to write (atomically).
    fps : float or None
        Overrides the source's frame rate.
    neutral_frame : int or None
        Frame number (time code: the source's own numbering, 1 = the first
        frame for sources without numbers) of the performer's neutral. None
        chooses it automatically (:func:`usdexpr.core.mapping.auto_neutral_frame`
        on the tracked stable points, among the frames with no lost point).
    source_layout : str or None
        Layout of the source's rows when the file does not say.

    Returns
    -------
    dict
        ``frames``, ``points``, ``lost_frames``, ``lost_points``, ``fps``,
        ``fps_given``, ``neutral_frame``, ``neutral_choice``, ``source_layout``.
    """
    from ..core.mapping import auto_neutral_frame, stable_rows

    track = read_driving_sequence(source, fps=fps, source_layout=source_layout)
    track = to_layout(track, layout)
    track = fill_lost(track)
    nums = [int(n) for n in track.frame_numbers]
    if neutral_frame is None:
        clean = None if track.filled is None else ~track.filled.any(axis=1)
        idx = auto_neutral_frame(track.frames, stable_rows(track.indices, layout.stable), candidates=clean)
        choice = "auto"
    else:
        if int(neutral_frame) not in nums:
            raise InputError(f"{source}: --neutral-frame {neutral_frame} is not a frame of the sequence; "
                             f"valid: {nums[0]}..{nums[-1]}")
        idx = nums.index(int(neutral_frame))
        if track.filled is not None and track.filled[idx].any():
            raise InputError(f"{source}: neutral frame {neutral_frame} was lost by the tracker "
                             f"({int(track.filled[idx].sum())} points interpolated); choose a tracked frame")
        choice = "given"
    write_driver(out, track, idx, choice)
    return {"frames": track.n_frames, "points": len(track.indices), "lost_frames": track.lost_frames,
            "lost_points": track.lost_points, "fps": track.fps, "fps_given": track.fps_given,
            "neutral_frame": nums[idx], "neutral_choice": choice, "source_layout": track.source_layout,
            "first": nums[0], "last": nums[-1]}

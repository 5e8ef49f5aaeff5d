"""The structure of any USD stage as plain data: prims, attributes, frame range, layers, assets.

:func:`stage_structure` is what ``usdexpr inspect --json`` adds for every kind
of stage (subject, driver, shot): it reads only the composed stage and its
layer stack, never the pixels of the assets it names.
"""

from pathlib import Path

from .stages import open_stage

__all__ = ["stage_structure"]


def _value_summary(value):
    """A JSON-safe short form of an attribute's default value (None for arrays and matrices)."""
    if value is None:
        return None
    if isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "path") and hasattr(value, "resolvedPath"):  # Sdf.AssetPath
        return value.path
    try:
        n = len(value)
    except TypeError:
        return str(value)
    if n <= 4 and all(isinstance(v, (int, float)) for v in value):
        return [v for v in value]
    return None


def stage_structure(path):
    """Prims, attributes, time range, layers and assets of the stage at ``path``.

    Returns
    -------
    dict
        ``path``; ``default_prim``; ``time``: ``{"start", "end", "fps"}`` (None
        without an authored range); ``layers``: the root layer stack's files
        and every value-clip layer (``{"path", "role"}``, role ``root``,
        ``sublayer`` or ``clip``); ``prims``: ``[{"path", "type", "schemas",
        "kind", "attributes": [{"name", "type", "time_samples", "value"}]}]``
        (``value`` the default for short values, else None); ``assets``:
        ``{"count", "missing", "first", "last"}`` over every distinct asset path
        any attribute holds at any time, resolved (``missing`` lists those
        that are not files, at most 20).
    """
    from pxr import Usd

    path = Path(path)
    stage = open_stage(path)
    root = stage.GetRootLayer()
    layers = [{"path": root.realPath or root.identifier, "role": "root"}]
    for layer in stage.GetLayerStack(includeSessionLayers=False)[1:]:
        layers.append({"path": layer.realPath or layer.identifier, "role": "sublayer"})
    prims, assets = [], set()
    clip_layers = []
    for prim in stage.Traverse():
        clips = Usd.ClipsAPI(prim).GetClips()
        for clip_set in clips.values():
            for a in clip_set.get("assetPaths", []):
                resolved = a.resolvedPath or str((path.parent / a.path).resolve())
                if resolved not in clip_layers:
                    clip_layers.append(resolved)
        attrs = []
        for attr in prim.GetAttributes():
            n = attr.GetNumTimeSamples()
            tname = str(attr.GetTypeName())
            if tname.startswith("asset"):
                times = attr.GetTimeSamples() if n else [Usd.TimeCode.Default()]
                for t in times:
                    value = attr.Get(t)
                    for v in (value if tname.endswith("[]") and value is not None else [value]):
                        if v is not None and v.path:
                            assets.add(v.resolvedPath or str((path.parent / v.path).resolve()))
            attrs.append({"name": attr.GetName(), "type": tname, "time_samples": int(n),
                          "value": None if n else _value_summary(attr.Get())})
        prims.append({"path": str(prim.GetPath()), "type": str(prim.GetTypeName()),
                      "schemas": list(prim.GetAppliedSchemas()), "kind": Usd.ModelAPI(prim).GetKind() or None,
                      "attributes": attrs})
    layers += [{"path": p, "role": "clip"} for p in clip_layers]
    assets = sorted(assets)
    time = None
    if stage.HasAuthoredTimeCodeRange():
        time = {"start": stage.GetStartTimeCode(), "end": stage.GetEndTimeCode(),
                "fps": stage.GetTimeCodesPerSecond()}
    default = stage.GetDefaultPrim()
    return {"path": str(path), "default_prim": str(default.GetPath()) if default else None, "time": time,
            "layers": layers, "prims": prims,
            "assets": {"count": len(assets), "missing": [a for a in assets if not Path(a).is_file()][:20],
                       "first": assets[0] if assets else None, "last": assets[-1] if assets else None}}

"""Small helpers for reading and authoring the attributes of usdexpr's USD prims.

Shared by the subject asset's reader and writer (:mod:`usdexpr.io.subject`)
and the validators (:mod:`usdexpr.io.validation`).
"""

from pathlib import Path

import numpy as np

from ..errors import StageError

__all__ = ["get", "ints", "asset_path", "authored_asset", "stage_folder", "expr_name", "prim_name", "to_vt",
           "set_attr"]


def get(prim, name, default=None):
    """The authored value of attribute ``name`` of ``prim``, or ``default`` when it has none."""
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return default
    return attr.Get()


def ints(prim, name):
    """An int array attribute as ``(k,) int64`` (empty when not authored)."""
    v = get(prim, name)
    return np.zeros(0, np.int64) if v is None else np.asarray(v, dtype=np.int64).reshape(-1)


def authored_asset(prim, name, base):
    """An asset attribute's authored path and the file it resolves to.

    Parameters
    ----------
    prim : Usd.Prim
    name : str
    base : Path
        Folder an unresolved relative path is taken from (the stage's folder).

    Returns
    -------
    (str, Path) or (None, None)
        ``(None, None)`` when the attribute is not authored or empty.
    """
    v = get(prim, name)
    if v is None or not v.path:
        return None, None
    return v.path, (Path(v.resolvedPath) if v.resolvedPath else base / v.path)


def asset_path(prim, name, base):
    """The file an asset attribute resolves to (see :func:`authored_asset`), or None."""
    return authored_asset(prim, name, base)[1]


def stage_folder(stage):
    """The folder of a stage's root layer, ``Path``."""
    return Path(stage.GetRootLayer().realPath).parent


def expr_name(prim):
    """The name a prim stands for: its ``exprName`` custom data (names that are not valid prim names) or its own."""
    return prim.GetCustomDataByKey("exprName") or prim.GetName()


def prim_name(name):
    """``name`` made a valid USD prim name (``Tf.MakeValidIdentifier``)."""
    from pxr import Tf

    return Tf.MakeValidIdentifier(name)


def to_vt(kind, arr):
    """``arr`` as the Vt array of ``kind``.

    Parameters
    ----------
    kind : {'int', 'int3', 'double', 'double2', 'double3', 'string', 'token'}
    arr : array_like
        Flattened (``int``, ``double``) or reshaped to rows of 2 or 3 values.
    """
    from pxr import Vt

    arr = np.ascontiguousarray(arr)
    return {"int": lambda: Vt.IntArray.FromNumpy(arr.astype(np.int32).reshape(-1)),
            "int3": lambda: Vt.Vec3iArray.FromNumpy(arr.astype(np.int32).reshape(-1, 3)),
            "double": lambda: Vt.DoubleArray.FromNumpy(arr.astype(np.float64).reshape(-1)),
            "double2": lambda: Vt.Vec2dArray.FromNumpy(arr.astype(np.float64).reshape(-1, 2)),
            "double3": lambda: Vt.Vec3dArray.FromNumpy(arr.astype(np.float64).reshape(-1, 3)),
            "string": lambda: Vt.StringArray(list(arr)),
            "token": lambda: Vt.TokenArray(list(arr))}[kind]()


def set_attr(prim, name, value):
    """Set schema attribute ``name`` of ``prim``; a :class:`StageError` when the schema does not define it."""
    attr = prim.GetAttribute(name)
    if not attr:
        raise StageError(f"schema attribute {name} is missing on {prim.GetPath()}: is the usdExpr plugin registered?")
    attr.Set(value)

"""Bulk data in crate layers: a readable ``.usda`` top layer over a binary ``.usdc`` data layer.

Text layers are for people; large arrays and time samples are read much
faster from crate (NVIDIA's Asset Validator fails a ``.usda`` that holds an
array of more than :data:`ARRAY_LIMIT` values or an attribute with more than
:data:`TIME_SAMPLE_LIMIT` time samples). :func:`move_bulk` moves exactly
those opinions of a layer into another layer at the same paths (as ``over``
specs), leaving each attribute's declaration (type, variability, metadata)
in the top layer, and :func:`export_with_data` writes the pair: the data
layer first, then the top layer that sublayers it, each atomically.
"""

import hashlib
from pathlib import Path

from .stages import export_layer

__all__ = ["ARRAY_LIMIT", "TIME_SAMPLE_LIMIT", "data_path", "move_bulk", "export_with_data", "is_bulk",
           "content_version", "set_asset_info", "timed_like"]

#: Arrays longer than this go to the crate layer (the Asset Validator's limit for text layers).
ARRAY_LIMIT = 64

#: Attributes with more time samples than this go to the crate layer (the Asset Validator's limit).
TIME_SAMPLE_LIMIT = 4


def data_path(path, role="data"):
    """``subject.usda`` -> ``subject.data.usdc``: the crate layer beside a text stage (``role`` names it)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.{role}.usdc")


def _long(value):
    try:
        return len(value) > ARRAY_LIMIT
    except TypeError:
        return False


def is_bulk(layer, spec, all_samples=False):
    """Whether an ``Sdf.AttributeSpec`` of ``layer`` holds bulk data.

    Bulk: an array default longer than :data:`ARRAY_LIMIT`, more than
    :data:`TIME_SAMPLE_LIMIT` time samples, or a long array among them; with
    ``all_samples`` any time sample at all.
    """
    n = layer.GetNumTimeSamplesForPath(spec.path)
    if n and (all_samples or n > TIME_SAMPLE_LIMIT):
        return True
    if spec.HasDefaultValue() and _long(spec.default):
        return True
    return any(_long(layer.QueryTimeSample(spec.path, t)) for t in layer.ListTimeSamplesForPath(spec.path))


def _attribute_specs(layer):
    """Every attribute spec of ``layer``, prims in namespace order (pre-order, ``nameChildren`` order), so
    a layer that receives them in this order lists its prims as ``layer`` does (the composed children's
    order follows every layer's)."""
    found = []

    def walk(prim):
        found.extend(prim.attributes)
        for child in prim.nameChildren:
            walk(child)

    for prim in layer.rootPrims:
        walk(prim)
    return found


def move_bulk(layer, data, all_samples=False):
    """Move the bulk values of ``layer`` (see :func:`is_bulk`) into ``data``; returns how many attributes moved.

    Each moved attribute keeps its declaration in ``layer`` (type, custom,
    variability, metadata such as ``interpolation``) without a value; ``data``
    gets an ``over`` of every prim of ``layer`` (in its order, so that the
    composed children keep their order) and the attribute with its default and
    every time sample. Attributes already in ``data`` are overwritten.
    """
    from pxr import Sdf

    specs = [spec for spec in _attribute_specs(layer) if is_bulk(layer, spec, all_samples)]
    if specs:
        # an over for every prim, in the layer's order: the composed children keep that order
        def walk(prim):
            if data.GetPrimAtPath(prim.path) is None:
                Sdf.CreatePrimInLayer(data, prim.path)
            for child in prim.nameChildren:
                walk(child)

        for prim in layer.rootPrims:
            walk(prim)
    moved = 0
    for spec in specs:
        prim_path = spec.path.GetPrimPath()
        owner = data.GetPrimAtPath(prim_path) or Sdf.CreatePrimInLayer(data, prim_path)
        target = data.GetAttributeAtPath(spec.path)
        if target is None:
            target = Sdf.AttributeSpec(owner, spec.name, spec.typeName, spec.variability, spec.custom)
        if spec.HasDefaultValue():
            target.default = spec.default
            spec.ClearDefaultValue()
        for t in layer.ListTimeSamplesForPath(spec.path):
            data.SetTimeSample(spec.path, t, layer.QueryTimeSample(spec.path, t))
            layer.EraseTimeSample(spec.path, t)
        moved += 1
    return moved


def timed_like(data, layer):
    """Give ``data`` the time codes per second (and frames per second) of ``layer``; returns ``data``.

    A sublayer whose ``timeCodesPerSecond`` differs from its parent's is retimed by their ratio, so a
    crate layer of time samples must carry the same rate as the text layer over it.
    """
    for key in ("timeCodesPerSecond", "framesPerSecond"):
        if layer.pseudoRoot.HasInfo(key):
            setattr(data, key, getattr(layer, key))
    return data


def content_version(*layers, length=12):
    """A content version of layers: the first ``length`` hex digits of the sha256 of their text.

    Deterministic (the same opinions give the same text), and it changes with any opinion.
    """
    h = hashlib.sha256()
    for layer in layers:
        h.update(layer.ExportToString().encode())
    return h.hexdigest()[:length]


def set_asset_info(layer, name, identifier, version):
    """Author ``assetInfo`` (``name``, ``identifier`` as an asset path, ``version``) on the default prim's spec."""
    from pxr import Sdf

    spec = layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim))
    spec.assetInfo = {"name": str(name), "identifier": Sdf.AssetPath(str(identifier)), "version": str(version)}


def export_with_data(layer, path, what="stage", role="data", asset_name=None, all_samples=True, stage=None):
    """Write ``layer`` to ``path`` with its bulk in a crate layer beside it; returns the files written.

    ``layer`` itself is left as it is (a copy is split and written).

    For a ``.usda`` target, the bulk of ``layer`` (:func:`move_bulk`) is
    written, when there is any, to :func:`data_path` ``(path, role)``, which
    ``layer`` sublayers first (its opinions are weaker than the top layer's,
    so an edit of the top layer still wins). A ``.usdc`` / ``.usd`` target is
    one crate file holding everything. Data first, each atomically.
    ``all_samples`` moves every time-sampled attribute, however few its samples.

    With ``asset_name``, the default prim gets ``assetInfo``: that name, the
    file name as identifier and :func:`content_version` of the data and the
    top layer as version.

    ``stage``: a callable ``target -> path to write`` (:meth:`usdexpr.io.transaction.Transaction.stage`)
    when the files are part of a transaction; the files go to those paths, the
    layers still name each other by their targets.

    Returns
    -------
    list of Path
        The crate layer (when written), then ``path``.
    """
    from pxr import Sdf

    path = Path(path)
    to = stage if stage is not None else (lambda p: p)
    # work on a copy: a stage open on ``layer`` would recompose (and warn about the unwritten sublayer)
    top = Sdf.Layer.CreateAnonymous(".usda")
    top.TransferContent(layer)
    layer = top
    data = timed_like(Sdf.Layer.CreateAnonymous(".usdc"), layer)
    if path.suffix.lower() != ".usda" or not move_bulk(layer, data, all_samples):
        if asset_name is not None:
            set_asset_info(layer, asset_name, f"./{path.name}", content_version(layer))
        export_layer(layer, to(path), what, shown=path)
        return [path]
    dpath = data_path(path, role)
    ref = f"./{dpath.name}"
    subs = [s for s in layer.subLayerPaths if s != ref]
    layer.subLayerPaths.clear()
    for s in [ref] + subs:
        layer.subLayerPaths.append(s)
    if asset_name is not None:
        set_asset_info(layer, asset_name, f"./{path.name}", content_version(data, layer))
    export_layer(data, to(dpath), f"{what}'s {role} layer {dpath.name}", shown=path)
    export_layer(layer, to(path), what, shown=path)
    return [dpath, path]

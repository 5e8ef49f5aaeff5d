"""Opening and writing USD stages with usdexpr's errors; the schema plugin's registration."""

from pathlib import Path

from ..errors import StageError
from .atomic import atomic_path

#: Folder of the codeless schema plugin (``plugInfo.json``, ``generatedSchema.usda``, ``schema.usda``).
SCHEMA_DIR = Path(__file__).resolve().parent.parent.parent / "schemas"


def register_schemas():
    """Register the codeless ``expr:`` schema plugin in :data:`SCHEMA_DIR` with ``Plug.Registry``.

    Runs when :mod:`usdexpr.io` is imported, before any stage is opened, so that
    ``Usd.SchemaRegistry`` knows the ``expr:`` API schemas. Registering again is a
    no-op. Does nothing when ``plugInfo.json`` is missing or usd-core is not
    installed (then no stage can be opened either).

    Returns
    -------
    bool
        True when the plugin folder was handed to ``Plug.Registry``.
    """
    if not (SCHEMA_DIR / "plugInfo.json").is_file():
        return False
    try:
        from pxr import Plug
    except ImportError:
        return False
    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
    return True


def open_stage(path, what="stage"):
    """Open the USD stage at ``path``.

    Parameters
    ----------
    path : str or Path
    what : str
        What the stage should be ("driver stage", "shot stage", ...), named in messages.

    Raises
    ------
    StageError
        When the file does not exist or is not a readable USD stage.
    """
    from pxr import Usd

    path = Path(path)
    if not path.is_file():
        raise StageError(f"{path}: {what} does not exist")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException
        raise StageError(f"{path}: cannot open as a USD {what} ({str(exc).strip().splitlines()[-1]})") from None
    if stage is None:
        raise StageError(f"{path}: cannot open as a USD {what}")
    return stage


def set_stage_units(stage):
    """Author the stage metadata usdexpr writes: Y up, centimetres (``metersPerUnit`` 0.01)."""
    from pxr import UsdGeom

    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)


def export_layer(layer, path, what="stage"):
    """Export ``layer`` to ``path`` atomically (the format follows the extension); returns ``path``.

    Raises
    ------
    StageError
        ``"{path}: cannot write the {what}"`` when USD cannot export the layer.
    """
    with atomic_path(path) as tmp:
        if not layer.Export(str(tmp)):
            raise StageError(f"{path}: cannot write the {what}")
    return path

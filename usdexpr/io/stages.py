"""Opening USD stages with usdexpr's errors."""

from pathlib import Path

from ..errors import StageError
from .atomic import atomic_path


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

"""Opening USD stages with usdexpr's errors."""

from pathlib import Path

from ..errors import StageError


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

"""Opening and writing USD stages with usdexpr's errors; the schema plugin's registration."""

import re
from pathlib import Path

from ..errors import OutputError, StageError
from .atomic import atomic_path

#: Folder of the codeless schema plugin (``plugInfo.json``, ``generatedSchema.usda``, ``schema.usda``),
#: shipped in the package (in the source tree ``usdexpr/schemas`` links to the repository's ``schemas/``).
#: Tools that do not import usdexpr find it through ``PXR_PLUGINPATH_NAME=<this folder>``.
SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"


def register_schemas():
    """Register the codeless ``expr:`` schema plugin in :data:`SCHEMA_DIR` with ``Plug.Registry``.

    Runs when :mod:`usdexpr.io` is imported, before any stage is opened, so that
    ``Usd.SchemaRegistry`` knows the ``expr:`` API schemas. Registering again is a
    no-op. Does nothing when usd-core is not installed (then no stage can be
    opened either).

    Returns
    -------
    bool
        True when the plugin folder was handed to ``Plug.Registry``.

    Raises
    ------
    StageError
        The plugin's ``plugInfo.json`` is missing (a broken installation).
    """
    try:
        from pxr import Plug
    except ImportError:
        return False
    if not (SCHEMA_DIR / "plugInfo.json").is_file():
        raise StageError(f"usdexpr's USD schema plugin is missing: no plugInfo.json in {SCHEMA_DIR}; "
                         "reinstall usdexpr")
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
    if path.is_dir():
        raise StageError(f"{path}: {what} is a folder; valid: a .usda, .usdc or .usd file")
    if not path.is_file():
        raise StageError(f"{path}: {what} does not exist")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException
        raise StageError(f"{path}: cannot open as a USD {what} ({pxr_message(exc, path)}); "
                         "valid: a .usda, .usdc or .usd file USD can read") from None
    if stage is None:
        raise StageError(f"{path}: cannot open as a USD {what}; valid: a .usda, .usdc or .usd file USD can read")
    return stage


#: The message part of one of pxr's "Error in 'FUNCTION' at line N in file F : 'MESSAGE'" lines.
_PXR_MESSAGE = re.compile(r"Error in '[^']*' at line \d+ in file \S+ : '(.*?)'(?=\s*(?:Error in '|\Z))", re.S)


def pxr_message(exc, path=None, tmp=None):
    """The user-facing text of a pxr ``Tf.ErrorException``: its messages without the C++ function names,
    source files and line numbers, one line, repeats dropped; ``tmp`` (a temporary file's name) is
    replaced by ``path``."""
    msgs = []
    found = _PXR_MESSAGE.findall(str(exc)) or [str(exc)]
    for text in found:
        text = " ".join(text.split())
        if not text:
            continue
        if tmp is not None:
            text = text.replace(str(tmp), str(path))
        text = text.replace("@", "")
        if path is not None and text in (f"Failed to open layer {path}", f"Failed to open layer {Path(path).resolve()}"):
            text = "not a readable USD layer"
        if text not in msgs:
            msgs.append(text)
    return "; ".join(msgs) or type(exc).__name__


def set_stage_units(stage):
    """Author the stage metadata usdexpr writes: Y up, centimetres (``metersPerUnit`` 0.01)."""
    from pxr import UsdGeom

    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)


def export_layer(layer, path, what="stage", shown=None):
    """Export ``layer`` to ``path`` atomically (the format follows the extension); returns ``path``.

    ``shown`` is the name errors give the file (default ``path``): the target a
    transaction stages ``path`` for.

    Raises
    ------
    OutputError
        ``"{shown}: cannot write the {what} (REASON)"`` when USD cannot export the layer (no space
        left, no permission); the file that was at ``path`` is unchanged.
    """
    shown = path if shown is None else shown
    with atomic_path(path) as tmp:
        try:
            ok = layer.Export(str(tmp))
        except Exception as exc:  # pxr raises Tf.ErrorException
            raise OutputError(f"{shown}: cannot write the {what} ({pxr_message(exc, shown, tmp)})") from None
        if not ok:
            raise OutputError(f"{shown}: cannot write the {what}")
    return path

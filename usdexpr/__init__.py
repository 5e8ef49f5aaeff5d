"""usdexpr: geometry-driven photorealistic facial expression synthesis for USD.

Importing the package registers the codeless schema plugin in ``schemas/``
with ``Plug.Registry`` so that ``Usd.SchemaRegistry`` knows the ``expr:``
schemas before any stage is opened.
"""

from pathlib import Path as _Path

from .errors import UsdExprError

__version__ = "0.1.0"

#: Folder of the codeless schema plugin (``plugInfo.json``, ``generatedSchema.usda``).
SCHEMA_DIR = _Path(__file__).resolve().parent.parent / "schemas"


def _register_schemas():
    plug_info = SCHEMA_DIR / "plugInfo.json"
    if not plug_info.is_file():
        return
    from pxr import Plug

    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))


_register_schemas()

__all__ = ["UsdExprError", "SCHEMA_DIR", "__version__"]

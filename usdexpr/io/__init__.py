"""File formats: USD stages, images, feature points. Everything that touches disk.

Importing this package registers the codeless ``expr:`` schema plugin, so
every stage that io opens or writes sees the ``expr:`` API schemas in
``Usd.SchemaRegistry``, without loading USD itself: when ``pxr`` is not
imported yet, the plugin folder is added to ``PXR_PLUGINPATH_NAME``, which
USD reads when it loads (a command that never opens a stage, or reads a
subject from its cache, never pays for loading USD); when it is imported
already, :func:`usdexpr.io.stages.register_schemas` registers it at once.
"""

import os
import sys

from .stages import SCHEMA_DIR, register_schemas

if "pxr" in sys.modules:
    register_schemas()
elif os.path.isfile(SCHEMA_DIR / "plugInfo.json"):
    _paths = [p for p in os.environ.get("PXR_PLUGINPATH_NAME", "").split(os.pathsep) if p]
    if str(SCHEMA_DIR) not in _paths:
        os.environ["PXR_PLUGINPATH_NAME"] = os.pathsep.join(_paths + [str(SCHEMA_DIR)])
    del _paths
else:
    register_schemas()  # raises the StageError of a broken installation (no plugInfo.json)

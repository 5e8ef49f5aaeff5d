"""usdexpr: geometry-driven photorealistic facial expression synthesis for USD.

Importing the package needs no USD: the codeless ``expr:`` schema plugin is
registered by :mod:`usdexpr.io` (see :func:`usdexpr.io.stages.register_schemas`),
the layer that opens and writes stages.
"""

from .errors import UsdExprError

__version__ = "0.1.0"

__all__ = ["UsdExprError", "__version__"]

"""File formats: USD stages, images, feature points. Everything that touches disk.

Importing this package registers the codeless ``expr:`` schema plugin
(:func:`usdexpr.io.stages.register_schemas`), so every stage that io opens or
writes sees the ``expr:`` API schemas in ``Usd.SchemaRegistry``.
"""

from .stages import register_schemas

register_schemas()

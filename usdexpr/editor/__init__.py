"""The interactive expression editor (paper sec. 13): ``usdexpr edit``.

- :mod:`.engine`: :class:`~.engine.EditorEngine`, points in -> image, points, weights out.
- :mod:`.propagation_map`: motion propagation as a cached affine map per known set (fast drags).
- :mod:`.session`: per-tab state (history, pins, mirror) and the bounded session store.
- :mod:`.server`: the Flask app (:func:`~.server.create_app`).
- :mod:`.keys`: keying an expression into a shot stage.
"""

"""The interactive expression editor (paper sec. 13): ``usdexpr edit``.

- :mod:`.engine`: :class:`~.engine.EditorEngine`, points in -> image, points, weights out.
- :mod:`.session`: per-tab state (history, pins, mirror) and the bounded session store.
- :mod:`.server`: the Flask app (:func:`~.server.create_app`).
- :mod:`.keys`: keying an expression into a shot stage.
"""

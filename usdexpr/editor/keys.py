"""Key an edited expression into a shot stage at a time code.

The stage is written by :class:`usdexpr.io.shot.ShotWriter`, so it has exactly
the layout ``usdexpr map`` writes and ``usdexpr render`` plays back:
time-sampled ``expr:points`` and ``expr:weights:<region>`` on
``/Shot/Expression``, and the texture file time-sampled on
``/Shot/Looks/Face/Texture.inputs:file`` (``textures/face.NNNN.png``). The
editor is 2D: the face is a card seen by a frontal camera, and the head stays
at the identity pose.

Adding a key reads the stage's existing keys (:func:`usdexpr.io.shot.read_shot`)
and rewrites the whole stage atomically with the new key added (or replaced,
at the same time code). Shots not named ``shot`` keep their textures in
``textures_<shot>/`` so that several shots can share one output folder.
"""

from pathlib import Path

import numpy as np

from ..errors import StageError

#: Frame rate of a new shot stage.
DEFAULT_FPS = 24.0


def texture_folder(stage_path):
    """The texture folder of a shot stage: ``textures`` for ``shot.usda``, else ``textures_<stem>``."""
    stem = Path(stage_path).stem
    return Path(stage_path).parent / ("textures" if stem == "shot" else f"textures_{stem}")


def key_expression(stage_path, time_code, frame, engine, fps=DEFAULT_FPS):
    """Write ``frame`` as the key at ``time_code`` of the shot stage at ``stage_path``.

    Parameters
    ----------
    stage_path : Path
        ``.usda`` file; created when missing, else the key is added to it.
    time_code : int
    frame : usdexpr.editor.engine.Frame
    engine : usdexpr.editor.engine.EditorEngine
        For the layout, the image size and the example names.
    fps : float
        Frame rate of a new stage (an existing stage keeps its own).

    Returns
    -------
    Path of the stage.
    """
    from ..io.images import read_image
    from ..io.shot import ShotWriter, read_shot

    stage_path = Path(stage_path)
    region_names = [r.name for r in engine.layout.regions]
    keys = {}
    if stage_path.exists():
        old = read_shot(stage_path)
        if old["region_names"] != region_names or old["example_names"] != list(engine.example_names):
            raise StageError(f"{stage_path}: is a shot of another subject (regions or examples differ); "
                             "key into a new shot name")
        fps = old["fps"]
        for k, t in enumerate(old["frames"]):
            keys[int(t)] = (lambda path=old["textures"][k]: read_image(path),
                            old["points"][k], {r: old["weights"][r][k] for r in region_names})
    keys[int(time_code)] = (lambda: frame.image, np.asarray(frame.points, dtype=np.float64),
                            {r: np.asarray(frame.weights[r], dtype=np.float64) for r in region_names})
    times = sorted(keys)
    writer = ShotWriter(stage_path, engine.size, fps, (times[0], times[-1]), region_names,
                        list(engine.example_names), texture_dir=texture_folder(stage_path))
    with writer:
        for t in times:
            image, points, weights = keys[t]
            writer.write_frame(t, image(), points, weights, similarity=(1.0, 0.0, 0.0, 0.0))
    return stage_path

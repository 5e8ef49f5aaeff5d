"""``usdexpr map --frames`` with the 3D head pose: only the driver rows the chunk needs are estimated, and
the chunk's head transforms are the whole map's."""

import numpy as np
import pytest


@pytest.mark.slow
def test_a_chunk_estimates_only_the_rows_it_needs_and_writes_the_whole_maps_poses(small_sample, small_subject,
                                                                                  tmp_path, monkeypatch):
    from pxr import Usd

    from usdexpr.cli.main import main
    from usdexpr.core import pose

    counts = []
    estimate = pose.estimate_head_poses

    def counting(seq, *args, **kw):
        counts.append((len(seq), kw.get("count")))
        return estimate(seq, *args, **kw)

    monkeypatch.setattr(pose, "estimate_head_poses", counting)
    drv = tmp_path / "driver.usda"
    assert main(["import-curves", str(small_sample / "performer/tracked40.json"), "--layout", "ict134",
                 "--out", str(drv), "--neutral-frame", "1"]) == 0
    cam = ["--camera", str(small_sample / "meshes/camera.json")]
    common = ["map", "--subject", str(small_subject), "--driver", str(drv), "--progress", "none", *cam]
    assert main([*common, "--out", str(tmp_path / "whole" / "shot.usda"), "--frames", "1-8"]) == 0
    assert main([*common, "--out", str(tmp_path / "part" / "shot.usda"), "--frames", "3-5,7"]) == 0
    frames = counts[0][0]
    assert frames > 8 and counts == [(frames, 8), (frames, 7)]    # up to the last frame mapped (neutral: 1)
    stages = [Usd.Stage.Open(str(tmp_path / "whole" / "shot.1-8.usda")),
              Usd.Stage.Open(str(tmp_path / "part" / "shot.3-7.usda"))]
    whole, part = (s.GetPrimAtPath("/Shot/Head") for s in stages)
    for name in ("xformOp:orient", "xformOp:translate", "xformOp:scale"):
        a, b = whole.GetAttribute(name), part.GetAttribute(name)
        assert b.GetTimeSamples() == [3.0, 4.0, 5.0, 7.0]
        for f in (3, 4, 5, 7):
            assert a.Get(f) == b.Get(f)
    assert not np.allclose(np.asarray(whole.GetAttribute("xformOp:translate").Get(1)),
                           np.asarray(whole.GetAttribute("xformOp:translate").Get(7)))   # the head moves

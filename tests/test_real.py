"""Real faces: a subject built from a few tracked frames of the actress clip, and the performer's track.

Uses the ``real_data`` fixture (skips without the clips). Tracks short ranges
of the clips with MediaPipe, so it is marked slow; well under a minute.
"""

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def actress_frames(real_data, tmp_path_factory):
    """Every 3rd frame of the actress's smiles, 232-340, tracked into frame.NNNN.{png,json}."""
    from usdexpr.pipeline.track import track

    out = tmp_path_factory.mktemp("actress")
    track(real_data / "WolfgangLanger_Pexels.mp4", out / "actress.json", images_out=out / "frames",
          frames=(232, 340), every=3)
    return out / "frames"


def test_select_build_and_a_held_out_frame_beats_warp_only(actress_frames, tmp_path):
    from usdexpr import tolerances
    from usdexpr.io.examples import read_heldout
    from usdexpr.io.layouts import load_layout
    from usdexpr.pipeline.build import build_subject
    from usdexpr.pipeline.evaluate import evaluate_synthesis
    from usdexpr.pipeline.select import select_capture

    layout = load_layout("mediapipe478")
    sel = select_capture(actress_frames, layout, count=6, teeth=2, exclude={235, 238}, out=tmp_path / "split",
                         heldout=6)
    nums = sel.frames
    assert {235, 238}.isdisjoint(nums.tolist()) and len(sel.excluded) == 2
    used = nums[sel.examples + sel.teeth]
    held = nums[sel.heldout()]
    assert len(held) == 6 and all(np.abs(used - h).min() > 2 for h in held)   # gap 2: > 2 frames away
    assert all(np.abs(held - t).min() > 2 for t in nums[sel.training])
    assert (tmp_path / "split" / "examples" / "neutral.png").is_file()
    # mediapipe478 has no teeth points: the teeth examples are open mouths by the inner lip's area
    assert (sel.openings[sel.teeth] > tolerances.OPEN_MOUTH_AREA_FRACTION).all()
    subject = build_subject(tmp_path / "split" / "examples", layout, teeth_dir=tmp_path / "split" / "teeth",
                            training_dir=tmp_path / "split" / "training")
    assert subject.size == (640, 360) and len(subject.examples) == 8 and subject.prior is not None
    ev, _ = evaluate_synthesis(subject, read_heldout(tmp_path / "split" / "heldout", layout, subject.size))
    ours = [f["psnr"] for f in ev["methods"]["usdexpr"]["per_frame"]]
    warp = [f["psnr"] for f in ev["methods"]["warp_only"]["per_frame"]]
    assert np.mean(ours) > np.mean(warp) + 2.0          # measured: about 5 dB on these frames
    assert sum(a > b for a, b in zip(ours, warp)) >= 5


def test_the_real_performer_imports_onto_ict134(real_data, tmp_path):
    """The webcam performer's MediaPipe track becomes an ict134 driver through the correspondence."""
    from usdexpr.io.driver import import_curves, read_driver
    from usdexpr.io.layouts import load_layout
    from usdexpr.pipeline.track import track

    track(real_data / "single_face.mp4", tmp_path / "performer.json", frames=(0, 23))
    lay = load_layout("ict134")
    r = import_curves(tmp_path / "performer.json", lay, tmp_path / "driver.usda", neutral_frame=1)
    assert r["source_layout"] == "mediapipe478" and r["points"] == 112 and r["frames"] == 24
    d = read_driver(tmp_path / "driver.usda")
    assert np.isfinite(d.frames).all()
    # the mapped points keep ict134's geometry: the eye corners left to right, the chin below the nose tip
    p = d.frames[0]
    row = {int(i): k for k, i in enumerate(d.indices)}
    assert p[row[36], 0] < p[row[39], 0] < p[row[42], 0] < p[row[45], 0]
    assert p[row[8], 1] > p[row[57], 1] > p[row[33], 1] > p[row[27], 1]

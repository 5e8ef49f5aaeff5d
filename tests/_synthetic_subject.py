"""A tiny hand-made subject (60x60, 9 points, 2-3 regions) for unit tests."""

import numpy as np
from scipy.spatial import Delaunay

from usdexpr.core.model import Example, FeatureBasis, FeatureSet, Layout, Region, Subject

SIZE = 60
GRID = np.array([[x, y] for y in (15.0, 30.0, 45.0) for x in (15.0, 30.0, 45.0)])
RING = np.array([0, 1, 2, 5, 8, 7, 6, 3])


def tiny_layout(teeth=False):
    regions = [Region("left", np.array([0, 1, 3, 4, 6, 7]), np.array([0, 1, 7, 6])),
               Region("right", np.array([1, 2, 4, 5, 7, 8]), np.array([1, 2, 8, 7]))]
    if teeth:
        regions.append(Region("teeth", np.array([1, 3, 4, 5, 7]), np.array([1, 5, 7, 3]), teeth=True))
    lay = Layout(name="tiny9", point_names=[f"p{i}" for i in range(9)], triangles=np.zeros((0, 3), np.int64),
                 margin_outline=RING, margin_scale=1.6, regions=regions, natural_edges=[],
                 feature_sets=[FeatureSet("all", 0, np.arange(9))], subsets={"corners": np.array([0, 2, 6, 8])},
                 outline=RING, stable=np.array([0, 2, 6, 8, 4]), pose=np.array([0, 2]), mirror=np.array(
                     [2, 1, 0, 5, 4, 3, 8, 7, 6]))
    lay.triangles = Delaunay(lay.with_margin(GRID)).simplices.astype(np.int64)
    return lay


def _texture(seed, tint):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    base = np.stack([0.4 + 0.3 * np.sin(6 * xx + seed), 0.5 + 0.2 * np.cos(5 * yy - seed), 0.3 + 0.4 * xx * yy], -1)
    return np.clip(base * tint + 0.05 * rng.random((SIZE, SIZE, 3)), 0, 1).astype(np.float32)


def tiny_subject(teeth=False, blend_width=4.0, natural=False):
    """Three face examples (plus two teeth examples when ``teeth``), mask split at x = 30."""
    lay = tiny_layout(teeth)
    moves = [np.zeros((9, 2)),
             np.array([[0, -2], [0, -3], [0, -1], [-2, 0], [0, 0], [3, 1], [0, 1], [0, 2], [1, 2.0]]),
             np.array([[1, 1], [0, 2], [-1, -2], [2, 1], [1, -1], [-2, 0], [1, -1], [0, -3], [-2, 1.0]])]
    names = ["neutral", "up", "down"]
    tints = [np.array([1.0, 1.0, 1.0]), np.array([1.2, 0.8, 0.7]), np.array([0.7, 0.9, 1.3])]
    examples = [Example(n, "face", GRID + mv, _texture(i, t)) for i, (n, mv, t) in enumerate(zip(names, moves, tints))]
    if teeth:
        tm = [np.array([[0, 0], [0, -1], [0, 0], [-1, 0], [0, 0], [1, 0], [0, 0], [0, 3], [0, 0.0]]),
              np.array([[0, 0], [0, 1], [0, 0], [1, 0], [0, 0], [-1, 0], [0, 0], [0, -2], [0, 0.0]])]
        examples += [Example(f"teeth{i}", "teeth", GRID + mv, _texture(10 + i, np.array([1.1, 1.1, 0.6])))
                     for i, mv in enumerate(tm)]
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    inside = (xx >= 15) & (xx <= 45) & (yy >= 15) & (yy <= 45)
    mask = np.where(inside, np.where(xx < 30, 1, 2), 0).astype(np.int16)
    blend_a = mask.copy()
    blend_b = mask.copy()
    weight = np.ones((SIZE, SIZE), np.float32)
    if not natural and blend_width > 0:
        zone = inside & (np.abs(xx - 30) < blend_width)
        blend_a[zone] = 1
        blend_b[zone] = 2
        weight[zone] = np.clip(0.5 - (xx[zone] - 30) / (2 * blend_width), 0, 1)
    if teeth:
        tz = (np.abs(xx - 30) <= 5) & (np.abs(yy - 30) <= 5)
        mask[tz] = 3
        blend_a[tz] = 3
        blend_b[tz] = 3
        weight[tz] = 1.0
    neutral_photo = _texture(99, np.array([0.9, 0.9, 0.9]))
    neutral_photo[inside] = examples[0].texture[inside]
    bases = {"all": FeatureBasis(np.zeros(18), np.eye(18)[:, :2], np.ones(2))}
    return Subject(layout=lay, size=(SIZE, SIZE), standard=GRID.copy(), neutral="neutral",
                   neutral_image=neutral_photo, examples=examples, mask=mask, blend_weight=weight,
                   blend_a=blend_a, blend_b=blend_b, bases=bases, training_neutral=GRID.copy())


def tiny_track(subject, F=5, layout=None, neutral=True, head=True):
    """A driver Track of the tiny subject: F frames mixing its examples, with a moving head unless ``head=False``."""
    from usdexpr.core.similarity import apply_similarity
    from usdexpr.io.trackers import Track

    rng = np.random.default_rng(4)
    ex = {e.name: e.points for e in subject.examples}
    frames = []
    for f in range(F):
        w = rng.dirichlet(np.ones(3))
        pts = w[0] * ex["neutral"] + w[1] * ex["up"] + w[2] * ex["down"]
        a, sc = 0.03 * f, 1.0 + 0.01 * f
        frames.append(apply_similarity((sc * np.cos(a), sc * np.sin(a), f, -f), pts) if head else pts)
    return Track(frames=np.array(frames), indices=np.arange(9), fps=24.0,
                 frame_numbers=np.arange(1, F + 1), layout=layout or subject.layout.name, source="tiny.usda",
                 neutral_points=GRID.copy() if neutral else None, neutral_frame=1)


def write_tiny_inputs(folder, frames=10):
    """The tiny subject as ``folder/subject/subject.usda`` and a ``frames``-frame driver as ``folder/driver.usda``."""
    from usdexpr.io.driver import write_driver
    from usdexpr.io.subject import write_subject

    s = tiny_subject()
    write_subject(s, folder / "subject" / "subject.usda")
    write_driver(folder / "driver.usda", tiny_track(s, F=frames), 0)
    return folder

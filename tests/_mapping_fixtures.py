"""Tiny synthetic layouts and tracks for the mapping, driver and tracker tests (no sample needed)."""

import numpy as np

from usdexpr.core.model import Layout


def toy_layout(n=12, name="toy"):
    """A layout of ``n`` points on two rings; points 0..3 are stable; ``toy6`` maps rows 0..5 to 0,2,4,6,8,10."""
    t = np.arange(n) * 2 * np.pi / n
    return Layout(
        name=name, point_names=[f"p{i}" for i in range(n)], triangles=np.zeros((0, 3), np.int64),
        margin_outline=np.arange(n, dtype=np.int64), margin_scale=1.2, regions=[], natural_edges=[],
        feature_sets=[], subsets={"half": np.arange(0, n, 2)}, outline=np.arange(n, dtype=np.int64),
        stable=np.array([0, 1, 2, 3], dtype=np.int64), pose=np.array([0, 1, 2], dtype=np.int64),
        mirror=np.arange(n, dtype=np.int64),
        correspondences={"toy6": {"indices": [0, 2, 4, 6, 8, 10]}},
    ), np.stack([50 + 20 * np.cos(t), 60 + 25 * np.sin(t)], axis=1)


def toy_sequence(base, frames=10, seed=0, noise=0.0):
    """(F, n, 2): ``base`` with a smooth expression on the non-stable points and a head similarity."""
    rng = np.random.default_rng(seed)
    F = frames
    out = np.empty((F,) + base.shape)
    c = base.mean(axis=0)
    for f in range(F):
        expr = base.copy()
        expr[4:, 1] += 3.0 * np.sin(f / 3.0) * (np.arange(4, len(base)) % 3 - 1)
        ang = 0.05 * np.sin(f / 4.0)
        s = 1.0 + 0.03 * np.cos(f / 5.0)
        R = s * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        out[f] = (expr - c) @ R.T + c + np.array([2.0 * f, -1.0 * f])
    return out + noise * rng.standard_normal(out.shape)

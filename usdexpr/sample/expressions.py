"""Plausible expressions as combinations of the 55 blendshapes, and their selection.

A few dozen designed combinations (``X`` stands for both ``_L`` and ``_R``)
are mixed: a main combination at a random intensity, optionally a second one
weaker, a mirrored or asymmetric variant, small jitter and gaze. The sample's
examples are chosen by region cover (:mod:`usdexpr.core.selection`);
:func:`farthest_points` is a whole-face selection, the baseline the region
cover is measured against.
"""

from dataclasses import dataclass

import numpy as np

#: Designed combinations: name -> {shape: weight}; "X" = both sides.
DESIGNED = {
    "smile": {"mouthSmileX": 0.9, "cheekSquintX": 0.6, "eyeSquintX": 0.3},
    "broad_smile": {"mouthSmileX": 1.0, "cheekSquintX": 0.8, "jawOpen": 0.25, "mouthUpperUpX": 0.3,
                    "mouthLowerDownX": 0.35, "eyeSquintX": 0.4},
    "laugh": {"mouthSmileX": 1.0, "jawOpen": 0.55, "cheekSquintX": 1.0, "eyeSquintX": 0.6, "mouthUpperUpX": 0.4,
              "mouthLowerDownX": 0.4, "browInnerUpX": 0.2},
    "surprise": {"browInnerUpX": 1.0, "browOuterUpX": 1.0, "eyeWideX": 0.8, "jawOpen": 0.45, "mouthFunnel": 0.2},
    "brow_raise": {"browInnerUpX": 0.9, "browOuterUpX": 0.9, "eyeWideX": 0.3},
    "sad": {"browInnerUpX": 1.0, "mouthFrownX": 0.7, "mouthShrugLower": 0.4, "mouthPressX": 0.2, "eyeLookDownX": 0.2},
    "anger": {"browDownX": 1.0, "eyeSquintX": 0.5, "noseSneerX": 0.4, "mouthPressX": 0.5, "mouthFrownX": 0.3},
    "disgust": {"noseSneerX": 1.0, "mouthUpperUpX": 0.7, "browDownX": 0.5, "cheekSquintX": 0.4, "mouthFrownX": 0.3},
    "fear": {"browInnerUpX": 1.0, "browOuterUpX": 0.4, "eyeWideX": 1.0, "mouthStretchX": 0.7, "jawOpen": 0.2},
    "concentrate": {"browDownX": 0.8, "eyeSquintX": 0.4, "mouthPressX": 0.4},
    "kiss": {"mouthPucker": 1.0, "mouthFunnel": 0.2},
    "oh": {"mouthFunnel": 0.8, "jawOpen": 0.35},
    "aah": {"jawOpen": 0.8, "mouthLowerDownX": 0.3},
    "eee": {"mouthStretchX": 0.6, "mouthSmileX": 0.3, "jawOpen": 0.15, "mouthUpperUpX": 0.2, "mouthLowerDownX": 0.3},
    "squint": {"eyeSquintX": 1.0, "cheekSquintX": 0.6, "browDownX": 0.3},
    "eyes_closed": {"eyeBlinkX": 1.0},
    "wink": {"eyeBlink_L": 1.0, "cheekSquint_L": 0.5, "mouthSmile_L": 0.4},
    "smirk": {"mouthSmile_L": 0.8, "mouthDimple_L": 0.4, "cheekSquint_L": 0.3},
    "sneer": {"noseSneer_L": 1.0, "mouthUpperUp_L": 0.8, "browDown_L": 0.3},
    "skeptical": {"browOuterUp_L": 1.0, "browInnerUp_L": 0.4, "browDown_R": 0.7, "mouthLeft": 0.3, "mouthPressX": 0.3},
    "cheek_puff": {"cheekPuffX": 0.9, "mouthPucker": 0.2},
    "lip_suck": {"mouthRollLower": 0.8, "mouthRollUpper": 0.6},
    "pout": {"mouthShrugLower": 1.0, "mouthShrugUpper": 0.4, "mouthFrownX": 0.4},
    "grimace": {"mouthStretchX": 1.0, "mouthUpperUpX": 0.5, "mouthLowerDownX": 0.6, "browDownX": 0.5,
                "eyeSquintX": 0.6, "noseSneerX": 0.3, "jawOpen": 0.1},
    "jaw_side": {"jawLeft": 0.6, "mouthLeft": 0.4},
    "yawn": {"jawOpen": 1.0, "eyeSquintX": 0.4, "browInnerUpX": 0.4, "mouthFunnel": 0.1, "eyeBlinkX": 0.4},
    "scream": {"jawOpen": 0.85, "mouthStretchX": 0.6, "browInnerUpX": 0.8, "eyeWideX": 0.6, "mouthUpperUpX": 0.5},
    "dimple_press": {"mouthDimpleX": 0.7, "mouthPressX": 0.6},
    "frown": {"mouthFrownX": 1.0, "browDownX": 0.4, "mouthShrugLower": 0.3},
    "talk_open": {"jawOpen": 0.4, "mouthLowerDownX": 0.4, "mouthUpperUpX": 0.2, "browInnerUpX": 0.3},
}

#: Shapes the random jitter may add a little of.
JITTER = ("browInnerUpX", "browDownX", "cheekSquintX", "eyeSquintX", "mouthSmileX", "mouthPressX", "jawOpen",
          "mouthFrownX", "noseSneerX", "mouthDimpleX", "browOuterUpX", "mouthShrugLower")
#: Pairs of shapes that should not both be strongly active.
EXCLUSIVE = (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"), ("eyeBlink_L", "eyeWide_L"),
             ("eyeBlink_R", "eyeWide_R"))


@dataclass
class Expression:
    """One expression: its blendshape weights and how it was made."""

    weights: np.ndarray  # (55,) float64 in [0, 1]
    base: str
    variant: str


def expand_combo(combo, names, scale=1.0):
    """Blendshape weights of a combination: ``(len(names),) float64``.

    ``combo`` maps shape names to weights; a name ending in ``X`` stands for
    both its ``_L`` and ``_R`` shapes. Every weight is multiplied by ``scale``.
    """
    w = np.zeros(len(names))
    for key, v in combo.items():
        keys = [key.replace("X", "_L"), key.replace("X", "_R")] if key.endswith("X") else [key]
        for k in keys:
            w[names.index(k)] += v * scale
    return w


def mirror_index(names):
    """Index of each blendshape's left-right mirror (jawLeft <-> jawRight, mouthLeft <-> mouthRight)."""
    out = []
    for n in names:
        m = n[:-2] + "_R" if n.endswith("_L") else n[:-2] + "_L" if n.endswith("_R") else n
        m = {"jawLeft": "jawRight", "jawRight": "jawLeft", "mouthLeft": "mouthRight", "mouthRight": "mouthLeft"}.get(m, m)
        out.append(names.index(m))
    return np.array(out)


def random_expression(rng, names):
    """Draw one plausible expression. Returns :class:`Expression`."""
    keys = sorted(DESIGNED)
    base = keys[int(rng.integers(len(keys)))]
    w = expand_combo(DESIGNED[base], names, rng.uniform(0.55, 1.1))
    variant = []
    if rng.random() < 0.35:
        other = keys[int(rng.integers(len(keys)))]
        if other != base:
            w += expand_combo(DESIGNED[other], names, rng.uniform(0.15, 0.5))
            variant.append(f"+{other}")
    if rng.random() < 0.5:
        w = w[mirror_index(names)]
        variant.append("mirror")
    if rng.random() < 0.4:
        a = rng.uniform(-0.45, 0.45)
        side = np.array([1 + a if n.endswith("_L") else 1 - a if n.endswith("_R") else 1.0 for n in names])
        w = w * side
        variant.append("asym")
    for key in rng.choice(JITTER, size=int(rng.integers(0, 3)), replace=False):
        w += expand_combo({key: rng.uniform(0.0, 0.2)}, names)
    if rng.random() < 0.5:  # gaze
        g = rng.normal(0, 0.25, 2)
        look = {"eyeLookUpX": max(g[1], 0), "eyeLookDownX": max(-g[1], 0)}
        w += expand_combo(look, names)
        side = "Out_L" if g[0] > 0 else "In_L"
        w[names.index("eyeLook" + side)] += abs(g[0])
        w[names.index("eyeLook" + ("In_R" if g[0] > 0 else "Out_R"))] += abs(g[0])
    w = np.clip(w, 0.0, 1.0)
    for a, b in EXCLUSIVE:
        ia, ib = names.index(a), names.index(b)
        if w[ia] >= w[ib]:
            w[ib] = 0.0
        else:
            w[ia] = 0.0
    w[names.index("mouthClose")] = 0.0
    return Expression(np.round(w, 4), base, "+".join(variant) or "plain")


def farthest_points(features, k, start):
    """Greedy farthest-point selection.

    Parameters
    ----------
    features : (m, d) float
    k : int       how many to pick, including ``start``
    start : int   first pick

    Returns
    -------
    (k,) int64 indices, in pick order
    """
    picked = [start]
    d = np.linalg.norm(features - features[start], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        picked.append(i)
        d = np.minimum(d, np.linalg.norm(features - features[i], axis=1))
    return np.array(picked, dtype=np.int64)


#: Blendshapes of the upper face (brows, lids, gaze, the cheek squint under the eyes); the rest is the lower face.
UPPER_FACE_PREFIXES = ("brow", "eye", "cheekSquint", "Pupil")


def recombined_expression(upper, lower, names):
    """An expression whose upper face is ``upper``'s and whose lower face is ``lower``'s.

    The paper's case for subregions (sec. 6): an expression that combines
    the details of different examples in different parts of the face lies
    outside the convex hull of the whole-face examples. Returns
    :class:`Expression` named ``"<upper base>/<lower base>"``.
    """
    top = np.array([n.startswith(UPPER_FACE_PREFIXES) for n in names])
    w = np.where(top, upper.weights, lower.weights)
    return Expression(np.round(w, 4), f"{upper.base}+{lower.base}", "recombined")

"""The performer's animation: blendshape weights and rigid head motion per frame."""

import numpy as np

from .expressions import expand_combo, random_expression

#: Peak head rotation (degrees) about x (pitch), y (yaw), z (roll); sum of the two sines stays <= 15.
ROT_AMPLITUDE = (7.0, 13.0, 5.0)
#: Peak translation (cm) along x, y, z.
TRANS_AMPLITUDE = (1.5, 0.8, 2.0)
#: Head rotation pivot in model cm (roughly the top of the neck).
PIVOT = np.array([0.0, -6.0, -2.0])


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def rotation(euler_deg):
    """R = Rz(roll) Ry(yaw) Rx(pitch) from ``[pitch, yaw, roll]`` degrees. -> (3, 3)."""
    x, y, z = np.radians(euler_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    return rz @ ry @ rx


def animate(rng, names, n_frames, fps=24):
    """Weights and head motion of a performance; frame 0 is neutral with no head motion.

    Returns
    -------
    weights : (F, 55) float64
    euler : (F, 3) float64      [pitch, yaw, roll] degrees
    translation : (F, 3) float64 cm
    keys : list of (frame, base, variant)
    """
    t = np.arange(n_frames) / fps
    weights = np.zeros((n_frames, len(names)))
    # Keyframes every 0.6-1.3 s; each key holds, then eases into the next.
    key_t, key_w, keys = [0.0], [np.zeros(len(names))], [(0, "neutral", "plain")]
    while key_t[-1] < t[-1] + 1.0:
        key_t.append(key_t[-1] + rng.uniform(0.6, 1.3))
        e = random_expression(rng, names)
        key_w.append(e.weights * rng.uniform(0.6, 1.0))
        keys.append((int(round(key_t[-1] * fps)), e.base, e.variant))
    key_t = np.array(key_t)
    for f in range(n_frames):
        i = min(np.searchsorted(key_t, t[f], side="right") - 1, len(key_t) - 2)
        span = key_t[i + 1] - key_t[i]
        a = _smooth((t[f] - key_t[i] - 0.35 * span) / (0.65 * span))
        weights[f] = (1 - a) * key_w[i] + a * key_w[i + 1]
    # Blinks every 2-4 s (5 frames), not in frame 0.
    blink = expand_combo({"eyeBlinkX": 1.0}, names) > 0
    tb = rng.uniform(1.0, 2.5)
    while tb < t[-1]:
        c = tb * fps
        pulse = np.clip(1 - np.abs(np.arange(n_frames) - c) / 2.5, 0, 1)
        weights[:, blink] = np.maximum(weights[:, blink], pulse[:, None])
        tb += rng.uniform(2.0, 4.0)
    wide = [names.index("eyeWide_L"), names.index("eyeWide_R")]
    weights[:, wide] *= (1 - weights[:, blink])
    weights[0] = 0.0
    ramp = _smooth(t / 0.8)
    euler = np.zeros((n_frames, 3))
    translation = np.zeros((n_frames, 3))
    for k in range(3):
        f1, f2 = rng.uniform(0.08, 0.2), rng.uniform(0.25, 0.45)
        p1, p2 = rng.uniform(0, 2 * np.pi, 2)
        wave = 0.75 * np.sin(2 * np.pi * f1 * t + p1) + 0.25 * np.sin(2 * np.pi * f2 * t + p2)
        wave -= wave[0]
        wave /= max(np.abs(wave).max(), 1e-9)
        euler[:, k] = ROT_AMPLITUDE[k] * ramp * wave
        f3, p3 = rng.uniform(0.08, 0.25), rng.uniform(0, 2 * np.pi)
        tw = np.sin(2 * np.pi * f3 * t + p3)
        tw -= tw[0]
        tw /= max(np.abs(tw).max(), 1e-9)
        translation[:, k] = TRANS_AMPLITUDE[k] * ramp * tw
    return np.round(weights, 4), euler, translation, keys


def head_matrix(euler_deg, translation):
    """4x4 model -> world: rotate about :data:`PIVOT`, then translate."""
    r = rotation(euler_deg)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = PIVOT - r @ PIVOT + np.asarray(translation)
    return m

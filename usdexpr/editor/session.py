"""Per-tab editing state: the geometry history, pins, mirror, render cache.

One :class:`EditorState` per browser tab (session id), each with its own lock;
:class:`SessionStore` keeps a bounded number of them (least recently used is
dropped first). The state is a linear history of committed geometries with an
undo/redo cursor; a drag is a preview that becomes a history entry on release.
"""

import secrets
import threading
from collections import OrderedDict

import numpy as np

from ..errors import InputError
from .engine import Frame, quantize_points

#: History entries kept per session (older ones are dropped from undo).
MAX_HISTORY = 200

#: Rendered frames cached per session (undo/redo and transitions hit it); 8-bit, ~1.5 MB at 600x800.
FRAME_CACHE = 12

#: Intermediate frames of the smooth transition after a release (sec. 13).
TRANSITION_FRAMES = 6


def held_points(layout, index):
    """Points a local edit of ``index`` holds still: the other level-1 feature sets' points.

    The points of every level-1 set (eye regions, nose region, mouth region:
    paper Fig. 4) that does not contain ``index``, minus the points of the
    sets that do (and of the mirror partner's sets). Points in no level-1 set
    stay free.

    Returns
    -------
    list of int
    """
    partner = int(layout.mirror[index])
    level1 = [set(np.asarray(f.points).tolist()) for f in layout.feature_sets if f.level == 1]
    mine = [s for s in level1 if index in s or partner in s]
    if not mine:
        return []
    others = set().union(*[s for s in level1 if s not in mine]) if len(mine) < len(level1) else set()
    return sorted(others - set().union(*mine))


class EditorState:
    """One tab's editing state over an :class:`~usdexpr.editor.engine.EditorEngine`.

    Use ``with state.lock:`` around every call from a server thread.
    """

    def __init__(self, engine):
        self.engine = engine
        self.lock = threading.Lock()
        self.history = [engine.neutral_points.copy()]
        self.pos = 0
        self.pinned = set()
        self.mirror = False
        self.hold = False  # hold the points of the other level-1 feature sets (a local edit)
        self.transition = None  # (from_points, to_points)
        self.shown = self.history[0]  # the geometry the client shows now
        self._cache = OrderedDict()

    # -- geometry -------------------------------------------------------
    @property
    def points(self):
        """The current committed geometry, (n, 2) float64."""
        return self.history[self.pos]

    def _index(self, index):
        n = self.engine.layout.n
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < n:
            raise InputError(f"point index {index!r} is out of range; valid: 0..{n - 1}")
        return int(index)

    def _target(self, xy):
        try:
            p = np.asarray(xy, dtype=np.float64).reshape(2)
        except (TypeError, ValueError):
            raise InputError(f"point position {xy!r} must be [x, y]") from None
        w, h = self.engine.size
        if not np.isfinite(p).all():
            raise InputError(f"point position {xy!r} must be finite")
        return np.clip(p, [0.0, 0.0], [float(w), float(h)])

    def known_set(self, index, xy):
        """The known points of a drag: the dragged point, its mirror partner, the pins.

        Returns
        -------
        idx : (k,) int64
        pts : (k, 2) float64
        """
        i = self._index(index)
        target = self._target(xy)
        cur = self.points
        known = {j: cur[j] for j in self.pinned}
        if self.hold:
            known.update({j: cur[j] for j in held_points(self.engine.layout, i)})
        known[i] = target
        if self.mirror:
            j = int(self.engine.layout.mirror[i])
            if j != i:
                d = target - cur[i]
                w, h = self.engine.size
                known[j] = np.clip(cur[j] + np.array([-d[0], d[1]]), [0.0, 0.0], [float(w), float(h)])
        idx = np.array(sorted(known), dtype=np.int64)
        return idx, np.array([known[j] for j in idx], dtype=np.float64).reshape(len(idx), 2)

    def drag(self, index, xy):
        """The geometry a drag of point ``index`` to ``xy`` gives (not committed)."""
        self.shown = self._infer(index, xy)
        return self.shown

    def _infer(self, index, xy):
        idx, pts = self.known_set(index, xy)
        return quantize_points(self.engine.infer(idx, pts))

    def release(self, index, xy):
        """Commit a drag; returns the new geometry."""
        return self.commit(self._infer(index, xy))

    def commit(self, points):
        """Push ``points`` as a new history entry (drops the redo branch)."""
        new = quantize_points(self.engine.check_points(points))
        self._entry(new)  # synthesize first: a geometry the engine refuses never enters the history
        del self.history[self.pos + 1:]
        self.history.append(new)
        if len(self.history) > MAX_HISTORY:
            del self.history[0]
        self.pos = len(self.history) - 1
        self._moved_to(new)
        return new

    def _moved_to(self, points):
        self.transition = (self.shown, points)
        self.shown = points

    def transition_frames(self, frames=TRANSITION_FRAMES):
        """Frames of the last change's transition: 0 when the geometry did not change."""
        if self.transition is None or np.array_equal(*self.transition):
            return 0
        return frames

    def undo(self):
        """Step back; returns True if there was something to undo."""
        if self.pos == 0:
            return False
        self.pos -= 1
        self._moved_to(self.points)
        return True

    def redo(self):
        if self.pos >= len(self.history) - 1:
            return False
        self.pos += 1
        self._moved_to(self.points)
        return True

    def reset(self):
        """Commit the neutral geometry (undoable)."""
        return self.commit(self.engine.neutral_points)

    def set_pin(self, index, pinned):
        i = self._index(index)
        if pinned:
            self.pinned.add(i)
        else:
            self.pinned.discard(i)

    def transition_points(self, k, frames=TRANSITION_FRAMES):
        """Geometry of intermediate frame ``k`` (1..frames) of the last change.

        Frame ``frames`` is the new geometry; the frames between interpolate
        linearly from the geometry shown before the change (the last drag
        preview, or the previous history entry).
        """
        if self.transition is None:
            raise InputError("no transition: nothing was released, undone or reset yet")
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= frames:
            raise InputError(f"transition frame {k!r} is out of range; valid: 1..{frames}")
        a, b = self.transition
        t = k / frames
        return quantize_points((1.0 - t) * a + t * b)

    # -- rendering ------------------------------------------------------
    def _entry(self, points):
        key = np.ascontiguousarray(points, dtype=np.float64).tobytes()
        entry = self._cache.get(key)
        if entry is None:
            frame = self.engine.render(points)
            entry = {"points": np.asarray(frame.points), "u8": to_uint8(frame.image), "weights": frame.weights,
                     "jpeg": None, "seconds": float(getattr(frame, "seconds", 0.0))}
            self._cache[key] = entry
            if len(self._cache) > FRAME_CACHE:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
            entry["seconds"] = 0.0  # answered from the cache: nothing was synthesized for this call
        return entry

    def render_u8(self, points):
        """``(image (H, W, 3) uint8, weights)`` of the expression at ``points``, cached by the exact geometry.

        The 8-bit image is what every output (PNG, JPEG, texture) is made of:
        ``write_image`` rounds a float image to exactly these values.
        """
        e = self._entry(points)
        return e["u8"], e["weights"]

    def render(self, points):
        """The :class:`~usdexpr.editor.engine.Frame` of ``points`` (image: the 8-bit values as float32)."""
        e = self._entry(points)
        return Frame(points=e["points"], image=e["u8"].astype(np.float32) / np.float32(255.0), weights=e["weights"])

    def jpeg(self, points, encode):
        """JPEG bytes of the expression at ``points``: ``encode(uint8 image)``, cached with the frame."""
        return self.preview(points, encode)[0]

    def preview(self, points, encode):
        """What the browser is sent for the expression at ``points``, from one cache lookup.

        Returns
        -------
        jpeg : bytes
            ``encode(uint8 image)``, encoded once per cached frame.
        weights : dict str -> (m,) float64
        seconds : float
            Wall time of the synthesis this call ran; 0 when the frame was cached.
        """
        e = self._entry(points)
        if e["jpeg"] is None:
            e["jpeg"] = encode(e["u8"])
        return e["jpeg"], e["weights"], e["seconds"]


def to_uint8(image):
    """8-bit values of a [0, 1] float image, rounded as :func:`usdexpr.io.images.write_image` does.

    ``rint(clip(v, 0, 1) * 255)`` in float32, ties to even. An (H, W, C)
    float32 image (what synthesis gives, C <= 4) takes OpenCV: negative values
    to 0 (``THRESH_TOZERO``), then the saturating conversion, which rounds the
    same float32 products the same way in half the time; anything else takes
    numpy.

    Parameters
    ----------
    image : (H, W, C) or (H, W) float array, finite

    Returns
    -------
    (H, W, C) or (H, W) uint8
    """
    img = np.asarray(image)
    if (img.dtype == np.float32 and img.flags.c_contiguous and img.ndim in (2, 3) and img.size
            and (img.ndim == 2 or img.shape[2] <= 4)):
        import cv2

        return cv2.convertScaleAbs(cv2.threshold(img, 0.0, 0.0, cv2.THRESH_TOZERO)[1], alpha=255.0)
    t = np.clip(img.astype(np.float32), 0.0, 1.0)
    t *= np.float32(255.0)
    np.rint(t, out=t)
    return t.astype(np.uint8)


class SessionStore:
    """A bounded map session id -> :class:`EditorState` (LRU eviction)."""

    def __init__(self, engine, max_sessions=8):
        self.engine = engine
        self.max_sessions = int(max_sessions)
        self._states = OrderedDict()
        self._lock = threading.Lock()

    def create(self):
        """A new session; returns ``(sid, state)``."""
        sid = secrets.token_urlsafe(16)
        state = EditorState(self.engine)
        with self._lock:
            self._states[sid] = state
            while len(self._states) > self.max_sessions:
                self._states.popitem(last=False)
        return sid, state

    def get(self, sid):
        """The state of ``sid``, or None when unknown or evicted."""
        if not isinstance(sid, str):
            return None
        with self._lock:
            state = self._states.get(sid)
            if state is not None:
                self._states.move_to_end(sid)
            return state

    def __len__(self):
        with self._lock:
            return len(self._states)

"""A headless pyrender context that works with numpy 2.

pyrender 0.1.45 pins PyOpenGL 3.1.0 and still reads ``numpy.infty`` (removed
in numpy 2.0) when it computes mesh bounds. :func:`import_pyrender` selects
EGL unless the caller chose a platform, restores that one alias (a plain
synonym of ``numpy.inf``) before pyrender is imported, and returns the module.
No pyrender source is changed.
"""

import os

from ..errors import RenderError


def import_pyrender():
    """Import pyrender for offscreen rendering; return the module."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import numpy as np

    if not hasattr(np, "infty"):
        np.infty = np.inf
    try:
        import pyrender
    except Exception as exc:  # ImportError, or OpenGL platform errors
        raise RenderError(f"cannot import pyrender for headless rendering ({exc}); install the EGL "
                          "runtime: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri") from None
    return pyrender


class OffscreenRenderer:
    """A reusable offscreen renderer of a fixed size.

    Parameters
    ----------
    width, height : int
    """

    def __init__(self, width, height):
        self.pyrender = import_pyrender()
        try:
            self._r = self.pyrender.OffscreenRenderer(int(width), int(height))
        except Exception as exc:
            raise RenderError(f"cannot create a {width}x{height} EGL context ({exc}); is Mesa's EGL installed "
                              "(libegl1 libegl-mesa0 libgl1-mesa-dri) and PYOPENGL_PLATFORM=egl?") from None
        self.width, self.height = int(width), int(height)

    def render(self, scene, flags=None):
        """Render ``scene``; return ``(color (H, W, 3) uint8, depth (H, W) float32)``."""
        if flags is None:
            return self._r.render(scene)
        return self._r.render(scene, flags=flags)

    def renderer_string(self):
        """The OpenGL renderer string (e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)')."""
        from OpenGL import GL

        self._r._platform.make_current()
        return GL.glGetString(GL.GL_RENDERER).decode()

    def close(self):
        if self._r is not None:
            self._r.delete()
            self._r = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

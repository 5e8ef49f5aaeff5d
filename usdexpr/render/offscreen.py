"""A headless pyrender context that works with numpy 2.

pyrender 0.1.45 pins PyOpenGL 3.1.0 and still reads ``numpy.infty`` (removed
in numpy 2.0) when it computes mesh bounds. :func:`import_pyrender` selects
EGL unless the caller chose a platform, restores that one alias (a plain
synonym of ``numpy.inf``) before pyrender is imported, and returns the module.
No pyrender source is changed. :class:`OffscreenRenderer` can give pyrender's
renderer its own shader programs and read back the colour alone.
"""

import os

import numpy as np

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
    program_cache : pyrender.shader_program.ShaderProgramCache, optional
        Where the renderer gets its shader programs (e.g.
        :func:`usdexpr.render.shading.face_program_cache`); default pyrender's own.
    """

    def __init__(self, width, height, program_cache=None):
        self.pyrender = import_pyrender()
        try:
            self._r = self.pyrender.OffscreenRenderer(int(width), int(height))
        except Exception as exc:
            raise RenderError(f"cannot create a {width}x{height} EGL context ({exc}); is Mesa's EGL installed "
                              "(libegl1 libegl-mesa0 libgl1-mesa-dri) and PYOPENGL_PLATFORM=egl?") from None
        renderer = self._r._renderer
        if program_cache is not None:
            # pyrender's renderer has made no program yet; it asks this cache for every one it needs
            renderer._program_cache = program_cache
        # pyrender reads its framebuffer back through this method; render_color reads the colour only
        self._read_back, self._color_only = renderer._read_main_framebuffer, False
        renderer._read_main_framebuffer = self._read_main_framebuffer
        self.width, self.height = int(width), int(height)

    def render(self, scene, flags=None):
        """Render ``scene``; return ``(color (H, W, 3) uint8, depth (H, W) float32)``."""
        if flags is None:
            return self._r.render(scene)
        return self._r.render(scene, flags=flags)

    def render_color(self, scene):
        """Render ``scene``; return its colour, (H, W, 3) uint8, top row first.

        The same pixels as :meth:`render`'s colour; the depth buffer is neither
        resolved from the multisampled framebuffer nor read back.
        """
        self._color_only = True
        try:
            color, _ = self._r.render(scene)
        finally:
            self._color_only = False
        return color

    def _read_main_framebuffer(self, scene, flags):
        """pyrender's framebuffer read-back, or, for :meth:`render_color`, its colour half alone."""
        if not self._color_only:
            return self._read_back(scene, flags)
        from OpenGL import GL

        r = self._r._renderer
        width, height = r._main_fb_dims
        # as pyrender: resolve the multisampled colour into the single-sampled framebuffer, read RGB rows
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, r._main_fb_ms)
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, r._main_fb)
        GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, r._main_fb)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        return np.frombuffer(buf, dtype=np.uint8).reshape(height, width, 3)[::-1], None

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

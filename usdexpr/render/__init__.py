"""Headless rendering with pyrender (EGL on Mesa llvmpipe or a GPU)."""

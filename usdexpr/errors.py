"""The usdexpr exception hierarchy.

Every error a user can cause derives from :class:`UsdExprError`. Messages name
the file, the bad value and what would be valid; the CLI prints them on one
line and exits with status 1.
"""


class UsdExprError(Exception):
    """Root of every usdexpr error."""


class InputError(UsdExprError):
    """An input file or value is malformed (wrong count, NaN, out of range)."""


class PointsFormatError(InputError):
    """A feature points file cannot be parsed or does not match its layout."""


class ImageReadError(InputError):
    """An image cannot be read, or images that must match in size do not."""


class OutputError(UsdExprError):
    """An output file cannot be written (no space left, a folder that is a file, no permission);
    the file that was there before is left as it was."""


class LayoutError(UsdExprError):
    """An unknown layout name or an inconsistent layout definition."""


class GeometryError(UsdExprError):
    """Geometry that the method cannot use (folded triangles, degenerate shapes)."""


class StageError(UsdExprError):
    """A USD stage is missing, unreadable, or lacks a required prim or attribute."""


class RenderError(UsdExprError):
    """Headless rendering failed (no EGL, no OpenGL context)."""


class SolverError(UsdExprError):
    """A numerical solve failed or a known-point set is unusable."""


class DependencyError(UsdExprError):
    """An optional package a command needs is not installed (the message names the pip extra)."""

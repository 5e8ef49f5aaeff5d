"""The face's shading program: pyrender's lit shader without the parts a shot's scene never uses.

pyrender shades every pixel with its general shader (``pyrender/shaders/mesh.frag``),
which loops over the directional, then the point, then the spot lights, each
loop as long as a uniform says. On Mesa's llvmpipe those loops cost more
than half a frame even where the point and spot loops run no iteration.
:class:`usdexpr.render.shot.ShotRenderer`'s scenes hold only the
:data:`usdexpr.render.shot.LIGHTS` directional lights, so ``shaders/face.frag``
is pyrender's metallic-roughness path with the directional loop's length a
compile-time constant and the other two loops left out; every operation that
reaches the output is pyrender's, in pyrender's order, and the frames are the
same bytes (``docs/measurements.md``) in less than half the GL time.

:func:`face_program_cache` gives a pyrender ``ShaderProgramCache`` that hands
out that program for the primitives it fits (:func:`fits_face_shader`) and
pyrender's own programs for everything else.
"""

from pathlib import Path

#: The specialised fragment shader (GLSL 3.30, pyrender's uniform names).
FACE_FRAGMENT_SHADER = Path(__file__).resolve().with_name("shaders") / "face.frag"

#: pyrender shader defines that mean a feature ``face.frag`` does not implement.
_UNSUPPORTED = ("TANGENT_LOC", "TEXCOORD_1_LOC", "COLOR_0_LOC", "JOINTS_0_LOC", "WEIGHTS_0_LOC",
                "DIRECTIONAL_LIGHT_SHADOWS", "SPOT_LIGHT_SHADOWS", "POINT_LIGHT_SHADOWS",
                "VERTEX_NORMALS", "FACE_NORMALS", "HAS_NORMAL_TEX", "HAS_OCCLUSION_TEX", "HAS_EMISSIVE_TEX",
                "HAS_METALLIC_ROUGHNESS_TEX", "HAS_DIFFUSE_TEX", "HAS_SPECULAR_GLOSSINESS_TEX",
                "USE_GLOSSY_MATERIAL", "USE_IBL")


def fits_face_shader(vertex_shader, fragment_shader, geometry_shader, defines):
    """Whether pyrender's program request is the lit mesh program of a primitive ``face.frag`` can shade.

    Parameters
    ----------
    vertex_shader, fragment_shader, geometry_shader : str or None
        The shader file names pyrender asks for.
    defines : dict
        pyrender's defines for the program (vertex attribute locations, texture and material flags).

    Returns
    -------
    bool
        True for ``mesh.vert`` + ``mesh.frag`` of a metallic-roughness material with normals,
        at most a base colour texture (with texture coordinates), no shadows, no other
        textures and no other vertex attributes.
    """
    d = defines or {}
    return (vertex_shader == "mesh.vert" and fragment_shader == "mesh.frag" and geometry_shader is None
            and "USE_METALLIC_MATERIAL" in d and "NORMAL_LOC" in d
            and ("HAS_BASE_COLOR_TEX" not in d or "TEXCOORD_0_LOC" in d)
            and not any(k in d for k in _UNSUPPORTED))


def face_program_cache(n_lights, fragment_shader=None):
    """A pyrender ``ShaderProgramCache`` whose lit mesh programs use ``face.frag``.

    The caller guarantees what the shader assumes of every scene rendered
    with it: exactly ``n_lights`` directional lights and no point or spot
    lights (a missing directional light would shade NaN, a point or spot light
    would be ignored).

    Parameters
    ----------
    n_lights : int
        The number of directional lights of every scene rendered with it (at most
        pyrender's 4).
    fragment_shader : path, optional
        Another fragment shader with ``face.frag``'s inputs and uniforms (a measurement's
        variant); default :data:`FACE_FRAGMENT_SHADER`.

    Returns
    -------
    pyrender.shader_program.ShaderProgramCache
    """
    import os

    from .offscreen import import_pyrender

    import_pyrender()   # first: it selects EGL before OpenGL picks a platform
    import OpenGL.contextdata
    from pyrender.shader_program import ShaderProgram, ShaderProgramCache

    n_lights = int(n_lights)
    fragment = str(fragment_shader or FACE_FRAGMENT_SHADER)

    class FaceProgramCache(ShaderProgramCache):
        """pyrender's program cache, with ``face.frag`` for the lit programs it fits."""

        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            if not fits_face_shader(vertex_shader, fragment_shader, geometry_shader, defines):
                return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            d = dict(defines)
            if n_lights > int(d.get("MAX_DIRECTIONAL_LIGHTS", 0)):
                return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            d["FACE_LIGHTS"] = n_lights
            key = (OpenGL.contextdata.getContext(), "face.frag", *sorted(d.items()))
            if key not in self._program_cache:
                self._program_cache[key] = ShaderProgram(
                    vertex_shader=os.path.join(self.shader_dir, vertex_shader),
                    fragment_shader=fragment, geometry_shader=None, defines=d)
            return self._program_cache[key]

    return FaceProgramCache()

"""Key an edited expression into a shot stage at a time code.

The stage follows the team's shot layout (time-sampled ``expr:points`` and
``expr:weights:<region>`` on ``/Shot/Expression``, the texture file
time-sampled on ``/Shot/Looks/Face/Texture.inputs:file``), so ``usdexpr
render`` plays the keys back. The editor is 2D: the face is a card that
fills a frontal camera, and the head stays at the identity pose.
Each key writes ``textures/face.NNNN.png`` (the texture folder is
``textures_<shot>`` for a shot not named ``shot``) and rewrites the stage
atomically.
"""

from pathlib import Path

import numpy as np

from ..errors import StageError
from ..io.atomic import atomic_path
from ..io.images import write_image

#: Frame rate of a new shot stage.
DEFAULT_FPS = 24.0

#: Camera of the card: focal length and horizontal aperture (mm), card distance (cm).
FOCAL_MM = 50.0
APERTURE_MM = 36.0
CARD_DISTANCE = 100.0


def texture_folder(stage_path):
    stem = Path(stage_path).stem
    return "textures" if stem == "shot" else f"textures_{stem}"


def key_expression(stage_path, time_code, frame, engine, fps=DEFAULT_FPS):
    """Write ``frame`` as the key at ``time_code`` of the shot stage at ``stage_path``.

    Parameters
    ----------
    stage_path : Path
        ``.usda`` file; created when missing, else keys are added to it.
    time_code : int
    frame : usdexpr.editor.engine.Frame
    engine : usdexpr.editor.engine.EditorEngine
        For the layout, image size and example names.

    Returns
    -------
    Path of the stage.
    """
    from pxr import Gf, Sdf, Usd, UsdShade, Vt

    stage_path = Path(stage_path)
    tex_rel = f"{texture_folder(stage_path)}/face.{int(time_code):04d}.png"
    stage = Usd.Stage.CreateInMemory()
    if stage_path.exists():
        old = Sdf.Layer.OpenAsAnonymous(str(stage_path))
        if old is None or not old.GetPrimAtPath("/Shot"):
            raise StageError(f"{stage_path}: exists but is not a shot stage with /Shot; "
                             "choose another shot name")
        stage.GetRootLayer().TransferContent(old)
    write_image(stage_path.parent / tex_rel, frame.image)

    w, h = engine.size
    t = Usd.TimeCode(float(time_code))
    if not stage.GetPrimAtPath("/Shot"):
        _build(stage, w, h, engine, fps)
    times = [float(time_code)]
    expr = stage.GetPrimAtPath("/Shot/Expression")
    old_times = expr.GetAttribute("expr:points").GetTimeSamples()
    times += list(old_times)
    stage.SetStartTimeCode(min(times))
    stage.SetEndTimeCode(max(times))

    expr.GetAttribute("expr:points").Set(Vt.Vec2fArray.FromNumpy(np.asarray(frame.points, np.float32)), t)
    for region, wts in sorted(frame.weights.items()):
        attr = expr.CreateAttribute(f"expr:weights:{region}", Sdf.ValueTypeNames.FloatArray)
        attr.Set(Vt.FloatArray([float(v) for v in wts]), t)
    head = stage.GetPrimAtPath("/Shot/Head")
    head.GetAttribute("xformOp:translate").Set(Gf.Vec3d(0, 0, 0), t)
    head.GetAttribute("xformOp:orient").Set(Gf.Quatf(1, 0, 0, 0), t)
    head.GetAttribute("expr:similarity").Set(Gf.Vec4f(1, 0, 0, 0), t)
    tex = UsdShade.Shader(stage.GetPrimAtPath("/Shot/Looks/Face/Texture"))
    tex.GetInput("file").Set(Sdf.AssetPath(tex_rel), t)

    with atomic_path(stage_path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise StageError(f"{stage_path}: cannot write the shot stage")
    return stage_path


def _build(stage, w, h, engine, fps):
    from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    shot = UsdGeom.Xform.Define(stage, "/Shot")
    stage.SetDefaultPrim(shot.GetPrim())

    cam = UsdGeom.Camera.Define(stage, "/Shot/Camera")
    cam.CreateFocalLengthAttr(FOCAL_MM)
    cam.CreateHorizontalApertureAttr(APERTURE_MM)
    cam.CreateVerticalApertureAttr(APERTURE_MM * h / w)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 10.0 * CARD_DISTANCE))

    head = UsdGeom.Xform.Define(stage, "/Shot/Head")
    head.AddTranslateOp()
    head.AddOrientOp()
    head.GetPrim().CreateAttribute("expr:similarity", Sdf.ValueTypeNames.Float4)

    # A card exactly filling the camera's view at CARD_DISTANCE.
    hw = CARD_DISTANCE * 0.5 * APERTURE_MM / FOCAL_MM
    hh = hw * h / w
    face = UsdGeom.Mesh.Define(stage, "/Shot/Head/Face")
    face.CreatePointsAttr(Vt.Vec3fArray([(-hw, -hh, -CARD_DISTANCE), (hw, -hh, -CARD_DISTANCE),
                                         (hw, hh, -CARD_DISTANCE), (-hw, hh, -CARD_DISTANCE)]))
    face.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    face.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
    face.CreateNormalsAttr(Vt.Vec3fArray([(0, 0, 1)] * 4))
    face.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    face.CreateExtentAttr(Vt.Vec3fArray([(-hw, -hh, -CARD_DISTANCE), (hw, hh, -CARD_DISTANCE)]))
    st = UsdGeom.PrimvarsAPI(face).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))

    UsdGeom.Scope.Define(stage, "/Shot/Looks")
    mat = UsdShade.Material.Define(stage, "/Shot/Looks/Face")
    surf = UsdShade.Shader.Define(stage, "/Shot/Looks/Face/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    reader = UsdShade.Shader.Define(stage, "/Shot/Looks/Face/StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(stage, "/Shot/Looks/Face/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(face.GetPrim()).Bind(mat)

    expr = stage.DefinePrim("/Shot/Expression", "Scope")
    expr.CreateAttribute("expr:points", Sdf.ValueTypeNames.Float2Array)
    expr.CreateAttribute("expr:exampleNames", Sdf.ValueTypeNames.StringArray).Set(
        Vt.StringArray(list(engine.example_names)))
    expr.CreateAttribute("expr:layout", Sdf.ValueTypeNames.String).Set(engine.layout.name)

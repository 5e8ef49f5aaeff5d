"""Validation of usdexpr stages, with validators registered in ``pxr.UsdValidation``.

Subject assets are checked by the stage validators below, registered with
``UsdValidation.ValidationRegistry()`` under the ``usdExpr:`` prefix (each
with a one-line ``doc``), together with OpenUSD's own composition, stage
metadata and attribute type checks. Driver and shot stages are checked by
``usdexpr.io.driver.check_driver`` and ``usdexpr.io.shot.check_shot``.

Every validator collects all of its findings instead of stopping at the
first; :func:`validate_stage` returns them as :class:`Finding` rows.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import StageError, UsdExprError
from .stages import open_stage
from .usdattrs import authored_asset, expr_name, stage_folder

#: OpenUSD's core validators (composition, metadata, schema types), a part of :func:`usd_validators`.
USD_VALIDATORS = ("usdValidation:CompositionErrorTest", "usdValidation:StageMetadataChecker",
                  "usdGeomValidators:StageMetadataChecker", "usdValidation:AttributeTypeMismatch")

#: The check name of NVIDIA's Omniverse Asset Validator's findings (``omniAssetValidator:<rule>``).
ASSET_VALIDATOR = "omniAssetValidator"


def usd_validators():
    """Names of every validator registered with ``UsdValidation`` (all of usd-core's plugins), sorted,
    except usdexpr's own ``usdExpr:`` ones (run on subjects only)."""
    from pxr import UsdValidation as V

    reg = V.ValidationRegistry()
    names = {v.GetMetadata().name for v in reg.GetOrLoadAllValidators()}
    return sorted(n for n in names if not n.startswith("usdExpr:"))


def _import_asset_validator():
    """``omni.asset_validator``, or None when it is not installed.

    Its CLI module calls ``logging.basicConfig(stream=sys.stdout)`` on import; a
    handler on the root logger during the import makes that a no-op, so its
    log lines never reach stdout.
    """
    import logging

    root = logging.getLogger()
    guard = logging.NullHandler()
    root.addHandler(guard)
    try:
        import omni.asset_validator as oav
    except ImportError:
        return None
    finally:
        root.removeHandler(guard)
    logging.getLogger("omni").setLevel(logging.WARNING)
    return oav


def asset_validator_findings(path):
    """Run NVIDIA's Omniverse Asset Validator (every default rule) on the stage at ``path``.

    Returns
    -------
    list of Finding
        Its failures and errors as errors, its warnings as warnings (check
        ``omniAssetValidator:<rule>``); one ``info`` finding when the validator
        is not installed (``pip install omniverse-asset-validator``).
    """
    oav = _import_asset_validator()
    if oav is None:
        return [Finding("info", ASSET_VALIDATOR, "not installed, skipped; pip install omniverse-asset-validator "
                                                 "(or usdexpr's test extra) to run it")]
    engine = oav.ValidationEngine(init_rules=True)
    results = engine.validate(str(path))
    rows, seen = [], set()
    for issue in results.issues():
        sev = issue.severity
        if sev in (oav.IssueSeverity.ERROR, oav.IssueSeverity.FAILURE):
            level = "error"
        elif sev == oav.IssueSeverity.WARNING:
            level = "warning"
        else:
            continue
        rule = getattr(issue.rule, "__name__", None) or str(issue.rule)
        at = getattr(issue.at, "path", None) if issue.at is not None else None
        msg = f"{issue.message}" + (f" (at {at})" if at is not None and str(at) not in str(issue.message) else "")
        key = (level, rule, msg)
        if key not in seen:
            seen.add(key)
            rows.append(Finding(level, f"{ASSET_VALIDATOR}:{rule}", msg))
    return rows

#: Fraction of the face outline's pixels that the region mask must cover.
MASK_COVERAGE = 0.99

#: Orthonormality tolerance of the stored PCA bases (double precision, stored as text with 17 digits).
BASIS_ORTHO_TOL = 1e-6


@dataclass
class Finding:
    """One validation finding: severity ``error`` or ``warning``, the check's name, a message."""

    severity: str
    check: str
    message: str

    def __str__(self):
        return f"{self.severity.upper()}: [{self.check}] {self.message}"


class _Collector:
    def __init__(self, stage):
        self.stage = stage
        self.rows = []

    def error(self, msg, path="/"):
        self.rows.append(("error", msg, path))

    def warn(self, msg, path="/"):
        self.rows.append(("warning", msg, path))


def _root(stage):
    prim = stage.GetDefaultPrim()
    return prim if prim and prim.HasAPI("ExprSubjectAPI") else None


def _layout(stage, out):
    from .subject import read_layout_prim

    root = _root(stage)
    if root is None:
        return None
    try:
        return read_layout_prim(root.GetChild("Layout"), stage.GetRootLayer().identifier)
    except UsdExprError as exc:
        out.error(str(exc), "/Subject/Layout")
        return None


def check_structure(stage, out):
    """The default prim is /Subject, a component with ExprSubjectAPI, a Layout and Examples."""
    from pxr import Kind, Usd, UsdGeom

    prim = stage.GetDefaultPrim()
    if not prim:
        out.error("no defaultPrim; a subject asset's defaultPrim is /Subject")
        return
    if not prim.HasAPI("ExprSubjectAPI"):
        out.error(f"default prim {prim.GetPath()} has no ExprSubjectAPI: not a subject asset", str(prim.GetPath()))
        return
    if Usd.ModelAPI(prim).GetKind() != Kind.Tokens.component:
        out.error(f"{prim.GetPath()} kind is {Usd.ModelAPI(prim).GetKind()!r}, a subject asset is 'component'",
                  str(prim.GetPath()))
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.y:
        out.warn(f"upAxis is {UsdGeom.GetStageUpAxis(stage)}, usdexpr writes Y")
    for child, api in (("Layout", "ExprLayoutAPI"), ("Examples", None), ("FeatureSets", None)):
        c = prim.GetChild(child)
        if not c:
            out.error(f"{prim.GetPath()}/{child} is missing", str(prim.GetPath()))
        elif api and not c.HasAPI(api):
            out.error(f"{c.GetPath()} has no {api}", str(c.GetPath()))
    for p in (prim.GetChild("Examples").GetChildren() if prim.GetChild("Examples") else []):
        if not p.HasAPI("ExprExampleAPI"):
            out.error(f"{p.GetPath()} has no ExprExampleAPI", str(p.GetPath()))


def _check_against_shipped(layout, out):
    """Warn when a subject recorded an older version of a shipped layout (what the current one adds)."""
    from .layouts import available_layouts, load_layout

    if layout.name not in available_layouts():
        return
    shipped = load_layout(layout.name)
    if shipped.n != layout.n:
        return
    news = []
    had, has = [r.name for r in layout.regions], [r.name for r in shipped.regions]
    if had != has:
        news.append(f"its regions are {', '.join(has)} (the subject has {', '.join(had)})")
    else:
        newer = [r.name for r, s in zip(layout.regions, shipped.regions) if len(s.anchors) and not len(r.anchors)]
        if newer:
            news.append(f"{', '.join(newer)} are layers in the current one (drawn behind their opening, moved "
                        "rigidly by their anchors)")
    if len(shipped.contour_indices) and not len(layout.contour_indices):
        news.append(f"its warp follows the eye openings' curves ({len(shipped.contour_indices)} contour points)")
    if news:
        out.warn(f"built with an older {layout.name} layout: {'; '.join(news)}; rebuild the subject with "
                 "usdexpr build to use them", "/Subject/Layout")


def check_layout(stage, out):
    """The recorded layout is consistent and every point array has the layout's point count."""
    from .layouts import check_layout as _check

    layout = _layout(stage, out)
    root = _root(stage)
    if layout is None or root is None:
        return
    try:
        _check(layout, "/Subject/Layout")
    except UsdExprError as exc:
        out.error(str(exc), "/Subject/Layout")
    _check_against_shipped(layout, out)
    n = layout.n
    levels = [s.level for s in layout.feature_sets]
    if (levels.count(0), levels.count(1), levels.count(2)) != (1, 4, 16):
        out.warn(f"feature sets per level are {levels.count(0)}/{levels.count(1)}/{levels.count(2)}, "
                 "the paper's hierarchy has 1/4/16", "/Subject/FeatureSets")
    for name in ("expr:standard", "expr:trainingNeutral"):
        v = root.GetAttribute(name).Get()
        if v is None or len(v) != n:
            out.error(f"{name} has {0 if v is None else len(v)} points, the layout has {n}", "/Subject")
    idx = sorted(int(r.GetAttribute("expr:maskIndex").Get() or 0)
                 for r in root.GetChild("Layout").GetChild("Regions").GetChildren()) \
        if root.GetChild("Layout").GetChild("Regions") else []
    if idx != list(range(1, len(idx) + 1)):
        out.error(f"region mask indices must be 1..{len(idx)}, got {idx}", "/Subject/Layout/Regions")


def check_examples(stage, out):
    """The neutral exists, at least two face examples, points finite and inside the image, textures
    readable at the subject's size, and no example's triangles fold against the standard shape beyond
    what a small relaxation repairs (a warning when they fold at all, as the build warns)."""
    from ..core.standard import repair_folds, triangle_text
    from .examples import check_in_image
    from .images import image_spec

    root = _root(stage)
    layout = _layout(stage, _Collector(stage)) if root is not None else None
    if root is None or layout is None:
        return
    base = stage_folder(stage)
    w, h = root.GetAttribute("expr:imageSize").Get()
    ex_root = root.GetChild("Examples")
    prims = ex_root.GetChildren() if ex_root else []
    names = [expr_name(p) for p in prims]
    roles = [str(p.GetAttribute("expr:role").Get()) for p in prims]
    neutral = root.GetAttribute("expr:neutral").Get()
    if neutral not in names:
        out.error(f"neutral example {neutral!r} is not among the examples {names}", "/Subject")
    elif roles[names.index(neutral)] != "face":
        out.error(f"neutral example {neutral!r} has role {roles[names.index(neutral)]!r}, needs 'face'", "/Subject")
    if roles.count("face") < 2:
        out.error(f"{roles.count('face')} face examples; synthesis needs at least two", "/Subject/Examples")
    if roles.count("teeth") == 0:
        out.warn("no teeth examples: the mouth interior cannot be synthesized (sec. 8)", "/Subject/Examples")
    std = np.asarray(root.GetAttribute("expr:standard").Get() or [], np.float64).reshape(-1, 2)
    for p, name, role in zip(prims, names, roles):
        path = str(p.GetPath())
        if role not in ("face", "teeth"):
            out.error(f"example {name!r} role {role!r}; valid: face, teeth", path)
        pts = np.asarray(p.GetAttribute("expr:points").Get() or [], np.float64).reshape(-1, 2)
        if len(pts) != layout.n:
            out.error(f"example {name!r} has {len(pts)} points, the layout has {layout.n}", path)
            continue
        if not np.isfinite(pts).all():
            out.error(f"example {name!r} has NaN or infinite points", path)
            continue
        try:
            check_in_image(pts, f"example {name!r}", (w, h))
        except UsdExprError as exc:
            out.error(str(exc), path)
        if len(std) == layout.n:
            fix = repair_folds(layout, pts, std)
            if not fix.usable:
                out.error(f"example {name!r}: {len(fix.folded)} triangles fold against the standard shape "
                          f"(first: points {triangle_text(layout, layout.triangles[fix.folded[0]])}) and relaxing them would "
                          f"move a point by {fix.moved:.1f} px: its points cross each other; rebuild without it",
                          path)
            elif len(fix.folded):
                # what build accepts: a turned head's silhouette, a blink (aligned through relaxed points)
                out.warn(f"example {name!r}: {len(fix.folded)} triangles fold against the standard shape "
                         f"(first: points {triangle_text(layout, layout.triangles[fix.folded[0]])}); the build aligned it "
                         f"through points relaxed by at most {fix.moved:.1f} px", path)
        attrs = [("expr:texture", "texture", 3)]
        if layout.layered_regions():
            attrs += [("expr:layerTexture", "layer texture", 4), ("expr:lowerLayerTexture", "lower layer texture", 4)]
        for attr, what, channels in attrs:
            rel, tex = authored_asset(p, attr, base)
            if tex is None:
                hint = "; rebuild the subject (its layout has layered regions)" if channels == 4 else ""
                out.error(f"example {name!r} has no {attr}{hint}", path)
                continue
            if not tex.is_file():
                out.error(f"example {name!r} {what} {rel} does not exist", path)
                continue
            try:
                spec = image_spec(tex)
            except UsdExprError as exc:
                out.error(f"example {name!r} {what}: {exc}", path)
                continue
            if (spec[0], spec[1]) != (w, h):
                out.error(f"example {name!r} {what} {rel} is {spec[0]}x{spec[1]}, the subject is {w}x{h}", path)
            if spec[2] < channels:
                out.error(f"example {name!r} {what} {rel} has {spec[2]} channels, needs {channels}", path)


#: The subject's maps: region mask, boundary weight map, blend regions, the unwarped neutral photo.
SUBJECT_MAPS = ("expr:mask", "expr:blendWeight", "expr:blendRegions", "expr:neutralImage")


def subject_maps(root, base, size, out, read):
    """The subject's maps (:data:`SUBJECT_MAPS`) that are set, exist, read and have the subject's size.

    ``read(path) -> (value, (width, height))`` reads one; every map that fails is reported on
    ``out`` (not set, missing, unreadable, another size). Returns ``{attr: value}``.
    """
    w, h = size
    found = {}
    for attr in SUBJECT_MAPS:
        rel, p = authored_asset(root, attr, base)
        if p is None:
            out.error(f"{attr} is not set", "/Subject")
            continue
        if not p.is_file():
            out.error(f"{attr} file {rel} does not exist", "/Subject")
            continue
        try:
            value, (sw, sh) = read(p)
        except UsdExprError as exc:
            out.error(f"{attr}: {exc}", "/Subject")
            continue
        if (sw, sh) != (w, h):
            out.error(f"{attr} {rel} is {sw}x{sh}, the subject is {w}x{h}", "/Subject")
            continue
        found[attr] = value
    return found


def check_maps(stage, out):
    """Mask and weight map exist at the subject's size, agree with each other and the layout, and
    the mask covers the face outline."""
    from ..core import regions
    from .images import read_image

    root = _root(stage)
    layout = _layout(stage, _Collector(stage)) if root is not None else None
    if root is None or layout is None:
        return
    base = stage_folder(stage)
    w, h = root.GetAttribute("expr:imageSize").Get()
    def read(p):
        img = read_image(p, channels=None)
        return img, (img.shape[1], img.shape[0])

    imgs = subject_maps(root, base, (w, h), out, read)
    if "expr:mask" not in imgs:
        return
    mask = np.rint(imgs["expr:mask"][:, :, 0] * 65535.0).astype(np.int64)
    k = len(layout.regions)
    if mask.max() > k:
        out.error(f"mask has region id {int(mask.max())}, the layout has {k} regions", "/Subject")
        return
    std = np.asarray(root.GetAttribute("expr:standard").Get() or [], np.float64).reshape(-1, 2)
    if len(std) == layout.n:
        face = regions.face_mask(std, layout, (w, h))
        cover = float((mask[face] > 0).mean()) if face.any() else 0.0
        if cover < MASK_COVERAGE:
            out.error(f"the mask covers {100 * cover:.1f}% of the face outline, needs {100 * MASK_COVERAGE:.0f}%",
                      "/Subject")
        expect = regions.rasterize_mask(std, layout, (w, h))
        diff = float((expect != mask).mean())
        if diff > 0.001:
            out.error(f"the mask differs from the layout's regions on the standard shape at {100 * diff:.2f}% "
                      "of the pixels", "/Subject")
    for i, r in enumerate(layout.regions):
        if not (mask == i + 1).any():
            (out.warn if r.teeth else out.error)(f"region {r.name!r} has no pixels in the mask", "/Subject")
    if "expr:blendWeight" in imgs and "expr:blendRegions" in imgs:
        ab = np.rint(imgs["expr:blendRegions"] * 65535.0).astype(np.int64)
        for msg in regions.region_masks_consistent(mask, imgs["expr:blendWeight"][:, :, 0], ab[:, :, 0],
                                                   ab[:, :, 1], layout):
            out.error(f"weight map: {msg}", "/Subject")


def _read_basis(prim, k, label, out):
    """``(basis (2k, c), variance (c,))`` of a PCA basis prim over ``k`` points, or None with an error when
    its mean, basis and variance sizes disagree."""
    mean = prim.GetAttribute("expr:mean").Get() or []
    c = int(prim.GetAttribute("expr:components").Get() or 0)
    basis = np.asarray(prim.GetAttribute("expr:basis").Get() or [], np.float64)
    var = np.asarray(prim.GetAttribute("expr:variance").Get() or [], np.float64)
    if len(mean) != 2 * k or basis.size != 2 * k * c or len(var) != c:
        out.error(f"{label}: mean {len(mean)}, basis {basis.size}, variance {len(var)} values; "
                  f"expected {2 * k}, {2 * k}x{c}, {c} for {k} points and {c} components", str(prim.GetPath()))
        return None
    return basis.reshape(2 * k, c), var


def _orthonormality_error(basis):
    """max |B^T B - I| of a (d, c) basis."""
    return float(np.abs(basis.T @ basis - np.eye(basis.shape[1])).max())


def check_bases(stage, out):
    """Every feature set has a PCA basis of the right size with orthonormal columns; so has the shape prior."""
    root = _root(stage)
    if root is None:
        return
    fs_root = root.GetChild("FeatureSets")
    for p in (fs_root.GetChildren() if fs_root else []):
        path = str(p.GetPath())
        if p.GetAttribute("expr:mean").Get() is None:
            out.error(f"feature set {p.GetName()} has no PCA basis (expr:mean, expr:basis)", path)
            continue
        got = _read_basis(p, len(p.GetAttribute("expr:points").Get() or []), f"feature set {p.GetName()}", out)
        if got is None:
            continue
        b, var = got
        if b.shape[1] == 0:
            out.warn(f"feature set {p.GetName()} has no principal components (no motion in training)", path)
            continue
        err = _orthonormality_error(b)
        if err > BASIS_ORTHO_TOL:
            out.error(f"feature set {p.GetName()}: basis columns are not orthonormal (max |B^T B - I| = {err:.2e})",
                      path)
        if (var < 0).any() or (np.diff(var) > 1e-9 * max(var.max(), 1.0)).any():
            out.warn(f"feature set {p.GetName()}: variances are not non-negative and descending", path)
    prior = root.GetChild("ShapePrior")
    layout = _layout(stage, _Collector(stage)) if prior else None
    if layout is None:
        return
    got = _read_basis(prior, layout.n, "shape prior", out)
    if got is None or got[0].shape[1] == 0:
        return
    b, var = got
    if not np.all(var > 0) or _orthonormality_error(b) > BASIS_ORTHO_TOL:
        out.error("shape prior: variances must be positive and the basis columns orthonormal", str(prior.GetPath()))
    samples = prior.GetAttribute("expr:samples").Get() if prior.GetAttribute("expr:samples") else None
    if samples is None:
        out.warn("shape prior: no expr:samples (an older build), so --inference prior falls back to the global "
                 "Gaussian; rebuild the subject with usdexpr build", str(prior.GetPath()))
    elif len(samples) % b.shape[1] or len(samples) < 2 * b.shape[1]:
        out.error(f"shape prior: expr:samples has {len(samples)} values; expected m x {b.shape[1]} "
                  f"(m >= 2 expressions, {b.shape[1]} components)", str(prior.GetPath()))


def check_asset_paths(stage, out):
    """Asset paths are relative (the asset can move) and resolve to existing files."""
    from pxr import Sdf

    base = stage_folder(stage)
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            if attr.GetTypeName() != Sdf.ValueTypeNames.Asset:
                continue
            v = attr.Get()
            if v is None or not v.path:
                continue
            if Path(v.path).is_absolute():
                out.warn(f"{attr.GetPath()} is an absolute path ({v.path}); the asset will not relocate",
                         str(prim.GetPath()))
            target = Path(v.resolvedPath) if v.resolvedPath else base / v.path
            if not target.is_file():
                out.error(f"{attr.GetPath()} -> {v.path} does not exist", str(prim.GetPath()))


#: name -> (check function). The doc of each validator is the function's docstring.
SUBJECT_CHECKS = {
    "usdExpr:SubjectStructure": check_structure,
    "usdExpr:SubjectLayout": check_layout,
    "usdExpr:SubjectExamples": check_examples,
    "usdExpr:SubjectMaps": check_maps,
    "usdExpr:SubjectBases": check_bases,
    "usdExpr:SubjectAssetPaths": check_asset_paths,
}


def _task(fn):
    def task(stage, time_range=None):
        from pxr import Sdf
        from pxr import UsdValidation as V

        out = _Collector(stage)
        try:
            fn(stage, out)
        except Exception as exc:  # a check that crashes is itself a finding, not a traceback
            out.error(f"check failed: {type(exc).__name__}: {exc}")
        kinds = {"error": V.ValidationErrorType.Error, "warning": V.ValidationErrorType.Warn}
        return [V.ValidationError(sev, kinds[sev], [V.ValidationErrorSite(stage, Sdf.Path(path))], msg)
                for sev, msg, path in out.rows]
    return task


def register_validators():
    """Register the subject validators with ``UsdValidation`` (idempotent). Returns their names."""
    from pxr import UsdValidation as V

    reg = V.ValidationRegistry()
    for name, fn in SUBJECT_CHECKS.items():
        if reg.HasValidator(name):
            continue
        doc = " ".join((fn.__doc__ or name).split())
        md = V.ValidatorMetadata(name=name, doc=doc, keywords=["usdExpr", "subject"], schemaTypes=[],
                                 isSuite=False)
        reg.RegisterStageValidator(md, _task(fn))
    return list(SUBJECT_CHECKS)


def _usd_findings(stage, names):
    from pxr import UsdValidation as V

    reg = V.ValidationRegistry()
    have = [n for n in names if reg.HasValidator(n)]
    validators = reg.GetOrLoadValidatorsByName(have)
    rows = []
    for v in validators:
        for e in V.ValidationContext([v]).Validate(stage):
            t = e.GetType()
            if t == V.ValidationErrorType.Error:
                sev = "error"
            elif t == V.ValidationErrorType.Warn:
                sev = "warning"
            else:
                continue
            rows.append(Finding(sev, v.GetMetadata().name, e.GetMessage()))
    return rows


def validate_stage(path, asset_validator=True):
    """Validate a subject, driver or shot stage.

    Runs every registered ``UsdValidation`` validator (:func:`usd_validators`),
    usdexpr's own checks of the stage's kind and, with ``asset_validator``,
    NVIDIA's Omniverse Asset Validator (:func:`asset_validator_findings`).

    Returns
    -------
    kind : str
        'subject', 'driver', 'shot' or 'unknown'.
    findings : list of Finding
    """
    from .subject import stage_kind

    try:
        stage = open_stage(path)
    except StageError as exc:
        return "unknown", [Finding("error", "usdExpr:Open", str(exc))]
    kind = stage_kind(stage)
    findings = _usd_findings(stage, usd_validators())
    if kind == "subject":
        names = register_validators()
        findings += _usd_findings(stage, names)
    elif kind == "driver":
        from .driver import check_driver

        findings += [Finding(sev, "usdExpr:Driver", msg) for sev, msg in check_driver(path)]
    elif kind == "shot":
        from .shot import check_shot

        findings += [Finding(sev, "usdExpr:Shot", msg) for sev, msg in check_shot(path)]
    else:
        findings.append(Finding("error", "usdExpr:Kind", f"{path}: neither a subject, a driver nor a shot stage "
                                "(its default prim has no ExprSubjectAPI or ExprDriverAPI and is not /Shot)"))
    if asset_validator:
        findings += asset_validator_findings(path)
    return kind, findings

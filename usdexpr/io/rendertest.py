"""Image and folder comparison on files, and render-comparison tests from a manifest.

Two layers:

* :func:`compare_files` / :func:`compare_folders`: compare an image with a
  reference image, or a folder of numbered frames with a reference folder
  (frames matched by file name without extension; a frame only in one of the
  two is a failure named ``missing`` or ``extra``), and write a heat-colour
  diff image for each failing frame.
* :func:`load_manifest` / :func:`run_manifest`: a render-test manifest, a
  folder with ``rendertest.json`` or ``rendertest.toml``, lists cases; each is
  rendered (a stage through ``usdexpr render``, or any command that writes
  images), compared with its references and reported in HTML. See
  :func:`load_manifest` for the format.
"""

import html
import json
import math
import re
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import imagediff
from ..errors import ImageReadError, InputError
from .atomic import write_bytes, write_text
from .images import IMAGE_EXTENSIONS, read_image, write_image

#: Channel names used in messages.
CHANNEL_NAMES = "RGBA"

#: Frame statuses that count as passing.
PASSING = ("pass", "warn")


@dataclass
class FrameResult:
    """The outcome of one frame.

    Attributes
    ----------
    name : str
        The frame's file name without extension.
    status : {'pass', 'warn', 'fail', 'missing', 'extra', 'size', 'error'}
        ``missing``: in the reference only; ``extra``: in the result only;
        ``size``: the two differ in size; ``error``: unreadable (render tests).
    result, reference, diff : Path or None
    stats : imagediff.DiffStats or None
    message : str
    """

    name: str
    status: str
    result: Path = None
    reference: Path = None
    stats: imagediff.DiffStats = None
    diff: Path = None
    message: str = ""

    @property
    def passed(self):
        return self.status in PASSING

    def to_dict(self):
        return {"name": self.name, "status": self.status, "passed": self.passed,
                "result": None if self.result is None else str(self.result),
                "reference": None if self.reference is None else str(self.reference),
                "diff": None if self.diff is None else str(self.diff),
                "message": self.message, "stats": None if self.stats is None else self.stats.to_dict()}


def image_files(folder):
    """The image files directly in ``folder``, by name without extension.

    Parameters
    ----------
    folder : Path

    Returns
    -------
    dict of str to Path, sorted by name

    Raises
    ------
    InputError
        When two files share a name with different extensions (ambiguous).
    """
    folder = Path(folder)
    found = {}
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.name.startswith(".") or p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        if p.stem in found:
            raise InputError(f"{folder}: frame {p.stem!r} is ambiguous ({found[p.stem].name} and {p.name}); "
                             "valid: one image file per frame name")
        found[p.stem] = p
    return dict(sorted(found.items()))


def reference_files(folder, variant=None):
    """Reference frames of ``folder``, preferring ``folder/variant/NAME.*`` when present.

    Parameters
    ----------
    folder : Path
    variant : str or None
        A renderer key (see :func:`renderer_key`).

    Returns
    -------
    dict of str to Path
        Every frame name of the default set and of the variant set.
    """
    refs = image_files(folder) if Path(folder).is_dir() else {}
    if variant:
        vdir = Path(folder) / variant
        if vdir.is_dir():
            refs.update(image_files(vdir))
    return dict(sorted(refs.items()))


def channel_name(c):
    return CHANNEL_NAMES[c] if c < len(CHANNEL_NAMES) else f"channel {c}"


def diff_path(diff_dir, name):
    return Path(diff_dir) / f"{name}.diff.png"


def compare_files(result, reference, thresholds=None, diff_dir=None, name=None):
    """Compare one result image with its reference.

    Parameters
    ----------
    result, reference : Path
    thresholds : imagediff.Thresholds, optional
    diff_dir : Path, optional
        Where ``NAME.diff.png`` is written when the frame fails.
    name : str, optional
        Frame name; the result's file name without extension by default.

    Returns
    -------
    FrameResult
        Status ``pass``, ``warn``, ``fail`` or ``size``.

    Raises
    ------
    ImageReadError
        When either file cannot be read.
    """
    t = thresholds or imagediff.Thresholds()
    result, reference = Path(result), Path(reference)
    name = name or result.stem
    a = read_image(result, channels=None)
    b = read_image(reference, channels=None)
    if a.shape[:2] != b.shape[:2]:
        return FrameResult(name, "size", result, reference,
                           message=f"size differs: result {a.shape[1]}x{a.shape[0]}, "
                                   f"reference {b.shape[1]}x{b.shape[0]}")
    stats = imagediff.compare(a, b, t)
    fr = FrameResult(name, stats.status, result, reference, stats, message="; ".join(stats.reasons))
    if diff_dir is not None and not fr.passed:
        fr.diff = write_image(diff_path(diff_dir, name), imagediff.diff_image(a, b))
    return fr


def compare_folders(result_dir, reference_dir, thresholds=None, diff_dir=None, variant=None, on_error="raise"):
    """Compare a folder of frames with a reference folder, frame by frame.

    Parameters
    ----------
    result_dir, reference_dir : Path
    thresholds : imagediff.Thresholds, optional
    diff_dir : Path, optional
        Diff images of failing frames go here.
    variant : str, optional
        Renderer key: ``reference_dir/variant/NAME.*`` is preferred to
        ``reference_dir/NAME.*``.
    on_error : {'raise', 'record'}
        An unreadable image raises :class:`ImageReadError`, or is recorded as a
        frame with status ``error``.

    Returns
    -------
    list of FrameResult
        Sorted by frame name.
    """
    results = image_files(result_dir)
    refs = reference_files(reference_dir, variant)
    frames = []
    for name in sorted(set(results) | set(refs)):
        if name not in results:
            frames.append(FrameResult(name, "missing", None, refs[name],
                                      message="missing from the result"))
        elif name not in refs:
            frames.append(FrameResult(name, "extra", results[name], None,
                                      message="extra: not in the reference"))
        else:
            try:
                frames.append(compare_files(results[name], refs[name], thresholds, diff_dir, name))
            except ImageReadError as exc:
                if on_error == "raise":
                    raise
                frames.append(FrameResult(name, "error", results[name], refs[name], message=str(exc)))
    return frames


def format_frame(fr, show_diff=True):
    """One line of statistics for a frame (with the diff image's path when ``show_diff``)."""
    head = f"{fr.status.upper():<7} {fr.name}"
    s = fr.stats
    if s is None:
        return f"{head}  {fr.message}"
    line = (f"{head}  mean {s.mean_error:.3g}  rms {s.rms_error:.3g}  PSNR {s.psnr:.2f} dB  "
            f"max {s.max_error:.3g}")
    if s.max_error:
        line += f" @ ({s.max_x}, {s.max_y}, {channel_name(s.max_c)})"
    line += f"  {s.n_fail} px ({s.percent_fail:.3g}%) failing"
    if s.metric != "abs" and s.metric_value is not None:
        line += f"  {s.metric} {s.metric_value:.5g}"
    if fr.message:
        line += f"  [{fr.message}]"
    if show_diff and fr.diff is not None:
        line += f"  diff: {fr.diff}"
    return line


def summarize(frames):
    """Counts over frames and the overall verdict.

    Returns
    -------
    dict
        ``{"passed": bool, "frames": N, "failed": n, "warned": n, "missing": [...],
        "extra": [...], "line": "PASSED: ..." or "FAILED: ..."}``.
    """
    failed = [f for f in frames if not f.passed]
    missing = [f.name for f in frames if f.status == "missing"]
    extra = [f.name for f in frames if f.status == "extra"]
    warned = sum(f.status == "warn" for f in frames)
    passed = not failed and bool(frames)
    if passed:
        line = f"PASSED: {len(frames)} frame{'s' * (len(frames) != 1)}"
        if warned:
            line += f" ({warned} with warnings)"
    else:
        kinds = []
        if missing:
            kinds.append(f"{len(missing)} missing")
        if extra:
            kinds.append(f"{len(extra)} extra")
        over = sum(f.status == "fail" for f in failed)
        if over:
            kinds.append(f"{over} over thresholds")
        other = len(failed) - len(missing) - len(extra) - over
        if other:
            kinds.append(f"{other} of different size or unreadable")
        line = f"FAILED: {len(failed)} of {len(frames)} frames failed" + (f" ({', '.join(kinds)})" if kinds else "")
        if not frames:
            line = "FAILED: no frames to compare"
    return {"passed": passed, "frames": len(frames), "failed": len(failed), "warned": warned,
            "missing": missing, "extra": extra, "line": line}


# ---------------------------------------------------------------- render-test manifests

#: Manifest file names looked for in a manifest folder.
MANIFEST_NAMES = ("rendertest.json", "rendertest.toml")

_CASE_KEYS = {"name", "stage", "frames", "render", "command", "outputs", "reference", "thresholds", "timeout"}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_THRESHOLD_KEYS = set(imagediff.Thresholds.__dataclass_fields__)


@dataclass
class Case:
    """One render-test case of a manifest.

    Attributes
    ----------
    name : str
    kind : {'stage', 'command'}
    argv : list of str
        The command, placeholders (``{out}``, ``{manifest}``, ``{python}``) not yet filled.
    outputs : str
        Folder of the produced images (placeholders allowed; relative to the manifest folder).
    reference : Path
        Reference folder (``ref/NAME`` by default); ``reference/<renderer key>/`` holds variants.
    thresholds : imagediff.Thresholds
    timeout : float
        Seconds the command may run.
    """

    name: str
    kind: str
    argv: list
    outputs: str
    reference: Path
    thresholds: imagediff.Thresholds
    timeout: float = 600.0


@dataclass
class Manifest:
    """A parsed render-test manifest: its file, its folder and its cases."""

    path: Path
    root: Path
    cases: list


def _manifest_error(path, msg):
    return InputError(f"{path}: {msg}")


def _thresholds(path, where, base, overrides):
    if overrides is None:
        return base
    if not isinstance(overrides, dict):
        raise _manifest_error(path, f"{where}: thresholds must be a table/object, got {overrides!r}")
    unknown = set(overrides) - _THRESHOLD_KEYS
    if unknown:
        raise _manifest_error(path, f"{where}: unknown threshold(s) {', '.join(sorted(unknown))}; valid: "
                                    f"{', '.join(sorted(_THRESHOLD_KEYS))}")
    vals = {k: getattr(base, k) for k in _THRESHOLD_KEYS}
    vals.update({k: (math.inf if v in ("inf", None) else v) for k, v in overrides.items()})
    try:
        return imagediff.Thresholds(**vals)
    except InputError as exc:
        raise _manifest_error(path, f"{where}: {exc}") from None


def _stage_argv(path, where, case):
    argv = ["usdexpr", "render", str(case["stage"]), "--out", "{out}"]
    if case.get("frames") is not None:
        argv += ["--frames", str(case["frames"])]
    render = case.get("render") or {}
    if not isinstance(render, dict):
        raise _manifest_error(path, f"{where}: render must be a table/object of `usdexpr render` options")
    for key, value in render.items():
        flag = "--" + str(key).replace("_", "-")
        if value is True:
            argv.append(flag)
        elif value is False or value is None:
            continue
        elif isinstance(value, (list, tuple)):
            argv += [flag, *map(str, value)]
        else:
            argv += [flag, str(value)]
    return argv


def load_manifest(path):
    """Read a render-test manifest.

    ``path`` is a folder holding ``rendertest.json`` or ``rendertest.toml``, or
    that file itself. Paths inside are relative to the manifest's folder. Format
    (JSON shown; TOML has the same keys, cases as ``[[cases]]``)::

        {"thresholds": {"fail": 0.004, "failpercent": 2, "hardfail": 0.012},
         "cases": [
           {"name": "shot", "stage": "shot.usda", "frames": "1-3",
            "render": {"size": "150x200"}},
           {"name": "synth", "command": ["usdexpr", "synth", "subject.usda", "p.json",
                                         "--out", "{out}/face.png"],
            "reference": "ref/synth", "thresholds": {"hardfail": 0.02}, "timeout": 120}]}

    A case is either a *stage* (rendered by ``usdexpr render STAGE --out {out}
    [--frames F] [--KEY VALUE for each render option]``) or a *command* (any
    argv list that writes images; ``outputs``, default ``{out}``, is where).
    Placeholders in ``command`` and ``outputs``: ``{out}`` a fresh empty folder
    for the case, ``{manifest}`` the manifest's folder, ``{python}`` the running
    interpreter; a leading ``usdexpr`` runs ``python -m usdexpr``. Commands run
    in the manifest's folder. ``reference`` defaults to ``ref/NAME``; frames are
    compared by file name without extension. Top-level ``thresholds`` apply to
    every case; a case's own override single keys (``"inf"`` for infinity).

    Returns
    -------
    Manifest

    Raises
    ------
    InputError
        Missing or malformed manifest, naming the file and the bad key.
    """
    path = Path(path)
    if path.is_dir():
        found = [path / n for n in MANIFEST_NAMES if (path / n).is_file()]
        if not found:
            raise InputError(f"{path}: no render-test manifest; valid: a folder with {' or '.join(MANIFEST_NAMES)}")
        if len(found) > 1:
            raise InputError(f"{path}: both {MANIFEST_NAMES[0]} and {MANIFEST_NAMES[1]}; keep one")
        path = found[0]
    if not path.is_file():
        raise InputError(f"{path}: render-test manifest does not exist")
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        else:
            data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise _manifest_error(path, f"cannot parse ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("cases"), list) or not data["cases"]:
        raise _manifest_error(path, "needs a non-empty list `cases`")
    unknown = set(data) - {"cases", "thresholds"}
    if unknown:
        raise _manifest_error(path, f"unknown top-level key(s) {', '.join(sorted(unknown))}; valid: cases, thresholds")
    root = path.parent.resolve()
    base = _thresholds(path, "thresholds", imagediff.Thresholds(), data.get("thresholds"))
    cases, names = [], set()
    for i, c in enumerate(data["cases"]):
        where = f"cases[{i}]"
        if not isinstance(c, dict):
            raise _manifest_error(path, f"{where} must be a table/object")
        bad = set(c) - _CASE_KEYS
        if bad:
            raise _manifest_error(path, f"{where}: unknown key(s) {', '.join(sorted(bad))}; valid: "
                                        f"{', '.join(sorted(_CASE_KEYS))}")
        name = c.get("name")
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise _manifest_error(path, f"{where}: name {name!r} is invalid; valid: letters, digits, _ . -")
        if name in names:
            raise _manifest_error(path, f"{where}: duplicate case name {name!r}")
        names.add(name)
        where = f"case {name!r}"
        if ("stage" in c) == ("command" in c):
            raise _manifest_error(path, f"{where}: give exactly one of `stage` or `command`")
        if "stage" in c:
            kind, argv = "stage", _stage_argv(path, where, c)
        else:
            kind, argv = "command", c["command"]
            if isinstance(argv, str) or not isinstance(argv, list) or not argv:
                raise _manifest_error(path, f"{where}: command must be a non-empty list of arguments")
            argv = [str(a) for a in argv]
            for key in ("frames", "render"):
                if key in c:
                    raise _manifest_error(path, f"{where}: `{key}` applies to stage cases only")
        timeout = c.get("timeout", 600)
        if not isinstance(timeout, (int, float)) or timeout <= 0:
            raise _manifest_error(path, f"{where}: timeout {timeout!r} is invalid; valid: seconds > 0")
        cases.append(Case(name=name, kind=kind, argv=argv, outputs=str(c.get("outputs", "{out}")),
                          reference=root / c.get("reference", f"ref/{name}"),
                          thresholds=_thresholds(path, where, base, c.get("thresholds")), timeout=float(timeout)))
    return Manifest(path=path, root=root, cases=cases)


def renderer_key(renderer):
    """A folder-safe key from an OpenGL renderer string.

    ``'llvmpipe (LLVM 15.0.6, 256 bits)'`` -> ``'llvmpipe'``;
    ``'NVIDIA GeForce RTX 3080/PCIe/SSE2'`` -> ``'nvidia-geforce-rtx-3080-pcie-sse2'``.
    The parenthesised part (driver build details) is dropped.
    """
    s = str(renderer).split("(")[0].strip().lower()
    s = re.sub(r"[^a-z0-9]+", "-", s).strip("-")
    return s or None


def current_renderer_key():
    """The renderer key of this machine's headless OpenGL, or None without one."""
    from ..errors import RenderError
    from ..render.offscreen import OffscreenRenderer

    try:
        with OffscreenRenderer(8, 8) as r:
            return renderer_key(r.renderer_string())
    except RenderError:
        return None


def _has_variant_dirs(case):
    return case.reference.is_dir() and any(p.is_dir() for p in case.reference.iterdir())


def needs_renderer_key(manifest):
    """True when some case's reference folder has subfolders (possible variants)."""
    return any(_has_variant_dirs(c) for c in manifest.cases)


@dataclass
class CaseResult:
    """The outcome of a case: ``status`` 'pass', 'fail' (a frame failed) or 'error' (no images)."""

    case: Case
    status: str
    frames: list = field(default_factory=list)
    argv: list = field(default_factory=list)
    returncode: int = None
    log: str = ""
    variant: str = None
    seconds: float = 0.0
    updated: list = field(default_factory=list)
    removed: list = field(default_factory=list)
    message: str = ""

    @property
    def passed(self):
        return self.status == "pass"

    def to_dict(self):
        return {"name": self.case.name, "kind": self.case.kind, "status": self.status, "passed": self.passed,
                "command": self.argv, "returncode": self.returncode, "variant": self.variant,
                "reference": str(self.case.reference), "thresholds": self.case.thresholds.to_dict(),
                "seconds": round(self.seconds, 3), "message": self.message, "updated": self.updated,
                "removed": self.removed, "frames": [f.to_dict() for f in self.frames],
                "summary": summarize(self.frames) if self.frames else None}


def _fill(template, out_dir, root):
    return template.replace("{out}", str(out_dir)).replace("{manifest}", str(root)).replace("{python}", sys.executable)


def case_argv(case, out_dir, root):
    """The command line of ``case`` with placeholders filled."""
    argv = [_fill(a, out_dir, root) for a in case.argv]
    if argv[0] == "usdexpr":
        argv = [sys.executable, "-m", "usdexpr", *argv[1:]]
    return argv


def run_case(case, root, work_dir, variant=None, diff_dir=None, update=False):
    """Produce a case's images, then compare them with the references (or update these).

    Parameters
    ----------
    case : Case
    root : Path
        The manifest's folder (the command's working directory).
    work_dir : Path
        ``work_dir/NAME`` becomes the case's ``{out}`` (must not exist yet).
    variant : str, optional
        Renderer key for reference variants.
    diff_dir : Path, optional
    update : bool
        Rewrite the references from the result instead of failing on differences.

    Returns
    -------
    CaseResult
    """
    import time

    out_dir = Path(work_dir) / case.name
    out_dir.mkdir(parents=True)
    argv = case_argv(case, out_dir, root)
    res = CaseResult(case=case, status="error", argv=argv, variant=variant)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(argv, cwd=root, capture_output=True, text=True, timeout=case.timeout,
                              stdin=subprocess.DEVNULL)
        res.returncode = proc.returncode
        res.log = (proc.stdout[-2000:] + proc.stderr[-4000:]).strip()
    except subprocess.TimeoutExpired:
        res.message = f"command ran past its timeout of {case.timeout:g} s"
    except OSError as exc:
        res.message = f"command cannot run ({exc})"
    res.seconds = time.perf_counter() - t0
    if res.message:
        return res
    if res.returncode != 0:
        res.message = f"command exited with status {res.returncode}"
        return res
    outputs = Path(_fill(case.outputs, out_dir, root))
    outputs = outputs if outputs.is_absolute() else root / outputs
    if not outputs.is_dir() or not image_files(outputs):
        res.message = f"the command wrote no images into {outputs}"
        return res
    if update:
        res.updated, res.removed = update_references(case, outputs, variant)
        res.status = "pass"
        res.message = f"references updated: {len(res.updated)} written, {len(res.removed)} removed"
        return res
    res.frames = compare_folders(outputs, case.reference, case.thresholds, diff_dir, variant, on_error="record")
    res.status = "pass" if summarize(res.frames)["passed"] else "fail"
    if not case.reference.is_dir():
        res.message = f"no reference folder {case.reference} (run with --update to create it)"
    return res


def update_references(case, outputs, variant=None):
    """Make the case's reference frames equal to the images in ``outputs``.

    Writes into ``reference/<variant>/`` when that folder exists, else into
    ``reference/``; a frame whose bytes are unchanged is not rewritten, and a
    frame of that folder that the result no longer has is removed.

    Returns
    -------
    written, removed : list of str
        Frame names.
    """
    target = case.reference
    if variant and (case.reference / variant).is_dir():
        target = case.reference / variant
    target.mkdir(parents=True, exist_ok=True)
    new = image_files(outputs)
    old = image_files(target)
    written, removed = [], []
    for name, src in new.items():
        data = src.read_bytes()
        dst = target / src.name
        if name in old and old[name] != dst:
            old[name].unlink()
        if not (dst.is_file() and dst.read_bytes() == data):
            write_bytes(dst, data)
            written.append(name)
    for name, p in old.items():
        if name not in new:
            p.unlink()
            removed.append(name)
    return written, removed


def _report_image(src, dst):
    """Copy an image into the report as a browser-viewable PNG; return its path."""
    src = Path(src)
    if src.suffix.lower() == ".png":
        write_bytes(dst, src.read_bytes())
    else:
        write_image(dst, np.clip(read_image(src, channels=None), 0, 1))
    return dst


def forget_paths_under(results, folder):
    """Set to None every frame path inside ``folder`` (a temporary folder about to be removed)."""
    folder = Path(folder).resolve()
    for r in results:
        for f in r.frames:
            for attr in ("result", "diff"):
                p = getattr(f, attr)
                if p is not None and Path(p).resolve().is_relative_to(folder):
                    setattr(f, attr, None)


def write_report(report_dir, manifest, results, work_dir=None):
    """Write ``report_dir/index.html`` and ``report_dir/report.json``.

    Each failing frame gets reference | result | diff images, copied under
    ``report_dir/images/CASE/`` and linked relatively, so the folder can be
    moved or archived as a whole.

    ``work_dir``: results' temporary folder; paths into it that the report did
    not copy are dropped from the frames (and from ``report.json``).

    Returns
    -------
    Path
        The HTML file.
    """
    report_dir = Path(report_dir)
    img_dir = report_dir / "images"
    esc = html.escape
    rows = []
    for r in results:
        badge = "pass" if r.passed else "fail"
        rows.append(f'<h2 class="{badge}">{esc(r.case.name)}: {esc(r.status.upper())}</h2>')
        rows.append(f"<p><code>{esc(' '.join(r.argv))}</code><br>reference: <code>{esc(str(r.case.reference))}"
                    f"</code>{' (variant ' + esc(r.variant) + ' preferred)' if r.variant else ''}; "
                    f"{r.seconds:.1f} s</p>")
        if r.message:
            rows.append(f"<p>{esc(r.message)}</p>")
        if r.log and (r.status == "error"):
            rows.append(f"<pre>{esc(r.log)}</pre>")
        if not r.frames:
            continue
        rows.append("<table><tr><th>frame</th><th>status</th><th>statistics</th></tr>")
        for f in r.frames:
            rows.append(f'<tr class="{"pass" if f.passed else "fail"}"><td>{esc(f.name)}</td>'
                        f"<td>{esc(f.status)}</td><td><code>{esc(format_frame(f, show_diff=False).split(None, 2)[-1])}</code></td></tr>")
        rows.append("</table>")
        for f in r.frames:
            if f.passed:
                continue
            cells = []
            for label, src in (("reference", f.reference), ("result", f.result), ("diff", f.diff)):
                if src is None or not Path(src).is_file():
                    cells.append(f"<td>{label}: none</td>")
                    continue
                dst = _report_image(src, img_dir / r.case.name / f"{f.name}.{label}.png")
                if label != "reference":  # the result and diff live in a temporary folder: point at the copy
                    setattr(f, label, dst)
                rel = dst.relative_to(report_dir).as_posix()
                cells.append(f'<td><a href="{esc(rel)}"><img src="{esc(rel)}" alt="{label}"></a><br>{label}</td>')
            rows.append(f"<h3>{esc(r.case.name)} / {esc(f.name)}: {esc(f.status)}</h3>"
                        f"<table class=\"imgs\"><tr>{''.join(cells)}</tr></table>")
    npass = sum(r.passed for r in results)
    title = f"usdexpr render-test: {npass} of {len(results)} cases passed"
    page = (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{esc(title)}</title><style>"
            "body{font-family:sans-serif;margin:1em}.pass{color:#070}.fail{color:#a00}"
            "td{padding:2px 8px;vertical-align:top}img{max-width:420px;image-rendering:pixelated}"
            "</style></head><body>\n"
            f"<h1>{esc(title)}</h1><p>manifest: <code>{esc(str(manifest.path))}</code></p>\n"
            + "\n".join(rows) + "\n</body></html>\n")
    out = report_dir / "index.html"
    write_text(out, page)
    if work_dir is not None:
        forget_paths_under(results, work_dir)
    write_text(report_dir / "report.json",
               json.dumps({"manifest": str(manifest.path), "passed": npass == len(results),
                           "cases": [r.to_dict() for r in results]}, indent=1, sort_keys=True, allow_nan=False)
               + "\n")
    return out


def run_manifest(manifest, report_dir=None, update=False, variant=None, cases=None, progress=None):
    """Run every case of a manifest (or those named in ``cases``).

    Results are produced in a temporary folder that is removed afterwards; the
    report keeps copies of the images it shows (the frames' ``result`` and
    ``diff`` point at those copies, or are None).

    Parameters
    ----------
    manifest : Manifest
    report_dir : Path, optional
    update : bool
    variant : str, optional
        Renderer key.
    cases : list of str, optional
    progress : callable(str), optional
        Called with a line before each case (the CLI prints it to stderr).

    Returns
    -------
    list of CaseResult
    """
    selected = manifest.cases
    if cases:
        names = {c.name for c in manifest.cases}
        unknown = [n for n in cases if n not in names]
        if unknown:
            raise InputError(f"{manifest.path}: no case(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
        selected = [c for c in manifest.cases if c.name in cases]
    results = []
    with tempfile.TemporaryDirectory(prefix="usdexpr-rendertest-") as work:
        for i, case in enumerate(selected):
            if progress:
                progress(f"[{i + 1}/{len(selected)}] {case.name}: {'updating' if update else 'running'}")
            diff_dir = None if report_dir is None else Path(work) / ".diffs" / case.name
            results.append(run_case(case, manifest.root, work, variant, diff_dir, update))
        if report_dir is not None:
            write_report(report_dir, manifest, results, work)
        forget_paths_under(results, work)
    return results

"""Render-comparison tests: run each case of a manifest, compare its images with the references.

A case's command renders images into a fresh folder (:func:`run_case`); its
frames are compared with the case's reference folder, preferring a
per-renderer variant ``REFERENCE/<renderer key>/`` (:func:`renderer_key`), or
the references are rewritten from them (:func:`update_references`).
:func:`run_manifest` runs a whole manifest and writes the report.
"""

import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError, RenderError
from ..io.atomic import write_bytes
from .frames import compare_folders, image_files, summarize
from .manifest import Case
from .report import forget_paths_under, write_report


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


def choose_variant(manifest, key=None):
    """The reference variant to prefer when running ``manifest``.

    Parameters
    ----------
    manifest : Manifest
    key : str, optional
        A renderer string or key (sanitised by :func:`renderer_key`); ``'none'``
        for the default references only.

    Returns
    -------
    str or None
        ``key`` sanitised; without it, this machine's renderer key when some
        case's reference folder has subfolders, else None.
    """
    if key is not None:
        return None if key.lower() == "none" else renderer_key(key)
    if needs_renderer_key(manifest):
        return current_renderer_key()
    return None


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
        """True for status ``pass``."""
        return self.status == "pass"

    def to_dict(self):
        """A JSON-safe dict of the case, its command, its frames and their summary."""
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

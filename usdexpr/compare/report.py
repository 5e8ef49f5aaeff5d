"""The render-test report: ``index.html`` with reference | result | diff of each failing frame, and ``report.json``."""

import html
import json
from pathlib import Path

import numpy as np

from ..io.atomic import write_bytes, write_text
from ..io.images import read_image, write_image
from .frames import format_frame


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

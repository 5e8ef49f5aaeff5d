"""Render-test manifests: a folder with ``rendertest.json`` or ``rendertest.toml`` listing cases.

:func:`load_manifest` reads and checks one (see it for the format); each case
is run by :func:`usdexpr.compare.rendertest.run_case`.
"""

import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from . import imagediff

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

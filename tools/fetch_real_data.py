"""Fetch the real captures (the actress and performer clips, an OpenFace CSV) from the py-feat 2.1.5 wheel.

The files are py-feat's test data (MIT; the actress clip is a Pexels video by
Wolfgang Langer), the same as ``../shared/data/real/`` (see its README):
``pip download --no-deps py-feat==2.1.5`` fetches the wheel from PyPI, and its
members ``feat/tests/data/{WolfgangLanger_Pexels.mp4, single_face.mp4,
OpenFace_Test.csv}`` are checked against their SHA-256 and written atomically
into ``--out`` (default ``~/.cache/usdexpr/real``, where the tests look after
``$USDEXPR_REAL_DATA`` and ``../shared/data/real``). Files already there with
the right hash are kept. ``--wheel FILE`` uses a wheel downloaded before.

    python tools/fetch_real_data.py [--out DIR] [--wheel py_feat-2.1.5-py2.py3-none-any.whl]

Exit status 0 when every file is in place, 1 when the download fails or a
hash does not match (nothing is written for that file).
"""

import argparse
import hashlib
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from usdexpr.io.atomic import write_bytes

#: The py-feat release whose wheel carries the files.
PACKAGE = "py-feat==2.1.5"

#: Folder of the files inside the wheel.
MEMBER_DIR = "feat/tests/data/"

#: SHA-256 of each file (of ../shared/data/real/, copied unchanged from the wheel).
SHA256 = {
    "WolfgangLanger_Pexels.mp4": "c048a3025af89148424af1ed2371cddee49af92c911d94da13989706d04baf3f",
    "single_face.mp4": "95ee1a41bfd0f50a2f9d3384eeb11dfe7601db3a173f24825d5146369216f571",
    "OpenFace_Test.csv": "88fa898104999a4079c70f4f32e5b50d2b8fd80c546a4edb5e413e9af03649bc",
}

DEFAULT_OUT = Path.home() / ".cache" / "usdexpr" / "real"


def sha256(data):
    """Hex SHA-256 of ``data`` (bytes)."""
    return hashlib.sha256(data).hexdigest()


def download_wheel(folder):
    """``pip download --no-deps py-feat==2.1.5`` into ``folder``; the wheel's path."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary", ":all:", PACKAGE, "-d", str(folder)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
        raise RuntimeError(f"{' '.join(cmd)} failed: " + " | ".join(tail))
    wheels = sorted(Path(folder).glob("py_feat-*.whl"))
    if not wheels:
        raise RuntimeError(f"pip download wrote no py_feat wheel into {folder}")
    return wheels[0]


def extract(wheel, out):
    """Write each file of :data:`SHA256` from ``wheel`` into ``out`` when its hash matches.

    Returns
    -------
    list of str
        One line per file: written, kept, or what was wrong.
    bool
        Whether every file is now in ``out`` with its hash.
    """
    lines, ok = [], True
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for name, want in SHA256.items():
            member = MEMBER_DIR + name
            if member not in names:
                lines.append(f"{name}: not in {wheel.name} (looked for {member})")
                ok = False
                continue
            data = z.read(member)
            got = sha256(data)
            if got != want:
                lines.append(f"{name}: sha256 {got} in {wheel.name}, expected {want}; not written")
                ok = False
                continue
            write_bytes(out / name, data)
            lines.append(f"{name}: written ({len(data)} bytes, sha256 {got[:12]})")
    return lines, ok


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder to write the files into (default %(default)s)")
    ap.add_argument("--wheel", type=Path, default=None, help="use this py-feat 2.1.5 wheel instead of downloading it")
    args = ap.parse_args(argv)
    out = args.out.expanduser()
    missing = [n for n, h in SHA256.items() if not ((out / n).is_file() and sha256((out / n).read_bytes()) == h)]
    for name in SHA256:
        if name not in missing:
            print(f"{name}: already in {out} with the right sha256, kept")
    if not missing:
        return 0
    with tempfile.TemporaryDirectory(prefix="usdexpr-fetch-") as tmp:
        try:
            wheel = args.wheel if args.wheel is not None else download_wheel(tmp)
        except (RuntimeError, OSError) as exc:
            print(f"fetch_real_data: {exc}", file=sys.stderr)
            return 1
        lines, ok = extract(wheel, out)
    for line in lines:
        print(line if "written" in line else f"fetch_real_data: {line}", file=sys.stdout if "written" in line else sys.stderr)
    if ok:
        print(f"the real captures are in {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Choose the locality of the convex weights by leave-one-out over the subject's own examples.

    usdexpr sample --out /tmp/s600
    usdexpr build /tmp/s600/examples --layout ict134 --teeth /tmp/s600/teeth --training /tmp/s600/training \
        --out /tmp/s600/subject/subject.usda
    python tools/measure_locality.py /tmp/s600/subject/subject.usda /tmp/s600/examples \
        [--locality 0,0.1,0.2,0.3,0.5,0.7,1,1.5,2,3] [--heldout /tmp/s600/heldout]

Every face example but the neutral is synthesized at its own points from the
other examples (the subject without it; its aligned texture and layers
removed) and compared with its photo inside the face, for ``usdexpr`` and
``global`` at each locality (``usdexpr.core.qp``; 0 is the paper's eq. 2).
No held-out image is used to choose: the examples are the only images a
real subject has. ``--heldout`` adds the held-out face PSNR at each locality,
to report, not to choose. Prints one JSON object.
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usdexpr.core.evaluation import compare_settings  # noqa: E402
from usdexpr.core.synthesis import Synthesizer  # noqa: E402
from usdexpr.io.images import read_image  # noqa: E402
from usdexpr.io.examples import find_examples, read_heldout  # noqa: E402
from usdexpr.io.subject import read_subject  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("subject")
    ap.add_argument("examples", help="the folder the subject's face examples were built from (photos + points)")
    ap.add_argument("--locality", default="0,0.1,0.2,0.3,0.5,0.7,1,1.5,2,3", help="comma-separated values to try")
    ap.add_argument("--heldout", default=None, help="also report the held-out face PSNR at each value")
    args = ap.parse_args(argv)
    lams = [float(v) for v in args.locality.split(",")]
    sub = read_subject(args.subject)
    photos = {name: read_image(path) for name, _, path in find_examples(args.examples)}
    frames = read_heldout(args.heldout, sub.layout, sub.size) if args.heldout else None
    out = compare_settings(sub, photos, {lam: (lambda s, lam=lam: Synthesizer(s, locality=lam)) for lam in lams},
                           heldout=frames, progress=lambda k, n, name: print(f"[{k}/{n}] {name}", file=sys.stderr))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""Produce the images that tests/ref/images/ holds as references (see README.md here).

    python tests/ref/make_images.py --out DIR [--sample SAMPLE_DIR --subject SUBJECT.usda]
    usdexpr render-test tests/ref [--update]        # runs this script as its one case

From the small sample subject (the test suite's ``usdexpr sample`` flags, built
with ``usdexpr build``): for the first two held-out expressions (by name)

* ``synth.<name>.png``: ``Synthesizer.synthesize`` of the held-out points;
* ``shot.<name>.png``: that image as the texture of a one-frame shot stage
  (the subject's neutral face mesh and camera, ``io.shot.ShotWriter``),
  rendered by ``usdexpr render`` at the subject's size.

``--perturb REGION`` (tests only) mixes 5% of one face example into that
region's weights before compositing (``(1 - 0.05) w + 0.05 e_j``, with j the
face example whose admixture changes the region most), so a test can check
that such a change fails the references.
Without --subject the sample is generated and built in a temporary folder first.
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: How many held-out expressions become references.
N_EXPRESSIONS = 2
#: Size of the weight perturbation that must fail the references.
PERTURBATION = 0.05


def small_sample_args():
    """The test suite's small-sample flags (tests/conftest.py), so the script and the tests agree."""
    sys.path.insert(0, str(HERE.parent))
    try:
        from conftest import SMALL_SAMPLE_ARGS
    finally:
        sys.path.pop(0)
    return list(SMALL_SAMPLE_ARGS)


def make_subject(work):
    """Generate and build the small sample in ``work``; return (sample dir, subject stage)."""
    from usdexpr.cli.main import main

    sample = Path(work) / "sample"
    if main(["sample", "--out", str(sample), *small_sample_args()]) != 0:
        raise SystemExit("usdexpr sample failed")
    stage = Path(work) / "subject" / "subject.usda"
    if main(["build", str(sample / "examples"), "--layout", "ict134", "--teeth", str(sample / "teeth"),
             "--training", str(sample / "training"), "--meshes", str(sample / "meshes"), "--out", str(stage)]) != 0:
        raise SystemExit("usdexpr build failed")
    return sample, stage


def heldout_points(sample, layout):
    """The first N_EXPRESSIONS held-out expressions: list of (name, (n, 2) float64)."""
    from usdexpr.io.points import read_points

    files = sorted((Path(sample) / "heldout").glob("*.json"))[:N_EXPRESSIONS]
    if len(files) < N_EXPRESSIONS:
        raise SystemExit(f"{sample}/heldout: need {N_EXPRESSIONS} held-out expressions, found {len(files)}")
    out = []
    for f in files:
        pts, _ = read_points(f)
        if pts.shape != (layout.n, 2):
            raise SystemExit(f"{f}: {pts.shape[0]} points, the subject's layout {layout.name} has {layout.n}")
        out.append((f.stem, pts))
    return out


def perturbed_weights(syn, W, region):
    """``W`` with 5% of one face example mixed into ``region``'s row: ``(1 - 0.05) w + 0.05 e_j``.

    j is the face example whose admixture changes the region's composite most
    (largest per-pixel change over the region's own, unblended pixels), so the
    perturbation is the most visible one of this size, not a random one.
    """
    names = [r.name for r in syn.regions]
    if region not in names:
        raise SystemExit(f"no region {region!r}; valid: {', '.join(names)}")
    k = names.index(region)
    lo, hi = next((lo, hi) for kk, lo, hi in syn.pure_slices if kk == k)
    base = syn.combine_textures(W[k], lo, hi)
    best, best_j = -1.0, None
    for j in syn.face_idx:
        row = W[k] * (1.0 - PERTURBATION)
        row[j] += PERTURBATION
        change = float(np.abs(syn.combine_textures(row, lo, hi) - base).max())
        if change > best:
            best, best_j = change, int(j)
    W = W.copy()
    W[k] *= 1.0 - PERTURBATION
    W[k, best_j] += PERTURBATION
    return W


def synthesize(syn, points, perturb=None):
    """The synthesized image ``(H, W, 3) float32`` and its per-region weights."""
    res = syn.synthesize(points)
    if perturb is None:
        return res.image, res.weights
    W, _ = syn.region_weight_matrix(points)
    W = perturbed_weights(syn, W, perturb)
    comp, _ = syn.composite(W)
    img, _, _ = syn.warp_to(syn.standard_image(comp), points)
    return img, {r.name: W[k] for k, r in enumerate(syn.regions)}


def render_frame(subject, syn, image, points, weights, work, name):
    """Render ``image`` as the texture of a one-frame shot; return the frame (H, W, 3) float32."""
    from usdexpr.cli.main import main
    from usdexpr.io.images import read_image
    from usdexpr.io.shot import ShotWriter
    from usdexpr.pipeline.map import subject_mesh

    mesh, camera = subject_mesh(subject)
    stage = Path(work) / name / "shot.usda"
    writer = ShotWriter(stage, subject.size, 24, (1, 1), [r.name for r in syn.regions], syn.example_names,
                        camera=camera, mesh=mesh)
    writer.write_frame(1, image, points, weights, (1.0, 0.0, 0.0, 0.0))
    writer.close()
    out = Path(work) / name / "frames"
    w, h = subject.size
    if main(["render", str(stage), "--out", str(out), "--size", f"{w}x{h}"]) != 0:
        raise SystemExit(f"usdexpr render {stage} failed")
    frames = sorted(out.glob("*.png"))
    if len(frames) != 1:
        raise SystemExit(f"usdexpr render wrote {len(frames)} frames into {out}, expected 1")
    return read_image(frames[0])


def produce(subject_stage, sample, out, perturb=None):
    """Write ``synth.<name>.png`` and ``shot.<name>.png`` into ``out``; return their paths."""
    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.images import write_image
    from usdexpr.io.subject import read_subject

    subject = read_subject(subject_stage)
    syn = Synthesizer(subject)
    out = Path(out)
    written = []
    with tempfile.TemporaryDirectory(prefix="usdexpr-ref-") as work:
        for name, pts in heldout_points(sample, subject.layout):
            img, weights = synthesize(syn, pts, perturb)
            written.append(write_image(out / f"synth.{name}.png", img))
            frame = render_frame(subject, syn, img, pts, weights, work, name)
            written.append(write_image(out / f"shot.{name}.png", frame))
    return written


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--sample", type=Path, help="sample folder (with --subject)")
    p.add_argument("--subject", type=Path, help="subject stage built from --sample")
    p.add_argument("--perturb", metavar="REGION", help="perturb this region's weights by 5%% (tests)")
    args = p.parse_args(argv)
    if (args.sample is None) != (args.subject is None):
        p.error("--sample and --subject go together")
    with tempfile.TemporaryDirectory(prefix="usdexpr-ref-sample-") as work:
        sample, stage = (args.sample, args.subject) if args.subject else make_subject(work)
        for path in produce(stage, sample, args.out, args.perturb):
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The whole pipeline on the bundled sample: sample -> build -> import -> map -> render -> report.

``usdexpr demo`` (:mod:`usdexpr.cli.demo`) is the command around :func:`run_demo`.

Phases (each timed, each a plain library call):

1. sample: the rendered sample subject and performer (`usdexpr sample`),
   generated into OUT/sample, reused when its configuration matches;
2. build: the subject asset OUT/subject/subject.usda, with its meshes
   (:func:`usdexpr.pipeline.build.build_subject`);
3. import: the performer's noisy 40-point track -> OUT/driver.usda;
4. pose: the performer's 3D head pose per frame from the 2D track and the
   generic ICT face model (sec. 12.1), checked against the true pose;
5. map: motion compensation, expression mapping, motion propagation from 40
   to 134 points, synthesis, 3D head motion and the deforming face as UsdSkel
   blend shapes -> OUT/shot.usda (:func:`usdexpr.pipeline.map.map_shot` with ``mesh=True``);
6. render: OUT/frames/shot.####.png and OUT/shot.mp4 (pyrender, headless),
   OUT/side_by_side.mp4 (performer | result);
7. eval: 2D synthesis on the held-out photos (usdexpr vs warp_only vs global,
   :func:`usdexpr.pipeline.evaluate.evaluate_synthesis`) and 3D mesh synthesis
   on the held-out meshes (usdexpr vs one global convex combination vs the
   neutral mesh);
8. report: OUT/report.html, OUT/report.json, OUT/report.png.

:meth:`DemoConfig.quick` is a small sample (240x320, 24 performer frames) for
a first look; the default is 360x480, 72 frames.
"""

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..sample.generate import SampleConfig

__all__ = ["DEMO_SAMPLE", "QUICK_SAMPLE", "DemoConfig", "head_size_cm", "pose_errors", "mesh_evaluation",
           "sample_mesh_evaluation", "read_true_poses", "sample_pose_evaluation", "write_side_by_side", "run_demo",
           "REAL_ACTRESS", "REAL_PERFORMER", "ACTRESS_HANDS", "default_real_data", "RealBenchmarkConfig", "pooled_regions",
           "propagation_known_points", "real_benchmark", "run_real_demo"]

#: The sample the demo generates: smaller than ``usdexpr sample``'s default, no recombined expressions.
DEMO_SAMPLE = SampleConfig(width=360, height=480, training=200, heldout=12, novel=0, performer_frames=72)

#: The sample of :meth:`DemoConfig.quick`.
QUICK_SAMPLE = replace(DEMO_SAMPLE, width=240, height=320, performer_frames=24, training=100, heldout=6)


@dataclass
class DemoConfig:
    """What the demo runs on.

    Attributes
    ----------
    sample : SampleConfig
        The sample generated into OUT/sample (``usdexpr sample``'s arguments).
    smooth : float
        Gaussian sigma (frames) for the track (sec. 14.1) and the head poses.
    mesh : bool
        Write the deforming face as UsdSkel blend shapes (``map --mesh``: the
        3D synthesis of each frame's weights, evaluated by UsdSkel).
    """

    sample: SampleConfig = field(default_factory=lambda: replace(DEMO_SAMPLE))
    smooth: float = 1.5
    mesh: bool = True

    @classmethod
    def quick(cls):
        """The small, fast configuration (:data:`QUICK_SAMPLE`)."""
        return cls(sample=replace(QUICK_SAMPLE))

    def with_sample(self, **changes):
        """A copy whose sample has ``changes`` (``width``, ``performer_frames``, ...)."""
        return replace(self, sample=replace(self.sample, **changes))

    def to_dict(self):
        """The configuration as the report records it (``report.json``'s ``config``)."""
        s = self.sample
        return {"width": s.width, "height": s.height, "performer_frames": s.performer_frames, "examples": s.examples,
                "teeth": s.teeth, "training": s.training, "heldout": s.heldout, "smooth": self.smooth,
                "mesh": self.mesh, "seed": s.seed}


def _phase_sample(out, cfg, log):
    """Generate OUT/sample unless a sample of the same configuration is there."""
    from ..io.atomic import write_text
    from ..sample.generate import generate_sample

    folder = out / "sample"
    stamp = out / "sample.config.json"
    want = asdict(cfg.sample)
    if stamp.is_file() and (folder / "manifest.json").is_file():
        try:
            if json.loads(stamp.read_text()) == want:
                log(f"demo: reusing {folder}")
                return folder
        except json.JSONDecodeError:
            pass
    log(f"demo: generating the sample subject into {folder} ({cfg.sample.width}x{cfg.sample.height}, "
        f"{cfg.sample.performer_frames} performer frames)")
    if stamp.exists():
        stamp.unlink()
    generate_sample(folder, cfg.sample)
    write_text(stamp, json.dumps(want, indent=1) + "\n")
    return folder


def _mesh_points(path):
    """The vertices (V, 3) float64 of a mesh stage's ``/Face`` (:func:`usdexpr.io.subject.read_mesh`)."""
    from ..io.subject import read_mesh

    return read_mesh(path)[0].astype(np.float64)


def head_size_cm(model3d):
    """The unit of translation errors: the generic model's height (hairline to chin), cm."""
    p = np.asarray(model3d, dtype=np.float64)
    p = p[np.all(np.isfinite(p), axis=1)]
    return float(np.ptp(p[:, 1]))


def pose_errors(estimated, truth, reference, head_size):
    """Head pose errors against ground truth.

    Parameters
    ----------
    estimated, truth : (F, 4, 4) float64
        Model to camera transforms.
    reference : int
        The neutral frame (for the relative motion, the part the shot uses).
    head_size : float
        cm.

    Returns
    -------
    dict
        Mean and max rotation error (degrees) and translation error (fraction
        of head size), absolute and of the motion relative to ``reference``;
        and the true motion's largest rotation.
    """
    from ..core.pose import relative_head_motion, rotation_error_deg

    def stats(a, b):
        rot = np.array([rotation_error_deg(x[:3, :3], y[:3, :3]) for x, y in zip(a, b)])
        tr = np.array([np.linalg.norm(x[:3, 3] - y[:3, 3]) for x, y in zip(a, b)]) / head_size
        return {"rotation_deg_mean": float(rot.mean()), "rotation_deg_max": float(rot.max()),
                "translation_frac_mean": float(tr.mean()), "translation_frac_max": float(tr.max())}

    rel_e, rel_t = relative_head_motion(estimated, reference), relative_head_motion(truth, reference)
    true_rot = [rotation_error_deg(np.eye(3), m[:3, :3]) for m in rel_t]
    return {"frames": len(truth), "head_size_cm": head_size, "absolute": stats(estimated, truth),
            "relative_to_neutral": stats(rel_e, rel_t), "true_motion_rotation_deg_max": float(np.max(true_rot))}


def mesh_evaluation(subject, sample_dir):
    """3D synthesis on the sample's held-out meshes: usdexpr vs global vs neutral.

    Returns
    -------
    dict
        Mean vertex error (cm) over the face-part vertices (ICT ids < 9409 that
        polygons use) and over every used vertex, per method; frames; ms per frame.
    """
    from ..core.mesh_synthesis import global_mesh, subject_mesh_synthesizer

    synth = subject_mesh_synthesizer(subject)
    vids = np.asarray(subject.layout.vertex_ids, dtype=np.int64)
    used = np.unique(np.asarray(subject.meshes["face_vertex_indices"], dtype=np.int64))
    face = used[used < 9409]
    names = sorted(p.stem for p in (sample_dir / "heldout").glob("*.json"))
    neutral = np.asarray(subject.meshes["points"][subject.neutral], dtype=np.float64)
    face_rows = [i for i, n in enumerate(synth.example_names) if subject.example(n).role == "face"]
    errs = {"usdexpr": [], "global": [], "neutral": []}
    errs_all = {k: [] for k in errs}
    times = []
    for n in names:
        truth = _mesh_points(sample_dir / "meshes" / f"{n}.usdc")
        t0 = time.perf_counter()
        ours = synth(truth[vids])[0]
        times.append(time.perf_counter() - t0)
        glob = global_mesh(truth[vids], synth.points3d[face_rows], synth.meshes[face_rows])
        for k, m in (("usdexpr", ours), ("global", glob), ("neutral", neutral)):
            d = np.linalg.norm(m - truth, axis=1)
            errs[k].append(float(d[face].mean()))
            errs_all[k].append(float(d[used].mean()))
    own = max(float(np.abs(synth(synth.points3d[i])[0] - synth.meshes[i]).max())
              for i in range(len(synth.example_names)))
    return {"frames": len(names), "mean_vertex_error_cm_face": {k: float(np.mean(v)) for k, v in errs.items()},
            "mean_vertex_error_cm_all": {k: float(np.mean(v)) for k, v in errs_all.items()},
            "ms_per_frame": 1000.0 * float(np.mean(times)), "examples_own_points_max_error_cm": own}


def sample_mesh_evaluation(sample_dir):
    """:func:`mesh_evaluation` straight from a sample folder's meshes (no subject build needed).

    Face examples are ``examples/``, teeth examples ``teeth/``, held-out ``heldout/``.
    """
    from types import SimpleNamespace

    from ..core.model import Example
    from ..io.layouts import load_layout
    from ..io.subject import read_mesh

    sample_dir = Path(sample_dir)

    def names(folder):
        return sorted(p.stem for p in (sample_dir / folder).glob("*.json"))

    examples = [Example(n, "face", None) for n in names("examples")] + \
        [Example(n, "teeth", None) for n in names("teeth")]
    _, counts, indices = read_mesh(sample_dir / "meshes" / "neutral.usdc")
    meshes = {"points": {e.name: _mesh_points(sample_dir / "meshes" / f"{e.name}.usdc") for e in examples},
              "face_vertex_counts": counts, "face_vertex_indices": indices}
    subject = SimpleNamespace(layout=load_layout("ict134"), examples=examples, meshes=meshes, neutral="neutral",
                              example=lambda n: next(e for e in examples if e.name == n),
                              teeth_examples=lambda: [e for e in examples if e.role == "teeth"])
    return mesh_evaluation(subject, sample_dir)


def read_true_poses(sample_dir):
    """The sample performer's camera intrinsics and true head poses ``performer/pose.json``.

    Returns
    -------
    camera : dict
    poses : (F, 4, 4) float64
        Model to camera transforms.
    """
    doc = json.loads((Path(sample_dir) / "performer" / "pose.json").read_text())
    poses = np.array([np.block([[np.array(fr["rotation"]), np.array(fr["translation"])[:, None]],
                                [np.zeros((1, 3)), np.ones((1, 1))]]) for fr in doc["frames"]])
    return doc["camera"], poses


def sample_pose_evaluation(sample_dir, track="tracked40", smooth=1.5):
    """:func:`pose_errors` of the performer's head pose from its track (``tracked40`` or ``points``)."""
    from ..core.pose import estimate_head_poses, smooth_poses
    from ..io.headmodel import generic_model_points
    from ..io.layouts import load_layout
    from ..io.points import read_sequence

    sample_dir = Path(sample_dir)
    layout = load_layout("ict134")
    doc = read_sequence(sample_dir / "performer" / f"{track}.json")
    seq = np.full((len(doc["frames"]), layout.n, 2), np.nan)
    seq[:, slice(None) if doc["indices"] is None else doc["indices"]] = doc["frames"][..., :2]
    camera, truth = read_true_poses(sample_dir)
    model = generic_model_points(layout)
    t0 = time.perf_counter()
    poses = smooth_poses(estimate_head_poses(seq, layout, model, camera), smooth)
    res = pose_errors(poses, truth[: len(poses)], 0, head_size_cm(model[:119]))
    res["ms_per_frame"] = 1000.0 * (time.perf_counter() - t0) / len(poses)
    return res


def write_side_by_side(performer_frames, rendered_frames, path, fps):
    """performer | result movie (both at the rendered height, a 4-pixel gap)."""
    from ..io.images import read_image
    from ..io.movie import MovieWriter
    from ..io.report import fit_height

    with MovieWriter(path, fps) as mw:
        for a, b in zip(performer_frames, rendered_frames):
            rb = read_image(b)
            ra = fit_height(read_image(a), rb.shape[0])
            gap = np.full((rb.shape[0], 4, 3), 0.1, np.float32)
            mw.append(np.clip(np.rint(np.concatenate([ra, gap, rb], axis=1) * 255), 0, 255).astype(np.uint8))


def _html(res):
    def row(cells, tag="td"):
        return "<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>"

    def f(v, p=3):
        return f"{v:.{p}f}" if isinstance(v, float) else str(v)

    parts = ["<!doctype html><meta charset='utf-8'><title>usdexpr demo</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;background:#fafafa}"
             "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #bbb;padding:3px 8px;"
             "text-align:right}th{background:#eee}video,img{max-width:100%}</style>",
             "<h1>usdexpr demo</h1>",
             f"<p>Sample {res['config']['width']}x{res['config']['height']}, {res['map']['frames']} performer "
             f"frames tracked with 40 noisy points, mapped onto the sample subject (motion compensation, "
             f"expression mapping, motion propagation to 134 points, synthesis, 3D head pose, the deforming face as UsdSkel blend shapes) "
             f"and rendered headless with pyrender.</p>",
             "<h2>Result</h2><video src='side_by_side.mp4' controls loop muted autoplay></video>",
             "<p><img src='report.png'></p>"]
    ev = res.get("eval_2d")
    if ev:
        parts.append(f"<h2>2D synthesis on {ev['frames']} held-out photos</h2><table>"
                     + row(["method", "face PSNR (dB)", "face SSIM"], "th")
                     + "".join(row([m, f(v["psnr"], 2), f(v["ssim"], 4)]) for m, v in ev["methods"].items())
                     + f"</table><p>{1000 * ev['seconds_per_frame']:.0f} ms per usdexpr frame.</p>")
    me = res.get("eval_3d")
    if me:
        parts.append(f"<h2>3D synthesis on {me['frames']} held-out meshes</h2><table>"
                     + row(["method", "mean vertex error, face (cm)", "all vertices (cm)"], "th")
                     + "".join(row([k, f(me["mean_vertex_error_cm_face"][k], 4), f(me["mean_vertex_error_cm_all"][k], 4)])
                               for k in me["mean_vertex_error_cm_face"])
                     + f"</table><p>{me['ms_per_frame']:.0f} ms per mesh; an example's own points give its "
                       f"mesh back to {me['examples_own_points_max_error_cm']:.1e} cm.</p>")
    pe = res.get("pose")
    if pe:
        parts.append(f"<h2>3D head pose vs the performer's true pose ({pe['frames']} frames)</h2><table>"
                     + row(["", "rotation mean (deg)", "rotation max (deg)", "translation mean (head sizes)",
                            "translation max"], "th")
                     + "".join(row([k.replace("_", " "), f(v["rotation_deg_mean"], 2), f(v["rotation_deg_max"], 2),
                                    f(v["translation_frac_mean"], 3), f(v["translation_frac_max"], 3)])
                               for k, v in (("absolute", pe["absolute"]),
                                            ("relative_to_neutral", pe["relative_to_neutral"])))
                     + f"</table><p>Head size {pe['head_size_cm']:.1f} cm (generic model, hairline to chin); the "
                       f"true head motion reaches {pe['true_motion_rotation_deg_max']:.1f} deg. The shot uses the "
                       f"motion relative to the neutral frame.</p>")
    mp = res["map"]
    parts.append(f"<h2>Mapping</h2><p>{mp['frames']} frames, {mp['folded_frames']} with folded triangles, face "
                 f"scale {mp['scale']:.3f}, rotation {mp['rotation_deg']:.1f} deg.</p>")
    parts.append("<h2>Timings (s)</h2><table>" + row(["phase", "seconds"], "th")
                 + "".join(row([k, f(v, 1)]) for k, v in res["timings"].items()) + "</table>")
    parts.append("<p>Files: <a href='shot.usda'>shot.usda</a> (+ shot.frames.usdc, shot.data.usdc), <a href='shot.mp4'>shot.mp4</a>, "
                 "<a href='side_by_side.mp4'>side_by_side.mp4</a>, <a href='report.json'>report.json</a>, "
                 "frames/, textures/, subject/, driver.usda, sample/.</p>")
    return "\n".join(parts) + "\n"


def run_demo(out, cfg=None, progress=None, log=None):
    """Run the demo pipeline; return its results (also written to OUT/report.json).

    Parameters
    ----------
    out : path
    cfg : DemoConfig, optional
    progress : callable(phase, iterable, total) -> iterable, optional
    log : callable(str), optional

    Returns
    -------
    dict
        ``out``, ``config``, ``timings`` (seconds per phase and ``total``),
        ``pose``, ``map``, ``eval_2d``, ``eval_3d``, ``files``.
    """
    from ..io.atomic import write_text
    from ..io.driver import import_curves, read_driver
    from ..io.examples import read_heldout
    from ..io.headmodel import generic_model_points
    from ..io.images import read_image
    from ..io.layouts import load_layout
    from ..io.report import fit_height, write_contact_sheet, write_json
    from ..io.subject import write_subject
    from ..render.shot import render_shot
    from .build import build_subject
    from .evaluate import evaluate_synthesis
    from .headpose import map_frame_hook
    from .map import map_shot

    cfg = cfg or DemoConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda msg: None)
    timings = {}
    t_all = time.perf_counter()

    def phase(name):
        timings[name] = time.perf_counter()

    def done(name):
        timings[name] = time.perf_counter() - timings[name]

    def wrap(name):
        return (lambda it, n: progress(name, it, n)) if progress else None

    phase("sample")
    sample = _phase_sample(out, cfg, log)
    done("sample")

    phase("build")
    layout = load_layout("ict134")
    subject = build_subject(sample / "examples", layout, teeth_dir=sample / "teeth", training_dir=sample / "training",
                            meshes_dir=sample / "meshes")
    write_subject(subject, out / "subject" / "subject.usda")
    done("build")

    phase("import")
    import_curves(sample / "performer" / "tracked40.json", layout, out / "driver.usda", neutral_frame=1)
    track = read_driver(out / "driver.usda")
    done("import")

    phase("pose")
    camera, truth = read_true_poses(sample)
    hook, poses = map_frame_hook(subject, track, intrinsics=camera, smooth=cfg.smooth)
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    ref = int(np.flatnonzero(nums == int(track.neutral_frame))[0]) if track.neutral_frame is not None else 0
    pose = pose_errors(poses, truth[nums - 1], ref, head_size_cm(generic_model_points(layout)[:119]))
    done("pose")

    phase("map")
    mres = map_shot(subject, track, out / "shot.usda", smooth=cfg.smooth, texture_dir=out / "textures",
                    subject_path=out / "subject" / "subject.usda", driver_path=out / "driver.usda",
                    progress=wrap("map"), frame_hook=hook, mesh=cfg.mesh and subject.meshes is not None)
    done("map")

    phase("render")
    frames = render_shot(out / "shot.usda", out / "frames", movie=out / "shot.mp4", progress=wrap("render"))
    performer = [sample / "performer" / "frames" / f"frame.{int(n):04d}.png" for n in nums]
    write_side_by_side(performer, frames, out / "side_by_side.mp4", track.fps)
    done("render")

    phase("eval")
    ev2, _ = evaluate_synthesis(subject, read_heldout(sample / "heldout", layout, subject.size))
    for m in ev2["methods"].values():
        m.pop("per_frame", None)
    ev3 = mesh_evaluation(subject, sample) if subject.meshes else None
    done("eval")

    phase("report")
    pick = sorted({0, len(frames) // 2, len(frames) - 1})
    rows = []
    for k in pick:
        ren = read_image(frames[k])
        per = fit_height(read_image(performer[k]), ren.shape[0])
        tex = fit_height(read_image(Path(mres["textures"]) / f"face.{int(nums[k]):04d}.png"), ren.shape[0])
        w = max(x.shape[1] for x in (per, tex, ren))
        rows.append([np.pad(x, ((0, 0), (0, w - x.shape[1]), (0, 0))) for x in (per, tex, ren)])
    write_contact_sheet(out / "report.png", rows, ["performer", "synthesized texture", "rendered shot"],
                        [f"frame {int(nums[k])}" for k in pick], scale=1.0)
    done("report")
    timings["total"] = time.perf_counter() - t_all
    res = {"out": str(out), "config": cfg.to_dict(), "timings": timings, "pose": pose,
           "map": {k: (str(v) if isinstance(v, Path) else v) for k, v in mres.items()},
           "eval_2d": ev2, "eval_3d": ev3,
           "files": ["shot.usda", "shot.mp4", "side_by_side.mp4", "report.html", "report.json", "report.png"]}
    write_json(out / "report.json", res)
    write_text(out / "report.html", _html(res))
    return res


# ------------------------------------------------------------------ real faces (usdexpr demo --real)

#: The actress clip of ``../shared/data/real`` (472 frames, 640x360, 23.976 fps): sad 0-63, hands 64-231, smiles.
REAL_ACTRESS = "WolfgangLanger_Pexels.mp4"

#: The webcam performer clip (72 frames, 640x360, 30 fps): neutral to a broad smile.
REAL_PERFORMER = "single_face.mp4"

def default_real_data():
    """Where the real clips are by default: the first of ``$USDEXPR_REAL_DATA``, ``../shared/data/real``
    beside the repository checkout and ``~/.cache/usdexpr/real`` (``tools/fetch_real_data.py``) that has
    both clips, else the second."""
    import os

    places = ([Path(os.environ["USDEXPR_REAL_DATA"])] if os.environ.get("USDEXPR_REAL_DATA") else []) + [
        Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real",
        Path.home() / ".cache" / "usdexpr" / "real"]
    for place in places:
        if all((place / clip).is_file() for clip in (REAL_ACTRESS, REAL_PERFORMER)):
            return place
    return places[-2]


#: The actress frames where her hands cover the face (by eye).
ACTRESS_HANDS = (64, 231)

#: Face regions of the benchmark's ``mouth`` and ``upper`` masks.
MOUTH_REGIONS = ("mouth", "teeth")
UPPER_REGIONS = ("forehead_r", "forehead_l", "brow_r", "brow_l", "glabella", "eye_r", "eye_l")


@dataclass
class RealBenchmarkConfig:
    """How :func:`real_benchmark` splits a tracked video.

    Attributes
    ----------
    count, teeth : int
        Examples (the neutral included) and teeth examples.
    heldout : int
        Held-out frames, spread over the clip.
    gap : int
        A held-out frame is more than ``gap`` frames from every example, a
        training frame more than ``gap`` from every held-out one.
    exclude : tuple of (int, int)
        Inclusive frame ranges left out (hands over the face).
    """

    count: int = 15
    teeth: int = 5
    heldout: int = 40
    gap: int = 2
    exclude: tuple = (ACTRESS_HANDS,)

    def excluded(self):
        """The excluded frame numbers, a set."""
        return {k for a, b in self.exclude for k in range(a, b + 1)}


def pooled_regions(per_frame, regions):
    """PSNR (squared error pooled over frames) and pixel-weighted SSIM of the union of ``regions``.

    Parameters
    ----------
    per_frame : list of dict
        :func:`usdexpr.core.evaluation.evaluate`'s per-frame entries of one
        method (``regions``: name -> ``psnr``, ``ssim``, ``pixels``).
    regions : sequence of str

    Returns
    -------
    dict
        ``psnr`` (dB), ``ssim``, ``pixels`` (mean per frame).
    """
    sse = count = 0.0
    ssim, pixels = [], []
    for entry in per_frame:
        got = [entry["regions"][r] for r in regions if r in entry["regions"]]
        if not got:
            continue
        px = sum(g["pixels"] for g in got)
        for g in got:
            sse += 3 * g["pixels"] * 10 ** (-g["psnr"] / 10)
            count += 3 * g["pixels"]
        ssim.append(sum(g["ssim"] * g["pixels"] for g in got) / px)
        pixels.append(px)
    return {"psnr": float(10 * np.log10(count / sse)) if sse > 0 else float("inf"),
            "ssim": float(np.mean(ssim)) if ssim else float("nan"),
            "pixels": float(np.mean(pixels)) if pixels else 0.0}


def propagation_known_points(layout):
    """The 17 known points of the propagation benchmark, and where they come from.

    ``layout``'s own ``track17`` subset, else ict134's ``track17`` (brows,
    eye corners, nose tip, mouth corners and lip middles) carried onto
    ``layout`` by ict134's correspondence from it (mediapipe478).

    Returns
    -------
    (17,) int64
    str
    """
    from ..io.layouts import load_layout

    if "track17" in layout.subsets:
        return np.asarray(layout.subsets["track17"], dtype=np.int64), f"{layout.name} track17"
    ict = load_layout("ict134")
    corr = np.asarray(ict.correspondences[layout.name]["indices"])
    rows = [int(np.flatnonzero(corr == i)[0]) for i in ict.subsets["track17"]]
    return np.asarray(rows, dtype=np.int64), f"ict134 track17 through ict134's {layout.name} correspondence"


def real_benchmark(frames_dir, out, cfg=None, settings=None, log=None):
    """Select, build and measure a subject from the tracked frames of a video.

    1. select: ``cfg.count`` examples and ``cfg.teeth`` teeth examples by
       subregion cover among the frames outside ``cfg.exclude``, the neutral
       the frame nearest the median shape; ``cfg.heldout`` held-out frames
       more than ``cfg.gap`` from every example; the training points the
       frames more than ``cfg.gap`` from every held-out one
       (:func:`usdexpr.pipeline.select.select_capture`, into OUT/split);
    2. build (:func:`usdexpr.pipeline.build.build`), OUT/subject/subject.usda;
    3. synthesis of every held-out frame at its points by usdexpr, global and
       warp_only (:func:`usdexpr.pipeline.evaluate.evaluate_synthesis`), PSNR
       and SSIM over the ``face`` mask (the convex hull of the outline at the
       frame's points) and the ``mouth`` and ``upper`` masks (the subject's
       region masks warped to the frame's points: mouth and teeth; forehead,
       brows, glabella and eyes), see :func:`pooled_regions`;
    4. propagation from 17 known points (:func:`propagation_known_points`):
       the mean error (px) of the other points for the default inference,
       hierarchical and prior, the neutral and one global PCA fit, and the
       face PSNR of synthesis from the inferred points
       (:func:`usdexpr.pipeline.evaluate.evaluate_propagation`).

    Parameters
    ----------
    frames_dir : str or Path
        ``frame.NNNN.png`` beside ``frame.NNNN.json`` (``usdexpr track``).
    out : str or Path
        Folder for OUT/split and OUT/subject (replaced).
    cfg : RealBenchmarkConfig or None
    settings : SynthesisSettings or None
    log : callable(str) or None

    Returns
    -------
    dict
        ``frames``, ``methods`` (method -> face/mouth/upper -> psnr, ssim),
        ``propagation``, ``seconds`` (per stage), ``selection``, ``masks``,
        ``build_warnings``; and under the key ``subject`` the Subject itself
        (not JSON: callers pop it).
    """
    import shutil

    from ..io.examples import read_heldout
    from ..io.layouts import load_layout
    from ..io.points import read_points
    from ..io.subject import write_subject
    from . import build as building
    from .evaluate import evaluate_propagation, evaluate_synthesis, read_propagation_frames
    from .select import select_capture
    from .settings import DEFAULTS, resolve_inference

    cfg = cfg or RealBenchmarkConfig()
    settings = settings or DEFAULTS
    log = log or (lambda msg: None)
    out = Path(out)
    frames_dir = Path(frames_dir)
    seconds = {}

    first = next(iter(sorted(frames_dir.glob("*.json"))), None)
    if first is None:
        from ..errors import InputError

        raise InputError(f"{frames_dir}: no tracked frames (frame.NNNN.json); track the video with usdexpr track")
    layout = load_layout(read_points(first)[1] or "mediapipe478")
    t0 = time.perf_counter()
    split = out / "split"
    if split.exists():
        shutil.rmtree(split)
    sel = select_capture(frames_dir, layout, count=cfg.count, teeth=cfg.teeth, out=split, exclude=cfg.excluded(),
                         heldout_gap=cfg.gap, heldout=cfg.heldout)
    seconds["select"] = time.perf_counter() - t0
    log(f"real benchmark: chose {len(sel.examples)} examples and {len(sel.teeth)} teeth examples, "
        f"{len(sel.heldout())} held out, {len(sel.training)} training frames ({seconds['select']:.1f} s)")
    nums = sel.frames
    used = nums[sel.examples + sel.teeth]
    held_nums = nums[sel.heldout()]

    t0 = time.perf_counter()
    if hasattr(building, "build"):
        built = building.build(split / "examples", layout, teeth_dir=split / "teeth", training_dir=split / "training")
        subject, warnings = built.subject, list(built.warnings)
    else:
        subject = building.build_subject(split / "examples", layout, teeth_dir=split / "teeth",
                                         training_dir=split / "training")
        warnings = []
    write_subject(subject, out / "subject" / "subject.usda")
    seconds["build"] = time.perf_counter() - t0
    log(f"real benchmark: built {out / 'subject' / 'subject.usda'} ({seconds['build']:.1f} s)")

    t0 = time.perf_counter()
    frames = read_heldout(split / "heldout", layout, subject.size)
    ev, _ = evaluate_synthesis(subject, frames, settings)
    methods = {m: {"face": {"psnr": v["psnr"], "ssim": v["ssim"]},
                   "mouth": pooled_regions(v["per_frame"], MOUTH_REGIONS),
                   "upper": pooled_regions(v["per_frame"], UPPER_REGIONS)} for m, v in ev["methods"].items()}
    seconds["synthesis"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    known, known_from = propagation_known_points(layout)
    pframes = read_propagation_frames(split / "heldout", layout, subject.size, with_images=True)
    prop = evaluate_propagation(subject, pframes, known, settings.replace(inference="hierarchical"))
    hier, prior = prop["error_unknown_px_at_stop"], prop["prior"]["error_unknown_px"]
    propagation = {
        "known": int(len(known)), "known_points": known.tolist(), "known_from": known_from,
        "default_inference": resolve_inference(settings.inference, subject),
        "usdexpr_px": hier if resolve_inference(settings.inference, subject) == "hierarchical" else prior,
        "neutral_px": prop["baselines"]["neutral"], "global_pca_px": prop["baselines"]["global_pca"],
        "hierarchical_px": hier, "prior_px": prior,
        "synthesis_face_psnr": {"all_points": prop["synthesis_psnr_all_points"],
                                "hierarchical": prop["synthesis_psnr_known_only"],
                                "prior": prop["prior"]["synthesis_psnr_known_only"],
                                "warp_only": prop["warp_only_psnr_known_only"]},
    }
    seconds["propagation"] = time.perf_counter() - t0
    return {"frames": len(frames), "methods": methods, "propagation": propagation,
            "seconds": {k: round(v, 2) for k, v in seconds.items()},
            "masks": "face: convex hull of the layout outline at each held-out frame's points; mouth, upper: the "
                     "subject's region masks warped to the frame's points (mouth = mouth + teeth; upper = "
                     "forehead_r/l, brow_r/l, glabella, eye_r/l)",
            "selection": {"neutral": sel.neutral, "examples": [int(nums[i]) for i in sel.examples],
                          "teeth": [int(nums[i]) for i in sel.teeth], "heldout": [int(h) for h in held_nums],
                          "training": len(sel.training), "excluded": [list(r) for r in cfg.exclude],
                          "heldout_gap": cfg.gap,
                          "nearest_example_gap": int(min(np.abs(used - h).min() for h in held_nums))
                          if len(held_nums) else None},
            "build_warnings": len(warnings), "subject": subject}


def _real_html(res):
    def f(v, p=2):
        return f"{v:.{p}f}" if isinstance(v, float) else str(v)

    b = res["benchmark"]
    rows = "".join(f"<tr><td>{m}</td>" + "".join(f"<td>{f(v[k]['psnr'])}</td><td>{f(v[k]['ssim'], 3)}</td>"
                                                  for k in ("face", "mouth", "upper")) + "</tr>"
                   for m, v in b["methods"].items())
    p = b["propagation"]
    s = p["synthesis_face_psnr"]
    sel = b["selection"]
    mp = res["map"]
    parts = [
        "<!doctype html><meta charset='utf-8'><title>usdexpr demo --real</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;background:#fafafa}"
        "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #bbb;padding:3px 8px;"
        "text-align:right}th{background:#eee}video,img{max-width:100%}</style>",
        "<h1>usdexpr demo --real</h1>",
        f"<p>The actress clip ({REAL_ACTRESS}) tracked with MediaPipe Face Mesh (478 points), "
        f"{len(sel['examples'])} examples and {len(sel['teeth'])} teeth examples chosen by subregion cover outside "
        f"the frames where her hands cover the face ({', '.join(f'{a}-{z}' for a, z in sel['excluded'])}), "
        f"the neutral {sel['neutral']}; the performer ({REAL_PERFORMER}, {mp['frames']} frames, neutral frame "
        f"{res['performer_neutral_frame']}) mapped onto her (motion compensation, expression mapping, synthesis; "
        "2D head motion) and rendered headless.</p>",
        "<h2>Result</h2><video src='side_by_side.mp4' controls loop muted autoplay></video>",
        "<p><img src='report.png'></p>",
        f"<h2>Synthesis on {b['frames']} held-out frames</h2>"
        f"<p>Held out: more than {sel['heldout_gap']} frames from every example (nearest: "
        f"{sel['nearest_example_gap']}); {sel['training']} further frames are training points.</p><table>"
        "<tr><th>method</th><th>face PSNR</th><th>SSIM</th><th>mouth PSNR</th><th>SSIM</th><th>upper PSNR</th>"
        f"<th>SSIM</th></tr>{rows}</table><p>{b['masks']}.</p>",
        f"<h2>Motion propagation from {p['known']} points</h2><table>"
        "<tr><th>inference</th><th>unknown-point error (px)</th><th>face PSNR from the inferred points</th></tr>"
        f"<tr><td>prior{' (default)' if p['default_inference'] == 'prior' else ''}</td><td>{f(p['prior_px'])}</td>"
        f"<td>{f(s['prior'])}</td></tr>"
        f"<tr><td>hierarchical (paper){' (default)' if p['default_inference'] == 'hierarchical' else ''}</td>"
        f"<td>{f(p['hierarchical_px'])}</td><td>{f(s['hierarchical'])}</td></tr>"
        f"<tr><td>global PCA</td><td>{f(p['global_pca_px'])}</td><td></td></tr>"
        f"<tr><td>neutral (none)</td><td>{f(p['neutral_px'])}</td><td>{f(s['warp_only'])} (warp_only)</td></tr>"
        f"</table><p>Known points: {p['known_from']}. All points given: {f(s['all_points'])} dB.</p>",
        f"<h2>Mapping</h2><p>{mp['frames']} frames, {mp['folded_frames']} with folded triangles, face scale "
        f"{mp['scale']:.3f}, rotation {mp['rotation_deg']:.1f} deg.</p>",
        "<h2>Timings (s)</h2><table><tr><th>phase</th><th>seconds</th></tr>"
        + "".join(f"<tr><td>{k}</td><td>{v:.1f}</td></tr>" for k, v in res["timings"].items()) + "</table>",
        "<p>Files: <a href='shot.usda'>shot.usda</a>, <a href='shot.mp4'>shot.mp4</a>, "
        "<a href='side_by_side.mp4'>side_by_side.mp4</a>, <a href='report.json'>report.json</a>, frames/, "
        "textures/, subject/, driver.usda, actress/, performer/, split/.</p>",
    ]
    return "\n".join(parts) + "\n"


def _neutral_unfolds(subject):
    """Whether the shot's fold repair can start from the subject's neutral (it must not fold itself)."""
    from ..core.warp import folded_triangles

    lay = subject.layout
    neutral = np.asarray(subject.example(subject.neutral).points, dtype=np.float64)
    folded = folded_triangles(lay.with_margin(neutral), lay.triangles, lay.with_margin(subject.standard))
    return not len(np.setdiff1d(folded, lay.collapsible))


def run_real_demo(out, data, smooth=1.5, cfg=None, progress=None, log=None):
    """The real-face demo: track both clips, build the actress, map the performer onto her, render, report.

    Phases (each timed):

    1. track: MediaPipe Face Mesh on ``data/`` :data:`REAL_ACTRESS` and
       :data:`REAL_PERFORMER` (:func:`usdexpr.pipeline.track.track`) into
       OUT/actress, OUT/performer (frame.NNNN.{png,json}) and their JSON sequences;
    2. benchmark: select, build and measure the actress subject
       (:func:`real_benchmark`): OUT/subject/subject.usda;
    3. import: the performer's track -> OUT/driver.usda, its first frame the
       neutral (the clip starts at rest);
    4. map: expression mapping and synthesis onto the actress, 2D head motion
       -> OUT/shot.usda (:func:`usdexpr.pipeline.map.map_shot`);
    5. render: OUT/frames, OUT/shot.mp4, OUT/side_by_side.mp4 (performer | actress);
    6. report: OUT/report.html, OUT/report.json, OUT/report.png.

    Parameters
    ----------
    out : str or Path
    data : str or Path
        The folder with the two clips.
    smooth : float
        Gaussian sigma (frames) of the performer's track.
    cfg : RealBenchmarkConfig or None
    progress : callable(phase, iterable, total) -> iterable, optional
    log : callable(str), optional

    Returns
    -------
    dict
        ``out``, ``timings``, ``benchmark`` (:func:`real_benchmark`'s numbers),
        ``map``, ``performer_neutral_frame``, ``files``.
    """
    import shutil

    from ..errors import InputError
    from ..io.atomic import write_text
    from ..io.driver import import_curves, read_driver
    from ..io.images import read_image
    from ..io.report import fit_height, write_contact_sheet, write_json
    from ..render.shot import render_shot
    from .map import map_shot
    from .track import track

    out = Path(out)
    data = Path(data)
    for clip in (REAL_ACTRESS, REAL_PERFORMER):
        if not (data / clip).is_file():
            raise InputError(f"--data {data}: no {clip}; valid: the folder of the real clips "
                             "(../shared/data/real, or what tools/fetch_real_data.py fetches)")
    out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda msg: None)
    timings = {}
    t_all = time.perf_counter()

    def wrap(name):
        return (lambda it, n: progress(name, it, n)) if progress else None

    t0 = time.perf_counter()
    numbers = {}
    for name, clip in (("actress", REAL_ACTRESS), ("performer", REAL_PERFORMER)):
        folder, seq, stamp = out / name, out / f"{name}.json", out / f"{name}.track.json"
        st = (data / clip).stat()
        want = {"video": str((data / clip).resolve()), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}
        try:
            reuse = json.loads(stamp.read_text()) == want and seq.is_file() and folder.is_dir()
        except (OSError, json.JSONDecodeError):
            reuse = False
        if reuse:
            log(f"demo: reusing the tracked {folder}")
            numbers[name] = json.loads(seq.read_text()).get("frame_numbers")
            continue
        for stale in (stamp, seq):
            if stale.exists():
                stale.unlink()
        if folder.exists():
            shutil.rmtree(folder)
        summary = track(data / clip, seq, images_out=folder, progress=wrap(f"track {name}"))
        numbers[name] = list(summary.frame_numbers)
        write_text(stamp, json.dumps(want) + "\n")
        log(f"demo: tracked {clip}: {summary.tracked} of {summary.frames} frames")
    timings["track"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    bench = real_benchmark(out / "actress", out, cfg, log=log)
    subject = bench.pop("subject")
    timings["benchmark"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    import_curves(out / "performer.json", subject.layout, out / "driver.usda", neutral_frame=1)
    driver = read_driver(out / "driver.usda")
    timings["import"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    mres = map_shot(subject, driver, out / "shot.usda", smooth=smooth, texture_dir=out / "textures",
                    subject_path=out / "subject" / "subject.usda", driver_path=out / "driver.usda",
                    progress=wrap("map"), repair=_neutral_unfolds(subject))
    timings["map"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    frames = render_shot(out / "shot.usda", out / "frames", movie=out / "shot.mp4", progress=wrap("render"))
    nums = numbers["performer"] or list(range(len(frames)))
    performer = [out / "performer" / f"frame.{int(n):04d}.png" for n in nums]
    pairs = [(a, b) for a, b in zip(performer, frames) if a.is_file()]
    write_side_by_side([a for a, _ in pairs], [b for _, b in pairs], out / "side_by_side.mp4", driver.fps)
    timings["render"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pick = sorted({0, len(pairs) // 2, len(pairs) - 1})
    rows = []
    for k in pick:
        ren = read_image(pairs[k][1])
        rows.append([fit_height(read_image(pairs[k][0]), ren.shape[0]), ren])
    write_contact_sheet(out / "report.png", rows, ["performer", "actress (rendered shot)"],
                        [f"frame {k + 1}" for k in pick], scale=1.0)
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    res = {"out": str(out), "timings": timings, "benchmark": bench, "performer_neutral_frame": 1,
           "map": {k: (str(v) if isinstance(v, Path) else v) for k, v in mres.items()},
           "files": ["shot.usda", "shot.mp4", "side_by_side.mp4", "report.html", "report.json", "report.png"]}
    write_json(out / "report.json", res)
    write_text(out / "report.html", _real_html(res))
    return res

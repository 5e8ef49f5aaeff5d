"""Generate the sample subject: examples, teeth, training, held-out, meshes, performer.

:func:`generate_sample` writes the sample folder (``examples/``, ``teeth/``,
``training/``, ``heldout/``, ``heldout_novel/``, ``meshes/``, ``performer/``,
``contact_sheet.png``, ``manifest.json``); the CLI ``usdexpr sample`` wraps it. Same
arguments -> byte-identical files: every random choice comes from
``numpy.random.default_rng`` seeded by (seed, purpose).
"""

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.selection import select_examples
from ..errors import InputError
from ..io.atomic import write_text
from ..io.images import write_image
from ..io.layouts import load_layout
from ..io.points import write_points, write_sequence
from . import mesh, textures
from .expressions import Expression, random_expression, recombined_expression
from .model import load_model
from .pngio import write_png
from .performer import PIVOT, animate, head_matrix
from .scene import Camera, FaceRenderer
from .usdmesh import MeshTopology, write_mesh
from .wrinkles import WrinkleMaps

LAYOUT_FILE = Path(__file__).resolve().parents[1] / "layouts" / "ict134_points.json"
#: The 40 tracker-like points (the ict134 layout's ``track40`` subset), in this order.
TRACK40 = list(range(17, 27)) + list(range(36, 48)) + [30, 31, 33, 35, 48, 50, 51, 52, 54, 56, 57, 58,
                                                       60, 62, 64, 66, 8, 27]
#: Identity coefficients are N(0, IDENTITY_SIGMA), clipped to +-2.
IDENTITY_SIGMA = 0.9
#: Inner-lip gap (cm) above which an expression counts as open-mouthed (teeth visible).
OPEN_MOUTH_CM = 0.9


@dataclass
class SampleConfig:
    """Arguments of :func:`generate_sample` (defaults = the default sample)."""

    width: int = 600
    height: int = 800
    identity: int = 0
    seed: int = 0
    examples: int = 15
    teeth: int = 5
    training: int = 2000
    heldout: int = 30
    novel: int = 20
    performer_frames: int = 240
    wrinkles: bool = True
    fps: int = 24

    @property
    def texture_size(self):
        """Texture resolution: 1024 at 600x800, smaller for small samples (power of two >= 1.25 x height)."""
        s = 256
        while s < 1.25 * self.height and s < 1024:
            s *= 2
        return s


def layout_vertices():
    """The ict134 points' mesh vertex ids (134,) int64 and names."""
    data = json.loads(LAYOUT_FILE.read_text())
    return np.array([p["vertex"] for p in data["points"]], dtype=np.int64), [p["name"] for p in data["points"]]


def identity_coeffs(model, k):
    """Identity ``k``: 0 is the model's mean face; others are seeded draws."""
    if k == 0:
        return np.zeros(model.n_identity)
    rng = np.random.default_rng([k, 7919])
    return np.clip(rng.normal(0, IDENTITY_SIGMA, model.n_identity), -2, 2).round(4)


class UVAssets:
    """Identity-independent texture-space data: UV rasters of the textured groups, wrinkle patterns."""

    def __init__(self, groups, size, seed):
        g = groups["skin"]
        self.size = size
        self.skin = mesh.dilate_raster(mesh.raster_uv(g.st, g.faces, size), 4)
        self.head = mesh.dilate_raster(mesh.raster_uv(groups["head"].st, groups["head"].faces, size // 2), 4)
        eye_size = max(size // 2, 256)
        self.eyes = mesh.dilate_raster(mesh.raster_uv(groups["eyes"].st, groups["eyes"].faces, eye_size), 4)
        self.seed = seed
        self._wrinkles = None

    def wrinkle_maps(self, groups, neutral, landmarks):
        if self._wrinkles is None:
            self._wrinkles = WrinkleMaps(groups["skin"], self.skin, neutral, int(self.seed), landmarks)
            return self._wrinkles
        return self._wrinkles.for_identity(neutral, landmarks)


class IdentityRig:
    """Everything per identity: neutral head, albedo textures, wrinkle maps."""

    def __init__(self, model, groups, uv, k, seed):
        self.coeffs = identity_coeffs(model, k)
        self.neutral = model.identity_neutral(self.coeffs)
        rng = np.random.default_rng([seed, k, 11])
        self.look = textures.identity_look(rng)
        lm = self.neutral[model.landmarks68].astype(np.float64)
        self.textures = {}
        for name, r in (("skin", uv.skin), ("head", uv.head)):
            g = groups[name]
            pos = r.interpolate(self.neutral[g.vid], g.faces)
            self.textures[name] = textures.skin_albedo(pos, r.tri >= 0, lm, self.look, rng, r.size)
        self.textures["eyes"] = self._eye_texture(groups["eyes"], uv.eyes, rng)
        self.wrinkles = uv.wrinkle_maps(groups, self.neutral, lm)

    def _eye_texture(self, g, r, rng):
        size = r.size
        p = self.neutral[g.vid].astype(np.float64)
        left = g.vid < 23021
        centres = np.where(left[:, None], self.neutral[21451:23021].mean(axis=0), self.neutral[23021:24591].mean(axis=0))
        d = p - centres
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        ang = np.arccos(np.clip(d[:, 2], -1, 1))
        cs = d[:, :2] / np.maximum(np.linalg.norm(d[:, :2], axis=1, keepdims=True), 1e-9)
        vals = r.interpolate(np.concatenate([ang[:, None], cs], axis=1).astype(np.float32), g.faces)
        return textures.eye_albedo(vals[..., 0], vals[..., 1:], self.look, rng, size)


def _select(model, cfg, vids, rng, training_rng):
    """Pick the example, teeth, training and held-out expressions.

    Held-out, novel, examples and teeth come from one seeded pool, disjoint.
    The held-out and novel expressions are drawn first, at random, so they do
    not depend on how the examples are chosen; the examples are then chosen
    from the rest by region cover (:func:`usdexpr.core.selection.select_examples`,
    the paper's sec. 14 criterion per subregion), the teeth examples among
    the remaining open-mouth expressions by the cover of the teeth region,
    whose hull they share with the face examples. The hulls must cover the
    candidates and the training expressions (the subject's performance,
    points only). The training expressions come from a stream of their own
    (``training_rng``), so that ``--training N`` adds or removes training data
    without changing any held-out expression (the examples follow the
    expressions they must cover). Expression weights are continuous, so a
    training expression equal to a pool one has probability 0; one that is
    equal anyway is skipped.
    """
    names = model.expression_names
    n_total = cfg.examples + cfg.teeth + cfg.heldout + 2 * cfg.novel
    pool = [random_expression(rng, names) for _ in range(max(400, 3 * n_total))]

    def displacements(expressions):                     # (m, 134, 3) of the layout's vertices
        w = np.array([e.weights for e in expressions], dtype=np.float64).reshape(len(expressions), len(names))
        return np.tensordot(w, model.expressions[:, vids], 1)

    disp = displacements(pool)
    order = rng.permutation(len(pool))
    heldout = order[: cfg.heldout].tolist()
    pairs = order[cfg.heldout: cfg.heldout + 2 * cfg.novel].reshape(-1, 2)
    if len(pairs) < cfg.novel:
        raise InputError(f"--novel {cfg.novel}: only {len(pairs)} pairs of unused expressions in the pool of "
                         f"{len(pool)}; valid: fewer novel or held-out expressions")
    novel = [recombined_expression(pool[a], pool[b], names) for a, b in pairs]
    avail = np.sort(order[cfg.heldout + 2 * cfg.novel:])
    taken = {np.asarray(e.weights).tobytes() for e in pool + novel}
    training = []
    while len(training) < cfg.training:
        e = random_expression(training_rng, names)
        if np.asarray(e.weights).tobytes() not in taken:
            training.append(e)
    layout = load_layout("ict134")
    cand = np.concatenate([np.zeros((1,) + disp.shape[1:]), disp[avail]])   # row 0: the neutral
    # The hulls must cover the expressions the subject makes: the candidates and the training performance.
    cover = np.concatenate([cand, displacements(training)])
    face_regions = [r.points for r in layout.regions if not r.teeth]
    picks = select_examples(cover, face_regions, cfg.examples, 0, candidates=np.arange(len(cand)))
    ex = avail[np.asarray(picks[1:], dtype=np.int64) - 1]
    # Teeth: open mouths that best cover the teeth region's hull, which they share with the face examples
    # (the mouth interior is composited from both).
    gap = np.linalg.norm((model.neutral[vids[62]] + disp[:, 62]) - (model.neutral[vids[66]] + disp[:, 66]), axis=1)
    is_open = np.concatenate([[False], gap[avail] > OPEN_MOUTH_CM])
    is_open[picks] = False
    teeth = []
    if cfg.teeth:
        if is_open.sum() < cfg.teeth:
            raise InputError(f"--teeth {cfg.teeth}: only {int(is_open.sum())} open-mouth expressions in the pool of "
                             f"{len(pool)}; valid: fewer teeth examples")
        teeth_regions = [r.points for r in layout.regions if r.teeth]
        more = select_examples(cover, teeth_regions, len(picks) + cfg.teeth, picks,
                               candidates=np.flatnonzero(is_open))[len(picks):]
        teeth = avail[np.asarray(more, dtype=np.int64) - 1].tolist()
    neutral = Expression(np.zeros(len(names)), "neutral", "plain")
    return ([("neutral", neutral)] + [(f"e{i + 1:02d}_{pool[j].base}", pool[j]) for i, j in enumerate(ex)],
            [(f"t{i + 1:02d}_{pool[j].base}", pool[j]) for i, j in enumerate(teeth)],
            [(f"tr{i + 1:02d}_{e.base}", e) for i, e in enumerate(training)],
            [(f"h{i + 1:02d}_{pool[j].base}", pool[j]) for i, j in enumerate(heldout)],
            [(f"n{i + 1:02d}_{e.base.replace('+', '_')}", e) for i, e in enumerate(novel)])


def _weights_dict(names, w):
    return {n: float(v) for n, v in zip(names, w) if v != 0}


def _visible(pts, z, depth, tol=0.6):
    h, w = depth.shape
    c = np.clip(np.floor(pts).astype(int), 0, [w - 1, h - 1])
    d = depth[c[:, 1], c[:, 0]]
    return ((d > 0) & (z <= d + tol)).tolist()


def generate_sample(out, cfg=None, progress=None):
    """Write the sample subject under ``out``.

    ``out`` must be new, empty, or an earlier sample (it is replaced as a whole, at the end,
    so a failed run leaves no half-written sample and no stale files).

    Parameters
    ----------
    out : str or Path
    cfg : SampleConfig or None
    progress : callable(stage: str, done: int, total: int) or None

    Returns
    -------
    dict : the manifest that was written
    """
    cfg = cfg or SampleConfig()
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "manifest.json").is_file())):
        raise InputError(f"{out}: exists and is not a sample folder (no manifest.json); valid: a new or "
                         "empty folder, or one an earlier 'usdexpr sample' wrote (it is replaced)")
    out.parent.mkdir(parents=True, exist_ok=True)
    # Write everything into a hidden sibling and swap it in at the end: no half-written sample is left.
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    tmp.chmod(0o755)
    try:
        manifest = _generate(tmp, cfg, progress or (lambda *a: None))
        if out.exists():
            old = out.with_name(f".{out.name}.old-{tmp.name.rsplit('.', 1)[-1]}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def _generate(out, cfg, report):
    model = load_model()
    names = model.expression_names
    vids, point_names = layout_vertices()
    groups = {g: mesh.build_group(model, g) for g in mesh.GROUPS}
    topo = MeshTopology(model)
    cam = Camera(cfg.width, cfg.height)
    camera = cam.as_dict()
    examples, teeth, training, heldout, novel = _select(model, cfg, vids, np.random.default_rng([cfg.seed, 1]),
                                                 np.random.default_rng([cfg.seed, 7]))
    report("textures", 0, 2)
    uv = UVAssets(groups, cfg.texture_size, np.random.default_rng([cfg.seed, 5]).integers(2 ** 31))
    subject = IdentityRig(model, groups, uv, cfg.identity, cfg.seed)
    report("textures", 1, 2)
    manifest = {
        "generator": "usdexpr sample", "layout": "ict134",
        "seed": cfg.seed, "identity": cfg.identity, "identity_coeffs": subject.coeffs.tolist(),
        "size": [cfg.width, cfg.height], "wrinkles": cfg.wrinkles, "texture_size": cfg.texture_size,
        "camera": camera, "model": "ICT-FaceKit light (MIT, samples/ICT-FaceKit-LICENSE)",
        "sets": {},
    }
    renderer = FaceRenderer(groups, subject.textures, cam)
    try:
        write_text(out / "meshes" / "camera.json", json.dumps(camera, indent=1) + "\n")
        rendered = {}
        jobs = [("examples", examples), ("teeth", teeth), ("heldout", heldout), ("heldout_novel", novel)]
        n_img = sum(len(j[1]) for j in jobs)
        done = 0
        for folder, items in jobs:
            entries = {}
            for name, e in items:
                pos = model.shape(subject.neutral, e.weights)
                nmap, occ = subject.wrinkles.maps(pos, cfg.wrinkles)
                color, depth = renderer.render(pos, nmap, occlusion=occ)
                pts, z = cam.project(pos[vids].astype(np.float64))
                write_png(out / folder / f"{name}.png", color)
                write_points(out / folder / f"{name}.json", pts, layout="ict134")
                write_mesh(out / "meshes" / f"{name}.usdc", pos, topo)
                entries[name] = {"base": e.base, "variant": e.variant, "weights": _weights_dict(names, e.weights),
                                 "visible": _visible(pts, z, depth)}
                if folder in ("examples", "heldout"):
                    rendered[(folder, name)] = color
                done += 1
                report("images", done, n_img)
            manifest["sets"][folder] = entries
        entries = {}
        for name, e in training:
            pos = model.shape(subject.neutral, e.weights)
            pts, _ = cam.project(pos[vids].astype(np.float64))
            write_points(out / "training" / f"{name}.json", pts, layout="ict134")
            entries[name] = {"base": e.base, "variant": e.variant, "weights": _weights_dict(names, e.weights)}
        manifest["sets"]["training"] = entries
        if cfg.performer_frames > 0:
            manifest["performer"] = _performer(out, cfg, model, groups, uv, renderer, cam, vids, report)
    finally:
        renderer.close()
    from .sheet import contact_sheet

    write_image(out / "contact_sheet.png", contact_sheet(rendered, cfg))
    write_text(out / "manifest.json", json.dumps(manifest, indent=1, sort_keys=False) + "\n")
    return manifest


def _performer(out, cfg, model, groups, uv, renderer, cam, vids, report):
    k = cfg.identity + 1000
    rig = IdentityRig(model, groups, uv, k, cfg.seed)
    renderer.set_textures(rig.textures)
    rng = np.random.default_rng([cfg.seed, 2])
    weights, euler, trans, keys = animate(rng, model.expression_names, cfg.performer_frames, cfg.fps)
    w2c = cam.world_to_camera
    frames_pts, poses = [], []
    n = cfg.performer_frames
    for f in range(n):
        pos = model.shape(rig.neutral, weights[f])
        m = head_matrix(euler[f], trans[f])
        nmap, occ = rig.wrinkles.maps(pos, cfg.wrinkles)
        color, _ = renderer.render(pos, nmap, pose=m, occlusion=occ)
        world = pos[vids].astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        pts, _ = cam.project(world)
        frames_pts.append(pts)
        mc = w2c @ m
        poses.append({"rotation": [[round(float(v), 9) for v in row] for row in mc[:3, :3]],
                      "translation": [round(float(v), 6) for v in mc[:3, 3]],
                      "euler_deg": [round(float(v), 6) for v in euler[f]]})
        write_png(out / "performer" / "frames" / f"frame.{f + 1:04d}.png", color)
        report("performer", f + 1, n)
    frames_pts = np.array(frames_pts)
    write_sequence(out / "performer" / "points.json", frames_pts, layout="ict134", fps=cfg.fps)
    noise = np.random.default_rng([cfg.seed, 3]).normal(0.0, 1.0, (n, len(TRACK40), 2))
    write_sequence(out / "performer" / "tracked40.json", frames_pts[:, TRACK40] + noise, layout="ict134",
                   indices=TRACK40, fps=cfg.fps)
    pose = {"fps": cfg.fps, "camera": cam.as_dict(),
            "convention": "X_cam = rotation @ X_model + translation (X_model: the performer's head in model cm; "
                          "camera: opencv). euler_deg = [x, y, z] of the head rotation in model axes, "
                          "R = Rz Ry Rx, about the pivot " + str([float(v) for v in PIVOT]) + " cm",
            "frames": poses}
    write_text(out / "performer" / "pose.json", json.dumps(pose, indent=1) + "\n")
    return {"identity": k, "identity_coeffs": rig.coeffs.tolist(), "frames": n, "fps": cfg.fps,
            "keys": [{"frame": f + 1, "base": b, "variant": v} for f, b, v in keys if f < n],
            "tracked_noise_px": 1.0, "weights": [_weights_dict(model.expression_names, w) for w in weights]}

"""Where a shot frame's GL time goes, and what back-face culling would change: one process, one scene.

For each frame of a shot stage (``usdexpr.render.shot.ShotRenderer``, one
scene, updated per frame), the same scene is rendered, alternating, with:

- ``pyrender``: pyrender's own ``mesh.frag`` (what the renderer used before), colour only;
- ``face``: the renderer's program (``usdexpr.render.shading``), colour only;
- ``face+depth``: the same, read back as pyrender does (colour, and depth resolved,
  read and linearised) instead of the colour alone;
- ``face+cull``: ``face`` with back faces culled (the material single-sided).

and the CPU time of each render (all of llvmpipe's threads) and the pixels
against ``pyrender`` are reported. Then, where culling changes pixels, why:
a render that colours front faces green and back faces red gives, per pixel,
the share of its 4 MSAA samples on a back face; those pixels' distance to the
nearest fold edge (an edge between a front- and a back-facing triangle in the
camera's projection) and to the nearest boundary edge of the mesh, and the
mesh's orientation (interior edges traversed the same way by both triangles).

    python tools/measure_render_shading.py SHOT.usda [--frames 12] [--size 600x800]
"""

import argparse
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np


def _projected(r, t, pos):
    """(P, 2) pixel positions of the first mesh's local points at time ``t`` through the shot camera."""
    from pxr import UsdGeom

    xf = np.array(UsdGeom.Xformable(r.meshes[0].GetPrim()).ComputeLocalToWorldTransform(t)).reshape(4, 4).T
    cam = r._camera(t, None)
    w2c = np.linalg.inv(cam.pose)
    pc = (pos @ xf[:3, :3].T + xf[:3, 3]) @ w2c[:3, :3].T + w2c[:3, 3]
    fy = cam.fy_per_height * r.height
    cx = r.width / 2.0 - cam.offset[0] * r.width
    cy = r.height / 2.0 + cam.offset[1] * r.height
    return np.stack([cx + fy * pc[:, 0] / -pc[:, 2], cy - fy * pc[:, 1] / -pc[:, 2]], axis=1)


def _segment_distance(p, a, b):
    ab = b - a
    s = np.clip(((p - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + s[:, None] * ab - p, axis=1).min())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage")
    ap.add_argument("--frames", type=int, default=12, help="how many frames from the start (default 12)")
    ap.add_argument("--size", default="600x800")
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))

    from pyrender.shader_program import ShaderProgramCache

    from usdexpr.render.shading import FACE_FRAGMENT_SHADER, face_program_cache
    from usdexpr.render.shot import BACKGROUND, LIGHTS, ShotRenderer

    # the facing render: face.frag with its output replaced by green (front) / red (back)
    debug_dir = Path(tempfile.mkdtemp(prefix="facing-"))
    src = FACE_FRAGMENT_SHADER.read_text()
    out_line = next(x for x in src.splitlines() if x.strip().startswith("frag_color ="))
    src = src.replace(out_line, "    frag_color = gl_FrontFacing ? vec4(0.0, 1.0, 0.0, 1.0) : vec4(1.0, 0.0, 0.0, 1.0);")
    (debug_dir / "face.frag").write_text(src)

    with ShotRenderer(a.stage, size=(w, h)) as r:
        times = r.frames()[: a.frames]
        r.render(times[0])
        inner = r._renderer._r._renderer
        caches = {"pyrender": ShaderProgramCache(), "face": inner._program_cache}
        facing_cache = face_program_cache(len(LIGHTS), fragment_shader=debug_dir / "face.frag")
        cpu = defaultdict(list)
        diffs = defaultdict(list)
        why = []
        for t in times:
            scene = r.scene(t)
            imgs = {}
            for name, cache, cull in (("pyrender", caches["pyrender"], False), ("face", caches["face"], False),
                                      ("face+depth", caches["face"], False), ("face+cull", caches["face"], True),
                                      ("facing", facing_cache, False)):
                inner._program_cache = cache
                for s in r._states:
                    s.material.doubleSided = not cull
                c0 = time.process_time()
                if name == "face+depth":   # pyrender's read-back: colour, and the depth resolved and linearised
                    img = r._renderer.render(scene)[0]
                else:
                    img = r._renderer.render_color(scene)
                cpu[name].append(time.process_time() - c0)
                imgs[name] = img.astype(np.int16)
            for s in r._states:
                s.material.doubleSided = True
            inner._program_cache = caches["face"]
            for name in ("face", "face+depth", "face+cull"):
                d = np.abs(imgs[name] - imgs["pyrender"]).max(axis=2)
                diffs[name].append((int(d.max()), int((d > 0).sum()), int((d > 3).sum())))
            # share of back-face samples: red above the backdrop's share (its blue tells how much backdrop)
            f = imgs["facing"].astype(np.float64)
            bg = np.round(np.asarray(BACKGROUND) * 255)
            back = (f[..., 0] - bg[0] * f[..., 2] / bg[2]) / 255.0
            culled = np.abs(imgs["face+cull"] - imgs["face"]).max(axis=2) > 0
            pos, _, _, faces = r._states[0].arrays
            px = _projected(r, t, pos)
            p0, p1, p2 = px[faces[:, 0]], px[faces[:, 1]], px[faces[:, 2]]
            front = ((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])) < 0
            owners = defaultdict(list)
            for k, tri in enumerate(faces):
                for i in range(3):
                    owners[tuple(sorted((int(tri[i]), int(tri[(i + 1) % 3]))))].append(k)
            fold = np.array([e for e, o in owners.items() if len(o) == 2 and front[o[0]] != front[o[1]]])
            bnd = np.array([e for e, o in owners.items() if len(o) == 1])
            for y, x in zip(*np.nonzero(back > 0.1)):
                p = np.array([x + 0.5, y + 0.5])
                why.append((t, int(x), int(y), round(float(back[y, x]), 2), bool(culled[y, x]),
                            _segment_distance(p, px[fold[:, 0]], px[fold[:, 1]]) if len(fold) else np.inf,
                            _segment_distance(p, px[bnd[:, 0]], px[bnd[:, 1]]) if len(bnd) else np.inf))
        directed = Counter((int(tri[i]), int(tri[(i + 1) % 3])) for tri in faces for i in range(3))
        interior = [e for e, o in owners.items() if len(o) == 2]
        bad = sum(1 for u, v in interior if directed[(u, v)] != 1 or directed[(v, u)] != 1)
        n_back = int((~front).sum())

    print(f"{len(times)} frames of {a.stage} at {w}x{h}; CPU ms a render (median, all llvmpipe threads):")
    for name in ("pyrender", "face+depth", "face", "face+cull"):
        tot = [n for _, n, _ in diffs.get(name, [(0, 0, 0)])]
        print(f"  {name:10s} {1e3 * np.median(cpu[name]):7.1f}" + (
            "" if name == "pyrender" else
            f"   pixels against pyrender: {sum(tot)} in {sum(n > 0 for n in tot)} frames, "
            f"max {max(m for m, _, _ in diffs[name])} code values, "
            f"{sum(k for _, _, k in diffs[name])} by more than 3"))
    print(f"mesh (last frame): {len(faces)} triangles, {n_back} facing away from the camera; {len(interior)} interior "
          f"edges, {bad} traversed the same way by both triangles; {len(bnd)} boundary edges")
    print(f"pixels with a back-face sample (share > 0.1): {len(why)} in {len(times)} frames, "
          f"{sum(c for *_, c, _, _ in why)} of them changed by culling")
    if why:
        fd = np.array([x[5] for x in why])
        bd = np.array([x[6] for x in why])
        shares = Counter(x[3] for x in why)
        print(f"  their share of back-face samples: {dict(shares)}; px to the nearest fold edge: max {fd.max():.2f}, "
              f"median {np.median(fd):.2f}; px to the nearest boundary edge: min {bd.min():.1f}")


if __name__ == "__main__":
    main()

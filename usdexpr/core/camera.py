"""Pinhole cameras as dicts (OpenCV convention) and the maths of the shot's camera and head motion.

A camera is a mapping like the sample's ``meshes/camera.json``: ``width``,
``height``, ``fx``, ``fy``, ``cx``, ``cy`` (pixels) and ``world_to_camera``
(4x4 row-major, OpenCV axes: x right, y down, z forward). World units are cm.
Arrays in, arrays out: no files, no USD.
"""

import numpy as np

from .pose import project as project_pose

__all__ = ["CARD_HEIGHT_CM", "card_camera", "card_geometry", "project", "similarity_to_matrix",
           "usd_camera_from_opencv"]

#: Height of the face card (cm) when the subject has no mesh.
CARD_HEIGHT_CM = 25.0


def card_camera(size):
    """A frontal pinhole camera (OpenCV convention) seeing the card of a ``(W, H)`` image exactly.

    The card lies in the world plane z = 0, image pixel (u, v) at
    ``((u - W/2) k, (H/2 - v) k, 0)`` with ``k = CARD_HEIGHT_CM / H`` cm per pixel.

    Returns
    -------
    dict
        Like ``meshes/camera.json``: width, height, fx, fy, cx, cy,
        world_to_camera (4x4 row-major), convention.
    """
    w, h = (int(v) for v in size)
    k = CARD_HEIGHT_CM / h
    f = 2.0 * max(w, h)  # a long lens: nearly orthographic
    dist = f * k  # then one pixel of the image is one pixel of the card
    w2c = np.diag([1.0, -1.0, -1.0, 1.0])
    w2c[2, 3] = dist
    return {"width": w, "height": h, "fx": f, "fy": f, "cx": w / 2.0, "cy": h / 2.0,
            "world_to_camera": w2c.tolist(), "convention": "opencv: x right, y down, z forward"}


def card_geometry(size):
    """The card of a ``(W, H)`` image as a one-quad mesh in the plane z = 0 (see :func:`card_camera`).

    Returns
    -------
    points : (4, 3) float64
        cm; the image corners (0, H), (W, H), (W, 0), (0, 0), counter-clockwise in 3D.
    face_vertex_counts : (1,) int32
    face_vertex_indices : (4,) int32
    """
    w, h = size
    k = CARD_HEIGHT_CM / h
    uv = np.array([[0, h], [w, h], [w, 0], [0, 0]], dtype=np.float64)
    pts = np.stack([(uv[:, 0] - w / 2) * k, (h / 2 - uv[:, 1]) * k, np.zeros(4)], axis=1)
    return pts, np.array([4], np.int32), np.array([0, 1, 2, 3], np.int32)


def project(camera, points):
    """Pixel coordinates of world points (V, 3) through an OpenCV-convention camera dict -> (V, 2) float64.

    :func:`usdexpr.core.pose.project` with the dict's ``world_to_camera`` and intrinsics.
    """
    return project_pose(np.asarray(points, dtype=np.float64), np.asarray(camera["world_to_camera"], np.float64),
                        camera)


def similarity_to_matrix(sim, camera, pivot):
    """Lift an image-plane similarity to a 4x4 world transform (column-vector convention).

    The similarity ``u -> s R u + t`` (subject-image pixels) becomes, in camera
    coordinates, a rotation about the optical axis and a uniform scale about
    ``pivot`` followed by the translation that moves ``pivot``'s image the same
    way at ``pivot``'s depth.

    Parameters
    ----------
    sim : (a, b, tx, ty)
    camera : dict (OpenCV convention, see :func:`card_camera`)
    pivot : (3,) float64
        World point (the face's centre).

    Returns
    -------
    (4, 4) float64
    """
    a, b, tx, ty = (float(v) for v in sim)
    w2c = np.asarray(camera["world_to_camera"], dtype=np.float64)
    pc = w2c[:3, :3] @ pivot + w2c[:3, 3]
    c = project(camera, pivot[None])[0]
    c2 = np.array([a * c[0] - b * c[1] + tx, b * c[0] + a * c[1] + ty])
    shift = np.array([(c2[0] - c[0]) * pc[2] / camera["fx"], (c2[1] - c[1]) * pc[2] / camera["fy"], 0.0])
    L = np.array([[a, -b, 0.0], [b, a, 0.0], [0.0, 0.0, np.hypot(a, b)]])
    mc = np.eye(4)
    mc[:3, :3] = L
    mc[:3, 3] = pc + shift - L @ pc
    return np.linalg.inv(w2c) @ mc @ w2c


def usd_camera_from_opencv(camera, focal_length=50.0):
    """USD camera attributes for an OpenCV pinhole camera (the sample's ``camera.json``).

    Parameters
    ----------
    camera : mapping
        ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy`` (pixels) and
        ``world_to_camera`` (4x4 row-major, OpenCV axes).
    focal_length : float
        The focal length to author; apertures are scaled to match (only ratios matter).

    Returns
    -------
    dict
        ``focalLength``, ``horizontalAperture``, ``verticalAperture``,
        ``horizontalApertureOffset``, ``verticalApertureOffset`` (floats) and
        ``transform`` : (4, 4) float64 camera-to-world (column vectors, USD camera axes).
        Author ``transform.T`` as the camera's ``xformOp:transform`` (USD matrices are row-vector).
    """
    w, h = float(camera["width"]), float(camera["height"])
    fx, fy, cx, cy = (float(camera[k]) for k in ("fx", "fy", "cx", "cy"))
    w2c = np.asarray(camera.get("world_to_camera", np.eye(4)), dtype=np.float64).reshape(4, 4)
    h_ap, v_ap = focal_length * w / fx, focal_length * h / fy
    return {
        "focalLength": float(focal_length),
        "horizontalAperture": h_ap,
        "verticalAperture": v_ap,
        "horizontalApertureOffset": (w / 2.0 - cx) / w * h_ap,
        "verticalApertureOffset": (cy - h / 2.0) / h * v_ap,
        "transform": np.linalg.inv(np.diag([1.0, -1.0, -1.0, 1.0]) @ w2c),
    }

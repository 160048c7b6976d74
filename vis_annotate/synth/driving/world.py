"""A vectorised ray caster of planes and oriented boxes for a pinhole camera.

Camera axes follow OpenCV: x right, y down, z forward. The ray of pixel ``(u, v)`` (the pixel's
centre) is ``K^-1 [u, v, 1]^T``, whose z component is 1, so the ray parameter of a hit is its depth
``Z`` in the camera (not the distance along the ray). A pose ``T_w_c`` maps camera points into the
world, ``X_w = R X_c + t``; ``T_w_o`` maps a box's own (object) frame into the world.

Each pixel gets the depth of the nearest surface in front of the camera (0 where none is hit within
``FAR``: the sky), the index of that surface and coordinates anchored to it (metres), so that a texture
looked up by them moves with the geometry:

* a :class:`Plane` is two-sided and infinite; its coordinates are ``((X - origin) . axis_u,
  (X - origin) . axis_v)``;
* a :class:`Box` has faces 0..5 = -x, +x, -y, +y, -z, +z of its object frame; a face's coordinates
  run from the face's corner at the negative ends of its two in-face axes: (z, y) on the x faces,
  (x, z) on the y faces, (x, y) on the z faces (so "down" on a side face is +y).

Boxes are culled by their projection (clipped against a near plane) and tested front to back on
their screen rectangle only, skipping pixels already nearer than any of their points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Box", "Hits", "Plane", "cast_rays", "invert_pose", "kitti_intrinsics", "pixel_rays", "project_boxes"]

NEAR = 0.05  # m: hits nearer than this are ignored
FAR = 1000.0  # m: and farther ones (a plane seen edge-on would otherwise be hit at any distance)
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)  # [8, 3]
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if np.abs(_CORNERS[i] - _CORNERS[j]).sum() == 2])


def kitti_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI-like ``[3, 3]`` K: fx = fy = 0.58 W (KITTI's 721 px at 1242 px), centred principal point."""
    f = 0.58 * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Plane:
    """An infinite two-sided plane through ``origin`` spanned by the orthonormal ``axis_u``, ``axis_v``.

    Attributes:
        origin: ``[3]`` a point of the plane (world frame, m).
        axis_u, axis_v: ``[3]`` orthonormal in-plane directions of the surface coordinates.
    """

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray


@dataclass(frozen=True)
class Box:
    """An oriented box.

    Attributes:
        T_w_o: ``[4, 4]`` pose of the box's frame (origin at the box centre) in the world.
        half_size: ``[3]`` half extents along the box's x, y, z axes, m.
    """

    T_w_o: np.ndarray
    half_size: np.ndarray


@dataclass(frozen=True)
class Hits:
    """What each pixel's ray hits first (``H x W`` frame).

    Attributes:
        depth: ``[H, W]`` float32 depth Z in the camera, m; 0 where nothing is hit.
        surface: ``[H, W]`` int32 index of the surface hit: planes ``0..P-1``, then boxes
            ``P..P+B-1`` in the order given; -1 where nothing is hit.
        face: ``[H, W]`` int8 box face 0..5 (-x, +x, -y, +y, -z, +z), 0 on planes, -1 where nothing is hit.
        coords: ``[2, H, W]`` float32 surface coordinates of the hit point, m (module docstring);
            0 where nothing is hit.
    """

    depth: np.ndarray
    surface: np.ndarray
    face: np.ndarray
    coords: np.ndarray


def pixel_rays(K: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """x and y components of the camera rays ``K^-1 [u, v, 1]^T`` of the pixel centres (z is 1).

    The rays of a pinhole camera without skew are affine in the pixel coordinates, so they are
    given as ``x [W]`` (per column) and ``y [H]`` (per row), float64.
    """
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2].tolist() != [0, 0, 1]:
        raise ValueError(f"K: expected a pinhole camera without skew [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K}")
    return (np.arange(width) - K[0, 2]) / K[0, 0], (np.arange(height) - K[1, 2]) / K[1, 1]


def _ray_component(M: np.ndarray, i: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``[h, w]`` float32 component ``i`` of the rays rotated by ``M`` (``[3, 3]``): ``M[i] . (x, y, 1)``."""
    return (
        np.float32(M[i, 0]) * x[None].astype(np.float32) + np.float32(M[i, 1]) * y[:, None].astype(np.float32)
    ) + np.float32(M[i, 2])


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Exact SE(3) inverse ``[R^T, -R^T t]`` of ``[..., 4, 4]`` poses (``T_a_b -> T_b_a``)."""
    inv = np.zeros_like(T)
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    inv[..., :3, :3] = R_t
    inv[..., :3, 3] = -(R_t @ T[..., :3, 3, None])[..., 0]
    inv[..., 3, 3] = 1.0
    return inv


def project_boxes(
    boxes: list[Box], K: np.ndarray, T_w_c: np.ndarray, near: float = NEAR
) -> tuple[np.ndarray, np.ndarray]:
    """Image extent of boxes: the bounding rectangle of their projection, clipped at the near plane.

    Args:
        boxes: ``B`` boxes (world frame).
        K: ``[3, 3]`` intrinsics.
        T_w_c: ``[4, 4]`` camera pose.
        near: depth of the clipping plane, m.

    Returns:
        A tuple ``(extent, z_min)``: ``extent [B, 4]`` float64 ``(u_min, v_min, u_max, v_max)`` in
        pixels, not clipped to the frame (NaN for a box wholly behind the near plane);
        ``z_min [B]`` the smallest depth of the box's part in front of the near plane (inf if none).
    """
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0)
    T_c_o = invert_pose(T_w_c) @ np.stack([b.T_w_o for b in boxes])  # [B, 4, 4]
    corners = _CORNERS * np.stack([b.half_size for b in boxes])[:, None]  # [B, 8, 3]
    corners = corners @ np.swapaxes(T_c_o[:, :3, :3], 1, 2) + T_c_o[:, None, :3, 3]
    # Where an edge crosses the near plane, its crossing point bounds the visible part too.
    a, b = corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]  # [B, 12, 3]
    za, zb = a[..., 2] - near, b[..., 2] - near
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = a + (za / (za - zb))[..., None] * (b - a)
    points = np.concatenate([corners, crossing], 1)  # [B, 20, 3]
    keep = np.concatenate([corners[..., 2] >= near, za * zb < 0], 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (points @ K.T)[..., :2] / points[..., 2:]
    uv = np.where(keep[..., None], uv, np.nan)
    z = np.where(keep, points[..., 2], np.inf)
    any_kept = keep.any(1)
    extent = np.full((len(boxes), 4), np.nan)
    extent[any_kept, :2] = np.nanmin(uv[any_kept], 1)
    extent[any_kept, 2:] = np.nanmax(uv[any_kept], 1)
    return extent, z.min(1)


def cast_rays(
    K: np.ndarray,
    T_w_c: np.ndarray,
    height: int,
    width: int,
    planes: list[Plane] = (),
    boxes: list[Box] = (),
    *,
    near: float = NEAR,
    far: float = FAR,
) -> Hits:
    """Cast the rays of every pixel centre against planes and boxes (the nearest hit wins).

    Args:
        K: ``[3, 3]`` intrinsics of a pinhole camera without skew.
        T_w_c: ``[4, 4]`` camera pose in the world.
        height, width: frame size ``H x W``.
        planes: planes, surfaces ``0..P-1``.
        boxes: boxes, surfaces ``P..P+B-1``. The camera must be outside every box.
        near, far: hits at depth ``<= near`` or ``>= far`` are ignored, m.

    Returns:
        The depth, surface, face and surface coordinates of every pixel (:class:`Hits`).
    """
    H, W = height, width
    ray_x, ray_y = pixel_rays(K, H, W)
    depth = np.zeros((H, W), np.float32)
    surface = np.full((H, W), -1, np.int32)
    face = np.full((H, W), -1, np.int8)
    coords = np.zeros((2, H, W), np.float32)
    for index, plane in enumerate(planes):
        # In plane coordinates (rows: axis_u, axis_v, normal) the ray is o + t d, and the plane is z = 0.
        basis = np.stack([plane.axis_u, plane.axis_v, np.cross(plane.axis_u, plane.axis_v)])
        M, o = basis @ T_w_c[:3, :3], basis @ (T_w_c[:3, 3] - plane.origin)
        d_n = _ray_component(M, 2, ray_x, ray_y)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(-o[2]) / d_n
        win = (t > near) & (t < far) & ((depth == 0) | (t < depth))
        depth[win], surface[win], face[win] = t[win], index, 0
        for axis in (0, 1):
            coords[axis][win] = (np.float32(o[axis]) + t * _ray_component(M, axis, ray_x, ray_y))[win]
    extent, z_min = project_boxes(list(boxes), K, T_w_c, near)
    for b in np.argsort(z_min, kind="stable"):
        if not np.isfinite(z_min[b]):
            break
        u0, v0 = max(int(np.ceil(extent[b, 0])), 0), max(int(np.ceil(extent[b, 1])), 0)
        u1, v1 = min(int(np.floor(extent[b, 2])) + 1, W), min(int(np.floor(extent[b, 3])) + 1, H)
        if u0 >= u1 or v0 >= v1:
            continue
        region = depth[v0:v1, u0:u1]
        if not ((region == 0) | (region > z_min[b])).any():
            continue  # hidden behind nearer surfaces
        box = boxes[b]
        T_o_c = invert_pose(box.T_w_o) @ T_w_c
        o, e = T_o_c[:3, 3], box.half_size
        x, y = ray_x[u0:u1], ray_y[v0:v1]
        d = [_ray_component(T_o_c[:3, :3], i, x, y) for i in range(3)]  # rays in the box frame
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = [np.float32(1) / d[i] for i in range(3)]
            slabs = [(np.float32(-e[i] - o[i]) * inverse[i], np.float32(e[i] - o[i]) * inverse[i]) for i in range(3)]
        t_min = [np.minimum(a, b) for a, b in slabs]  # entering each slab
        t_max = [np.maximum(a, b) for a, b in slabs]
        t_near = np.maximum(np.maximum(t_min[0], t_min[1]), t_min[2])
        t_far = np.minimum(np.minimum(t_max[0], t_max[1]), t_max[2])
        win = (t_near <= t_far) & (t_near > near) & (t_near < far) & ((region == 0) | (t_near < region))
        if not win.any():
            continue
        axis = np.where(t_min[0] == t_near, 0, np.where(t_min[1] == t_near, 1, 2)).astype(np.int8)
        d_axis = np.where(axis == 0, d[0], np.where(axis == 1, d[1], d[2]))
        # A ray entering along +axis comes in through the face on the negative side.
        region[win] = t_near[win]
        surface[v0:v1, u0:u1][win] = len(planes) + b
        face[v0:v1, u0:u1][win] = (2 * axis + (d_axis < 0))[win]
        local = [np.float32(o[i] + e[i]) + t_near * d[i] for i in range(3)]  # from the box corner
        coords[0, v0:v1, u0:u1][win] = np.where(axis == 0, local[2], local[0])[win]
        coords[1, v0:v1, u0:u1][win] = np.where(axis == 1, local[2], local[1])[win]
    return Hits(depth, surface, face, coords)

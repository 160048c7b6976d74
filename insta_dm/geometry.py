"""Cameras, poses, inverse warping and the paper's forward projection.

Conventions (binding, see ``DESIGN.md``):

* Pixel ``(u, v)`` is the *centre* of the pixel in column ``u``, row ``v``; the image covers
  ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``. ``grid_sample`` is always called with
  ``align_corners=False`` and ``x_norm = (2u + 1) / W - 1``. A sample is valid between the
  border pixels' centres (``0 <= u <= W - 1``), where bilinear sampling interpolates; a splatted
  point goes to the pixel whose area contains it (rounding, never truncation).
* Resizing by ``s`` maps intrinsics as ``fx' = s fx``, ``cx' = s (cx + 0.5) - 0.5`` (same for y).
* A pose ``T_b_a`` maps 3D points in camera-a coordinates to camera-b coordinates:
  ``X_b = R X_a + t``. Pose 6-vectors are ``(tx, ty, tz, rx, ry, rz)``, Euler radians,
  ``R = Rx(rx) Ry(ry) Rz(rz)`` (or axis-angle when asked for).
* Depth ``<= 0`` means "no depth": such pixels are neither projected nor splatted and are
  invalid in every warp.
* Depths and translations share one unit (metres, or the network's scale-free unit).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "check_shape",
    # rotations and poses
    "euler_to_rotation",
    "rotation_to_euler",
    "axis_angle_to_rotation",
    "rotation_to_axis_angle",
    "pose_vec_to_mat",
    "mat_to_pose_vec",
    "invert_pose",
    "compose_poses",
    "transform_points",
    # camera
    "pixel_grid",
    "backproject",
    "project",
    "reproject",
    "scale_intrinsics",
    "crop_intrinsics",
    "pixel_to_grid",
    # warps
    "inverse_warp",
    "inverse_warp_with_depth",
    "transform_depth",
    "splat_depth",
    "forward_warp",
    "binarize_mask",
    "inverse_warp_mask",
    "forward_warp_mask",
    # image terms
    "ssim",
    "edge_aware_smoothness",
]

_ROTATIONS = ("euler", "axis_angle")


def check_shape(x: Tensor, spec: str, name: str, dims: dict[str, int] | None = None) -> dict[str, int]:
    """Check a tensor's shape against a symbolic spec and bind its named dimensions.

    Args:
        x: the tensor to check.
        spec: space-separated dimensions, e.g. ``"B 1 H W"``; digits are literal sizes, names
            bind to the first size seen, and one ``"..."`` matches any number of dimensions.
        name: the argument's name, used in the error message.
        dims: sizes already bound by earlier checks (e.g. ``B``, ``H``, ``W`` of the image).

    Returns:
        ``dims`` updated with the names bound by this check (a new dict).

    Raises:
        TypeError: ``x`` is not a tensor.
        ValueError: the shape does not match, e.g.
            ``"depth: expected shape [B, 1, H, W] with B=2, H=8, W=8, got [2, 1, 8, 9]"``.
    """
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    tokens = spec.split()
    shape = tuple(x.shape)
    if "..." in tokens:
        cut = tokens.index("...")
        head, tail = tokens[:cut], tokens[cut + 1 :]
        ok = len(shape) >= len(head) + len(tail)
        pairs = list(zip(head, shape)) + list(zip(tail, shape[len(shape) - len(tail) :]))
    else:
        ok = len(shape) == len(tokens)
        pairs = list(zip(tokens, shape))
    bound = dict(dims or {})
    for token, size in pairs if ok else ():
        if token.isdigit():
            ok = size == int(token)
        elif token in bound:
            ok = size == bound[token]
        else:
            bound[token] = size
        if not ok:
            break
    if not ok:
        known = ", ".join(f"{k}={v}" for k, v in (dims or {}).items() if k in tokens)
        where = f" with {known}" if known else ""
        raise ValueError(f"{name}: expected shape [{', '.join(tokens)}]{where}, got {list(shape)}")
    return bound


def _check_rotation(rotation: str) -> None:
    if rotation not in _ROTATIONS:
        raise ValueError(f"rotation: expected one of {_ROTATIONS}, got {rotation!r}")


# ----------------------------------------------------------------------------------------------
# Rotations and poses
# ----------------------------------------------------------------------------------------------


def euler_to_rotation(angles: Tensor) -> Tensor:
    """Rotation matrices from Euler angles, ``R = Rx(rx) Ry(ry) Rz(rz)``.

    Args:
        angles: ``[..., 3]`` angles ``(rx, ry, rz)`` in radians.

    Returns:
        ``[..., 3, 3]`` rotation matrices.
    """
    check_shape(angles, "... 3", "angles")
    cx, cy, cz = angles.cos().unbind(-1)
    sx, sy, sz = angles.sin().unbind(-1)
    rows = (
        (cy * cz, -cy * sz, sy),
        (cx * sz + sx * sy * cz, cx * cz - sx * sy * sz, -sx * cy),
        (sx * sz - cx * sy * cz, sx * cz + cx * sy * sz, cx * cy),
    )
    return torch.stack([torch.stack(row, -1) for row in rows], -2)


def rotation_to_euler(R: Tensor, *, eps: float = 1e-6) -> Tensor:
    """Euler angles of rotation matrices, the exact inverse of :func:`euler_to_rotation`.

    ``ry`` is returned in ``[-pi/2, pi/2]``; at gimbal lock (``|ry| = pi/2``) ``rz`` is set to 0.

    Args:
        R: ``[..., 3, 3]`` rotation matrices.
        eps: ``cos(ry)`` below which the gimbal-lock branch is taken.

    Returns:
        ``[..., 3]`` angles ``(rx, ry, rz)`` in radians.
    """
    check_shape(R, "... 3 3", "R")
    cos_y = torch.hypot(R[..., 0, 0], R[..., 0, 1])
    ry = torch.atan2(R[..., 0, 2], cos_y)
    rx = torch.atan2(-R[..., 1, 2], R[..., 2, 2])
    rz = torch.atan2(-R[..., 0, 1], R[..., 0, 0])
    # Gimbal lock: only rx + sign(sy) rz is defined; R[1, 0:2] = (sin, cos) of it.
    locked = cos_y < eps
    rx_locked = torch.sign(R[..., 0, 2]) * torch.atan2(R[..., 1, 0], R[..., 1, 1])
    rx = torch.where(locked, rx_locked, rx)
    rz = torch.where(locked, torch.zeros_like(rz), rz)
    return torch.stack([rx, ry, rz], -1)


def _skew(w: Tensor) -> Tensor:
    """``[..., 3] -> [..., 3, 3]`` cross-product matrices ``[w]_x``."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack(r, -1) for r in ((o, -z, y), (z, o, -x), (-y, x, o))], -2)


def axis_angle_to_rotation(axis_angle: Tensor) -> Tensor:
    """Rotation matrices from axis-angle vectors (Rodrigues), smooth at zero angle.

    Args:
        axis_angle: ``[..., 3]`` rotation axis times angle in radians.

    Returns:
        ``[..., 3, 3]`` rotation matrices.
    """
    check_shape(axis_angle, "... 3", "axis_angle")
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]  # [..., 1, 1]
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1 - theta2 / 6, theta.sin() / theta)  # sin(t) / t
    b = torch.where(small, 0.5 - theta2 / 24, (1 - theta.cos()) / theta2_safe)  # (1 - cos t) / t^2
    K = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * K + b * (K @ K)


def rotation_to_axis_angle(R: Tensor) -> Tensor:
    """Axis-angle vectors of rotation matrices (via a unit quaternion, robust near 0 and pi).

    Args:
        R: ``[..., 3, 3]`` rotation matrices.

    Returns:
        ``[..., 3]`` axis times angle, angle in ``[0, pi]`` radians.
    """
    check_shape(R, "... 3 3", "R")
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Four times the squares of (w, x, y, z); build the quaternion from the largest (Shepperd).
    sq = torch.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], -1)
    best = sq.argmax(-1, keepdim=True)
    # Row i: 4 * q_i * (w, x, y, z).
    cands = torch.stack(
        [
            torch.stack([sq[..., 0], r21 - r12, r02 - r20, r10 - r01], -1),
            torch.stack([r21 - r12, sq[..., 1], r01 + r10, r02 + r20], -1),
            torch.stack([r02 - r20, r01 + r10, sq[..., 2], r12 + r21], -1),
            torch.stack([r10 - r01, r02 + r20, r12 + r21, sq[..., 3]], -1),
        ],
        -2,
    )
    q = torch.take_along_dim(cands, best[..., None], -2).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)  # w >= 0: angle in [0, pi]
    w, v = q[..., :1], q[..., 1:]
    n = v.norm(dim=-1, keepdim=True)
    small = n < 1e-8
    n_safe = torch.where(small, torch.ones_like(n), n)
    scale = torch.where(small, 2 / w, 2 * torch.atan2(n, w) / n_safe)
    return v * scale


def pose_vec_to_mat(pose: Tensor, rotation: str = "euler") -> Tensor:
    """4x4 rigid transforms from 6-vectors.

    Args:
        pose: ``[B, 6]`` ``(tx, ty, tz, r1, r2, r3)``: translation, then the rotation as Euler
            radians ``(rx, ry, rz)`` with ``R = Rx Ry Rz`` or as an axis-angle vector.
        rotation: ``"euler"`` or ``"axis_angle"``.

    Returns:
        ``[B, 4, 4]`` transforms ``[[R, t], [0, 1]]``; the direction is the caller's (name it).
    """
    check_shape(pose, "B 6", "pose")
    _check_rotation(rotation)
    to_rotation = euler_to_rotation if rotation == "euler" else axis_angle_to_rotation
    R = to_rotation(pose[:, 3:])
    T = torch.zeros(pose.shape[0], 4, 4, dtype=pose.dtype, device=pose.device)
    T[:, :3, :3] = R
    T[:, :3, 3] = pose[:, :3]
    T[:, 3, 3] = 1
    return T


def mat_to_pose_vec(T: Tensor, rotation: str = "euler") -> Tensor:
    """6-vectors of 4x4 rigid transforms, the inverse of :func:`pose_vec_to_mat`.

    Args:
        T: ``[B, 4, 4]`` rigid transforms.
        rotation: ``"euler"`` or ``"axis_angle"``.

    Returns:
        ``[B, 6]`` ``(tx, ty, tz, r1, r2, r3)``.
    """
    check_shape(T, "B 4 4", "T")
    _check_rotation(rotation)
    from_rotation = rotation_to_euler if rotation == "euler" else rotation_to_axis_angle
    return torch.cat([T[:, :3, 3], from_rotation(T[:, :3, :3])], -1)


def invert_pose(T_b_a: Tensor) -> Tensor:
    """Exact inverse of rigid transforms, ``[R^T, -R^T t]`` (no Euler round trip).

    Args:
        T_b_a: ``[..., 4, 4]`` rigid transforms.

    Returns:
        ``[..., 4, 4]`` ``T_a_b``.
    """
    check_shape(T_b_a, "... 4 4", "T_b_a")
    Rt = T_b_a[..., :3, :3].transpose(-1, -2)
    t = -Rt @ T_b_a[..., :3, 3:]
    bottom = T_b_a.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(*T_b_a.shape[:-2], 1, 4)
    return torch.cat([torch.cat([Rt, t], -1), bottom], -2)


def compose_poses(T_c_b: Tensor, T_b_a: Tensor) -> Tensor:
    """Chain rigid transforms: ``T_c_a = T_c_b T_b_a``.

    Args:
        T_c_b: ``[..., 4, 4]`` camera-b to camera-c.
        T_b_a: ``[..., 4, 4]`` camera-a to camera-b.

    Returns:
        ``[..., 4, 4]`` camera-a to camera-c.
    """
    check_shape(T_c_b, "... 4 4", "T_c_b")
    check_shape(T_b_a, "... 4 4", "T_b_a")
    return T_c_b @ T_b_a


def transform_points(T_dst_src: Tensor, points: Tensor) -> Tensor:
    """Apply rigid transforms to 3D points.

    Args:
        T_dst_src: ``[B, 4, 4]`` maps camera-src points to camera-dst.
        points: ``[B, 3, *]`` points in camera-src coordinates (any trailing layout, e.g. ``H, W``).

    Returns:
        ``[B, 3, *]`` the points in camera-dst coordinates.
    """
    dims = check_shape(T_dst_src, "B 4 4", "T_dst_src")
    check_shape(points, "B 3 ...", "points", dims)
    T = T_dst_src.to(points.dtype)
    flat = points.reshape(*points.shape[:2], -1)
    return (T[:, :3, :3] @ flat + T[:, :3, 3:]).view_as(points)


# ----------------------------------------------------------------------------------------------
# Camera
# ----------------------------------------------------------------------------------------------


def pixel_grid(
    height: int, width: int, *, dtype: torch.dtype | None = None, device: torch.device | str | None = None
) -> Tensor:
    """Homogeneous pixel-centre coordinates.

    Args:
        height: ``H``. width: ``W``.

    Returns:
        ``[3, H, W]``: ``(u, v, 1)`` with ``u`` the column and ``v`` the row index.
    """
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)])


def backproject(depth: Tensor, K: Tensor) -> Tensor:
    """Lift every pixel to 3D: ``X = D(p) K^-1 [u, v, 1]^T``.

    Args:
        depth: ``[B, 1, H, W]`` depth (Z, not ray length).
        K: ``[B, 3, 3]`` intrinsics.

    Returns:
        ``[B, 3, H, W]`` points in camera coordinates.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(K, "B 3 3", "K", dims)
    B, _, H, W = depth.shape
    rays = torch.linalg.inv(K.to(depth.dtype)) @ pixel_grid(H, W, dtype=depth.dtype, device=depth.device).view(3, -1)
    return rays.view(B, 3, H, W) * depth


def project(points: Tensor, K: Tensor, *, eps: float = 1e-3) -> Tensor:
    """Project 3D points to pixel coordinates; ``Z`` is clamped to ``eps`` (mask ``Z <= eps`` yourself).

    Args:
        points: ``[B, 3, H, W]`` points in camera coordinates.
        K: ``[B, 3, 3]`` intrinsics.
        eps: smallest depth divided by.

    Returns:
        ``[B, 2, H, W]`` pixel coordinates ``(u, v)`` (pixel-centre convention).
    """
    dims = check_shape(points, "B 3 H W", "points")
    check_shape(K, "B 3 3", "K", dims)
    p = torch.einsum("bij,bjhw->bihw", K.to(points.dtype), points)
    return p[:, :2] / p[:, 2:].clamp(min=eps)


def _reprojection(T_dst_src: Tensor, K_src: Tensor, K_dst: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """``M = K_dst R K_src^-1 [B, 3, 3]`` and ``k = K_dst t [B, 3]``: ``p_dst ~ D M p + k``."""
    T = T_dst_src.to(dtype)
    K_dst = K_dst.to(dtype)
    M = K_dst @ T[:, :3, :3] @ torch.linalg.inv(K_src.to(dtype))
    return M, (K_dst @ T[:, :3, 3:])[..., 0]


def _project_depth(depth: Tensor, M: Tensor, k: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """``p = D M [u, v, 1]^T + k`` for every pixel centre, channels last (no per-pixel matmul).

    Returns ``xy = p[:2] / max(p[2], eps)`` as ``[B, H, W, 2]`` and ``z = p[2]`` as ``[B, H, W, 1]``.
    """
    B, _, H, W = depth.shape
    u = torch.arange(W, dtype=M.dtype, device=M.device)[:, None]
    v = torch.arange(H, dtype=M.dtype, device=M.device)[:, None, None]
    M = M[:, None, None]  # [B, 1, 1, 3, 3]
    rays = M[..., 0] * u + M[..., 1] * v + M[..., 2]  # [B, H, W, 3]
    p = torch.addcmul(k[:, None, None], rays, depth.reshape(B, H, W, 1))
    z = p[..., 2:]
    return p[..., :2] / z.clamp(min=eps), z


def _rays(M: Tensor, height: int, width: int) -> Tensor:
    """``M [u, v, 1]^T`` for every pixel centre: ``M [B, R, 3]`` -> ``[B, R, H, W]`` (no matmul)."""
    u = torch.arange(width, dtype=M.dtype, device=M.device)
    v = torch.arange(height, dtype=M.dtype, device=M.device)[:, None]
    return (M[:, :, 0, None, None] * u + M[:, :, 1, None, None] * v).add_(M[:, :, 2, None, None])


def reproject(
    depth: Tensor, T_dst_src: Tensor, K_src: Tensor, K_dst: Tensor, *, eps: float = 1e-3
) -> tuple[Tensor, Tensor]:
    """Where every pixel of a depth map lands in another camera (back-project, move, project).

    Fused as ``p_dst ~ D (K_dst R K_src^-1) p + K_dst t``: one 3x3 per image, no per-pixel matmul.

    Args:
        depth: ``[B, 1, H, W]`` depth in camera src.
        T_dst_src: ``[B, 4, 4]`` maps camera-src points to camera-dst.
        K_src: ``[B, 3, 3]`` intrinsics of the depth map's pixel grid.
        K_dst: ``[B, 3, 3]`` intrinsics of camera dst.
        eps: smallest depth divided by (mask ``z <= eps`` yourself).

    Returns:
        A tuple ``(uv, z)``: ``uv [B, 2, H, W]`` pixel coordinates in camera dst and
        ``z [B, 1, H, W]`` depth of the point in camera dst.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(T_dst_src, "B 4 4", "T_dst_src", dims)
    check_shape(K_src, "B 3 3", "K_src", dims)
    check_shape(K_dst, "B 3 3", "K_dst", dims)
    uv, z = _project_depth(depth, *_reprojection(T_dst_src, K_src, K_dst, depth.dtype), eps)
    return uv.permute(0, 3, 1, 2), z.permute(0, 3, 1, 2)


def scale_intrinsics(K: Tensor, sx: float, sy: float | None = None) -> Tensor:
    """Intrinsics of an image resized by ``(sx, sy)``, pixel-centre convention.

    ``fx' = sx fx``, ``cx' = sx (cx + 0.5) - 0.5`` (same for y). (The paper's upsampled ``K``
    puts ``alpha W, alpha H`` where the principal point belongs: a typo, not followed.)

    Args:
        K: ``[B, 3, 3]`` intrinsics.
        sx: horizontal scale (new width / old width). sy: vertical scale, default ``sx``.

    Returns:
        ``[B, 3, 3]`` scaled intrinsics.
    """
    check_shape(K, "B 3 3", "K")
    sy = sx if sy is None else sy
    S = K.new_tensor([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ K


def crop_intrinsics(K: Tensor, left: float, top: float) -> Tensor:
    """Intrinsics of an image cropped so that pixel ``(left, top)`` becomes ``(0, 0)``.

    Args:
        K: ``[B, 3, 3]`` intrinsics.
        left: columns removed on the left. top: rows removed on top.

    Returns:
        ``[B, 3, 3]`` intrinsics with ``cx - left``, ``cy - top``.
    """
    check_shape(K, "B 3 3", "K")
    S = K.new_tensor([[1.0, 0.0, -left], [0.0, 1.0, -top], [0.0, 0.0, 1.0]])
    return S @ K


def _grid_matrix(height: int, width: int, like: Tensor) -> Tensor:
    """``[3, 3]`` map from pixels to ``grid_sample(align_corners=False)`` coordinates."""
    return like.new_tensor([[2 / width, 0, 1 / width - 1], [0, 2 / height, 1 / height - 1], [0, 0, 1]])


def pixel_to_grid(uv: Tensor, height: int, width: int) -> Tensor:
    """Normalise pixel coordinates for ``grid_sample(..., align_corners=False)``.

    Args:
        uv: ``[B, 2, H', W']`` pixel coordinates (pixel-centre convention).
        height: ``H`` of the image sampled. width: ``W`` of the image sampled.

    Returns:
        ``[B, H', W', 2]`` with ``x = (2u + 1) / W - 1``, ``y = (2v + 1) / H - 1``: the image
        area ``[-0.5, W - 0.5] x [-0.5, H - 0.5]`` maps to ``[-1, 1]^2``.
    """
    check_shape(uv, "B 2 H W", "uv")
    size = uv.new_tensor([width, height]).view(1, 2, 1, 1)
    return ((2 * uv + 1) / size - 1).permute(0, 2, 3, 1)


# ----------------------------------------------------------------------------------------------
# Warps
# ----------------------------------------------------------------------------------------------


def inverse_warp_with_depth(
    image: Tensor, depth: Tensor, T_src_tgt: Tensor, K: Tensor, *, eps: float = 1e-3
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`inverse_warp`, also returning the target points' depth in the source camera.

    Args:
        image: ``[B, C, H, W]`` source view.
        depth: ``[B, 1, H, W]`` target view's depth; ``<= 0`` is no depth.
        T_src_tgt: ``[B, 4, 4]`` maps target-camera points to source-camera coordinates.
        K: ``[B, 3, 3]`` intrinsics of both views.
        eps: points with source depth ``<= eps`` are behind the camera (invalid).

    Returns:
        A tuple ``(warped, valid, computed_depth)``:
        ``warped [B, C, H, W]`` the source bilinearly sampled at the target pixels' projections
        (0 where invalid); ``valid [B, 1, H, W]`` (image's dtype) 1 where the target depth is
        positive and its projection lands in front of the source camera and inside its image
        (``0 <= u <= W - 1``, ``0 <= v <= H - 1``: bilinear interpolation, no extrapolation);
        ``computed_depth [B, 1, H, W]`` the depth of each target pixel's 3D point in the source
        camera (the paper's scale-consistent ``D^sc``, see :func:`transform_depth`).
    """
    dims = check_shape(image, "B C H W", "image")
    check_shape(depth, "B 1 H W", "depth", dims)
    check_shape(T_src_tgt, "B 4 4", "T_src_tgt", dims)
    check_shape(K, "B 3 3", "K", dims)
    H, W = image.shape[-2:]
    # Project straight into grid_sample's normalised coordinates (K_dst = N K), channels last.
    M, k = _reprojection(T_src_tgt, K, _grid_matrix(H, W, K) @ K, depth.dtype)
    grid, z = _project_depth(depth, M, k, eps)
    z = z.permute(0, 3, 1, 2)
    # Inside = between the border pixels' centres, u in [0, W - 1] (up to 1e-3 px of rounding), where
    # bilinear sampling interpolates; the outer half pixel would only repeat the edge pixel.
    limit = grid.new_tensor([1 - (1 - 2e-3) / W, 1 - (1 - 2e-3) / H])
    inside = (grid.abs() <= limit).all(-1)
    valid = ((depth > 0) & (z > eps) & inside[:, None]).to(image.dtype)
    warped = F.grid_sample(image, grid.to(image.dtype), mode="bilinear", padding_mode="border", align_corners=False)
    return warped * valid, valid, z


def inverse_warp(
    image: Tensor, depth: Tensor, T_src_tgt: Tensor, K: Tensor, *, eps: float = 1e-3
) -> tuple[Tensor, Tensor]:
    """Render the source view at the target pixels: ``p_src ~ K T_src_tgt D_tgt(p) K^-1 p``.

    Args:
        image: ``[B, C, H, W]`` source view.
        depth: ``[B, 1, H, W]`` target view's depth; ``<= 0`` is no depth.
        T_src_tgt: ``[B, 4, 4]`` maps target-camera points to source-camera coordinates.
        K: ``[B, 3, 3]`` intrinsics of both views.
        eps: points with source depth ``<= eps`` are behind the camera (invalid).

    Returns:
        A tuple ``(warped, valid)``: ``warped [B, C, H, W]`` the source bilinearly sampled at the
        target pixels' projections, 0 where invalid; ``valid [B, 1, H, W]`` (image's dtype) 1
        where the target depth is positive and its projection lands in front of the source
        camera and inside its image (``0 <= u <= W - 1``, ``0 <= v <= H - 1``).
    """
    warped, valid, _ = inverse_warp_with_depth(image, depth, T_src_tgt, K, eps=eps)
    return warped, valid


def transform_depth(depth: Tensor, T_dst_src: Tensor, K: Tensor) -> Tensor:
    """Scale-consistent depth transform: each pixel's 3D point's depth seen from another camera.

    The paper's ``D^sc_{2->1}`` (SC-SfMLearner's "computed depth"): values on the src pixel grid.

    Args:
        depth: ``[B, 1, H, W]`` depth in camera src.
        T_dst_src: ``[B, 4, 4]`` maps camera-src points to camera-dst.
        K: ``[B, 3, 3]`` intrinsics.

    Returns:
        ``[B, 1, H, W]`` the Z coordinate in camera dst (meaningless where ``depth <= 0``).
    """
    return reproject(depth, T_dst_src, K, K)[1]


_EMPTY = torch.iinfo(torch.int64).max  # z-buffer slot that no point reached


def _zbuffer(x: Tensor, y: Tensor, z: Tensor, keep: Tensor, ids: Tensor, height: int, width: int) -> Tensor:
    """The nearest point of each pixel (no gradient; ``x`` and ``y`` are overwritten).

    Args:
        x: ``[B, N]`` target column of each point (integer-valued floats, any range).
        y: ``[B, N]`` target row.
        z: ``[B, N]`` depth in the target camera (positive where ``keep``).
        keep: ``[B, N]`` bool, the points that may splat (in front, with depth).
        ids: ``[N]`` or ``[B, N]`` int64 point ids in ``[0, 2^32)``.
        height: ``H``. width: ``W``.

    Returns:
        ``[B, H, W]`` int64 id of the point with the smallest ``z`` (largest inverse depth),
        ``-1`` in holes. Exact ties (as float32) go to the smaller id.
    """
    B = x.shape[0]
    if (height + 2) * (width + 2) >= 2**24 and x.dtype != torch.float64:  # float32 integers are exact below 2^24
        x, y = x.double(), y.double()
    # Index into a buffer with a one-pixel ring: clamping sends every point outside the image to
    # the ring, dropped points go to its corner (slot 0), and no bounds test is needed.
    x.add_(1).clamp_(0, width + 1)
    y.add_(1).clamp_(0, height + 1)
    index = torch.add(x, y, alpha=width + 2).masked_fill_(~keep, 0).long()
    # One int64 key per point: float32 bits of z (ordered like the values, since they are
    # positive), then the point id. The smallest key names the winner and its depth at once.
    key = z.float().view(torch.int32).long().bitwise_left_shift_(32).bitwise_or_(ids)
    best = key.new_full((B, (height + 2) * (width + 2)), _EMPTY).scatter_reduce_(1, index, key, "amin")
    best = best.view(B, height + 2, width + 2)[:, 1:-1, 1:-1]
    return torch.where(best == _EMPTY, -1, best & 0xFFFFFFFF)


def splat_depth(uv: Tensor, z: Tensor, height: int, width: int, *, eps: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Z-buffer points into a depth map: the nearest point wins each pixel.

    Each point goes to the pixel nearest to it (rounding, pixel-centre convention); points with
    ``z <= eps`` or outside the image are dropped; per pixel the smallest depth (largest inverse
    depth) wins, in one batched ``scatter_reduce`` with no per-image loop. The output is the
    winner's ``z`` gathered from the input, so it keeps its gradient.

    Args:
        uv: ``[B, 2, *]`` pixel coordinates of the points in the output image.
        z: ``[B, 1, *]`` their depth (set it to 0 for points that must not splat).
        height: ``H`` of the output. width: ``W`` of the output.
        eps: smallest depth splatted.

    Returns:
        A tuple ``(depth, valid)``: ``depth [B, 1, H, W]`` splatted depth, 0 in holes;
        ``valid [B, 1, H, W]`` (z's dtype) 1 where some point landed.
    """
    dims = check_shape(uv, "B 2 ...", "uv")
    check_shape(z, "B 1 ...", "z", dims)
    if z.shape[2:] != uv.shape[2:]:
        raise ValueError(f"z: expected shape {[*z.shape[:2], *uv.shape[2:]]} (as uv), got {list(z.shape)}")
    B = uv.shape[0]
    z = z.reshape(B, -1)
    with torch.no_grad():
        x, y = torch.floor(uv.reshape(B, 2, -1) + 0.5).unbind(1)  # nearest pixel (round half up)
        keep = (z > eps) & uv.reshape(B, 2, -1).isfinite().all(1)
        winner = _zbuffer(x, y, z, keep, torch.arange(z.shape[1], device=z.device), height, width).view(B, -1)
    hit = winner >= 0
    depth = torch.where(hit, z.gather(1, winner.clamp(min=0)), 0)
    return depth.view(B, 1, height, width), hit.view(B, 1, height, width).to(z.dtype)


def forward_warp(
    image: Tensor, depth: Tensor, T_tgt_src: Tensor, K: Tensor, upscale: int = 2, *, eps: float = 1e-3
) -> tuple[Tensor, Tensor, Tensor]:
    """Render the source view in the target camera from the *source* depth (the paper's forward
    projection, ``p_tgt ~ K T_tgt_src D_up(p) K_up^-1 p``).

    The source depth is upsampled ``upscale`` times (nearest), its pixels back-projected with the
    matching intrinsics (:func:`scale_intrinsics`, not the paper's mistyped ``K_up``: each
    sub-pixel centre is then exactly where it lies in the source pixel), moved by ``T_tgt_src``,
    projected with ``K`` and z-buffered into a target depth map (as :func:`splat_depth`). The
    source image is then sampled bilinearly at the splatted points (:func:`inverse_warp` with the
    splatted depth and the exact ``T_tgt_src^-1``), as the official code does, rather than the
    paper's nearest-neighbour colour splat: holes stay invalid, the nearest surface wins, and
    gradients reach ``image``, ``depth`` and the pose (a colour splat has none for the pose).

    Speed: the ``upscale^2 H W`` points are projected and z-buffered without autograd; only the
    ``H W`` winners' depths are recomputed with gradient, so the backward pass is image-sized.

    Args:
        image: ``[B, C, H, W]`` source view (masks may ride along as extra channels).
        depth: ``[B, 1, H, W]`` source view's depth; ``<= 0`` (or not finite) is no depth.
        T_tgt_src: ``[B, 4, 4]`` maps source-camera points to target-camera coordinates.
        K: ``[B, 3, 3]`` intrinsics of both views (at ``H x W``).
        upscale: integer pre-upsampling factor ``alpha`` of the depth (1 = none, at most 16).
            Holes on real data: 4.8% at 1, 0.8% at 2, 0.7% at 3.
        eps: points at depth ``<= eps`` in the target camera are behind it and never splat.

    Returns:
        A tuple ``(warped, warped_depth, valid)``: ``warped [B, C, H, W]`` the source image seen
        from the target camera, 0 where invalid; ``warped_depth [B, 1, H, W]`` the target-camera
        depth of the winning surface, 0 where invalid; ``valid [B, 1, H, W]`` (image's dtype)
        1 where a point landed (not a hole) and its re-projection falls inside the source.
    """
    dims = check_shape(image, "B C H W", "image")
    check_shape(depth, "B 1 H W", "depth", dims)
    check_shape(T_tgt_src, "B 4 4", "T_tgt_src", dims)
    check_shape(K, "B 3 3", "K", dims)
    if isinstance(upscale, bool) or not isinstance(upscale, int) or not 1 <= upscale <= 16:
        raise ValueError(f"upscale: expected an integer in [1, 16], got {upscale!r}")
    B, _, H, W = depth.shape
    if H * W >= 2**24:
        raise ValueError(f"image: expected fewer than 2^24 pixels, got {H} x {W}")
    a = upscale
    # Sub-pixel (i, j) of source pixel (v, u) sits at (a v + i, a u + j) on the upsampled grid and
    # has depth D(v, u) (nearest upsampling). With M = K R K_up^-1 and k = K t its projection is
    # p = D(v, u) (C(v, u) + O(i, j)) + k: C = M_a [u, v, 1]^T the rays of the sub-pixels (0, 0)
    # (M_a: M with its first two columns times a) and O(i, j) = j M[:, 0] + i M[:, 1].
    M, k = _reprojection(T_tgt_src, scale_intrinsics(K, a), K, depth.dtype)
    M_a = M * M.new_tensor([a, a, 1])
    sub = torch.arange(a, dtype=M.dtype, device=M.device)
    offsets = M[:, :, 0, None, None] * sub + M[:, :, 1, None, None] * sub[:, None]  # [B, 3, a, a]
    has_depth = (depth > 0) & depth.isfinite()
    with torch.no_grad():
        # Rows x and y plus 0.5 row z: floor(p_x / p_z) is then the nearest pixel (round half up).
        half = M.new_tensor([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
        centre = torch.addcmul((half @ k[..., None]).view(B, 3, 1, 1), _rays(half @ M_a, H, W), depth)
        o = (half @ offsets.view(B, 3, a * a)).view(B, 3, 1, a, 1, a)
        p = centre.view(B, 3, H, 1, W, 1)  # [B, 3, H, a, W, a]
        if a > 1:
            p = torch.addcmul(p, depth.reshape(B, 1, H, 1, W, 1), o)
        z = p[:, 2]
        x = p[:, 0].div_(z).floor_()
        y = p[:, 1].div_(z).floor_()
        keep = z > eps
        keep &= has_depth.view(B, H, 1, W, 1)  # no depth: never splat
        # Point id: source pixel << 8 | sub-pixel, so the winner decodes without divisions.
        pixel = torch.arange(H * W, device=M.device).view(H, 1, W, 1) << 8
        ids = pixel | torch.arange(a * a, device=M.device).view(1, a, 1, a)
        winner = _zbuffer(x.view(B, -1), y.view(B, -1), z.view(B, -1), keep.view(B, -1), ids.view(-1), H, W)
    # The winners' depth, recomputed with gradient (to depth and pose) for H*W points only.
    hit = winner.view(B, -1) >= 0
    w = winner.view(B, -1).clamp(min=0)
    src, offset = w >> 8, w & 0xFF
    ray_z = _rays(M_a[:, 2:], H, W).view(B, -1).gather(1, src) + offsets[:, 2].reshape(B, -1).gather(1, offset)
    z_w = depth.reshape(B, -1).gather(1, src) * ray_z + k[:, 2, None]
    warped_depth = torch.where(hit, z_w, 0).view(B, 1, H, W)
    warped, valid, _ = inverse_warp_with_depth(image, warped_depth, invert_pose(T_tgt_src), K, eps=eps)
    return warped, warped_depth * valid.to(warped_depth.dtype), valid


# ----------------------------------------------------------------------------------------------
# Masks
# ----------------------------------------------------------------------------------------------


def binarize_mask(mask: Tensor, threshold: float = 0.5) -> Tensor:
    """Round warped masks back to {0, 1} (the paper rounds after each warp).

    Args:
        mask: ``[B, N, H, W]`` fractional masks.
        threshold: values ``>= threshold`` become 1.

    Returns:
        ``[B, N, H, W]`` binary masks in ``mask``'s dtype (no gradient).
    """
    check_shape(mask, "B N H W", "mask")
    return (mask >= threshold).to(mask.dtype)


def inverse_warp_mask(mask: Tensor, depth: Tensor, T_src_tgt: Tensor, K: Tensor) -> Tensor:
    """Inverse-warp source masks to the target view and keep them binary.

    Args:
        mask: ``[B, N, H, W]`` source-view masks in {0, 1}.
        depth: ``[B, 1, H, W]`` target view's depth.
        T_src_tgt: ``[B, 4, 4]`` maps target-camera points to source-camera coordinates.
        K: ``[B, 3, 3]`` intrinsics.

    Returns:
        ``[B, N, H, W]`` binary masks in the target view (0 where the warp is invalid).
    """
    check_shape(mask, "B N H W", "mask")
    return binarize_mask(inverse_warp(mask, depth, T_src_tgt, K)[0])


def forward_warp_mask(mask: Tensor, depth: Tensor, T_tgt_src: Tensor, K: Tensor, upscale: int = 2) -> Tensor:
    """Forward-warp source masks to the target view and keep them binary.

    Args:
        mask: ``[B, N, H, W]`` source-view masks in {0, 1}.
        depth: ``[B, 1, H, W]`` source view's depth.
        T_tgt_src: ``[B, 4, 4]`` maps source-camera points to target-camera coordinates.
        K: ``[B, 3, 3]`` intrinsics.
        upscale: see :func:`forward_warp`.

    Returns:
        ``[B, N, H, W]`` binary masks in the target view (0 in holes and where invalid).
    """
    check_shape(mask, "B N H W", "mask")
    return binarize_mask(forward_warp(mask, depth, T_tgt_src, K, upscale)[0])


# ----------------------------------------------------------------------------------------------
# Image terms used by the losses
# ----------------------------------------------------------------------------------------------


def ssim(x: Tensor, y: Tensor, *, c1: float = 0.01**2, c2: float = 0.03**2) -> Tensor:
    """Structural similarity over 3x3 windows (average pooling, reflection padding), as the peers use.

    Args:
        x: ``[B, C, H, W]`` image (``c1, c2`` are tuned for values in [0, 1]), ``H, W >= 2``.
        y: ``[B, C, H, W]`` image.
        c1: luminance stabiliser. c2: contrast stabiliser.

    Returns:
        ``[B, C, H, W]`` SSIM index in ``[-1, 1]`` (1 for identical images); the photometric
        loss uses ``(1 - ssim) / 2`` or ``1 - ssim``.
    """
    dims = check_shape(x, "B C H W", "x")
    check_shape(y, "B C H W", "y", dims)
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (var_x + var_y + c2)
    return num / den


def edge_aware_smoothness(depth: Tensor, image: Tensor, *, squared: bool = True, normalize: bool = True) -> Tensor:
    """Edge-aware depth smoothness, ``mean (|d_x D| e^{-|d_x I|})^2 + mean (|d_y D| e^{-|d_y I|})^2``.

    The paper's term is squared (``squared=True``); the official code uses L1 (``squared=False``)
    on depth divided by its per-image mean (``normalize=True``, which removes the incentive to
    shrink depth). ``|d I|`` is averaged over channels; forward differences, no wrap-around.

    Args:
        depth: ``[B, 1, H, W]`` depth.
        image: ``[B, C, H, W]`` the matching image.
        squared: square the weighted gradients (paper) instead of L1 (official code).
        normalize: divide depth by its per-image mean first.

    Returns:
        ``[]`` scalar loss.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(image, "B C H W", "image", dims)
    if normalize:
        depth = depth / depth.mean((2, 3), keepdim=True).clamp(min=1e-7)
    loss = depth.new_zeros(())
    for dim in (-1, -2):
        n = depth.shape[dim] - 1
        grad_d = (depth.narrow(dim, 1, n) - depth.narrow(dim, 0, n)).abs()
        grad_i = (image.narrow(dim, 1, n) - image.narrow(dim, 0, n)).abs().mean(1, keepdim=True)
        term = grad_d * torch.exp(-grad_i)
        loss = loss + (term * term if squared else term).mean()
    return loss

"""Inverse and forward warps on analytic, ray-cast scenes with known depth and pose.

The world frame is the source camera. Images carry a "where is this surface point in the
source camera" texture: channels (u_src, v_src, Z_src), i.e. the point's source pixel
coordinates and its source depth. A warp that is right reproduces the ray-cast target image
to within interpolation error (channels 0-1 are then errors in pixels); a half-pixel
convention slip shows up as errors of 0.25-0.5 px, an occlusion error as a wrong Z_src.
"""

from __future__ import annotations

from typing import NamedTuple

import pytest
import torch
import torch.nn.functional as F

from insta_dm import geometry as G

H, W = 36, 48
DT = torch.float64

# Scenes: planes n.X = c and axis-aligned boxes [lo, hi], in source-camera coordinates (metres).
FRONTO = [("plane", (0.0, 0.0, 1.0), 5.0)]
TILTED = [("plane", (0.25, -0.45, 1.0), 5.0)]
BOX_WALL = [("plane", (0.0, 0.0, 1.0), 9.0), ("box", (-0.9, -0.7, 3.5), (0.5, 0.6, 4.5))]


def _K(B: int = 1, dtype=DT) -> torch.Tensor:
    return torch.tensor([[40.0, 0, 23.3], [0, 42.0, 17.6], [0, 0, 1]], dtype=dtype).expand(B, 3, 3).clone()


def _pose(v, dtype=DT) -> torch.Tensor:
    """T_tgt_src from (tx, ty, tz, rx, ry, rz)."""
    return G.pose_vec_to_mat(torch.tensor([v], dtype=dtype))


SIDESTEP = (-0.35, 0.05, 0.1, 0.01, -0.03, 0.02)  # target camera 0.35 m to the right, small rotation
WIDE = (-0.8, 0.0, 0.05, 0.0, -0.04, 0.01)  # 0.8 m to the right: the box slides over much wall
FORWARD = (0.02, -0.01, -0.9, 0.005, 0.01, -0.01)  # target camera 0.9 m closer: magnification


def cast(scene, uv: torch.Tensor, K: torch.Tensor, T_cam_src: torch.Tensor):
    """Ray-cast pixel coordinates of a camera.

    Args:
        scene: list of ("plane", n, c) / ("box", lo, hi).
        uv: [B, 2, *] pixel coordinates. K: [B, 3, 3]. T_cam_src: [B, 4, 4] source -> camera.

    Returns:
        depth [B, 1, *] (0: no hit), points [B, 3, *] in source coordinates, surface id [B, 1, *] (-1: none).
    """
    B = uv.shape[0]
    shape = uv.shape[2:]
    uv = uv.reshape(B, 2, -1)
    R, t = T_cam_src[:, :3, :3], T_cam_src[:, :3, 3:]
    C = -R.transpose(1, 2) @ t  # [B, 3, 1] camera centre
    rays = torch.linalg.inv(K) @ torch.cat([uv, torch.ones_like(uv[:, :1])], 1)  # z = 1: s is depth
    d = R.transpose(1, 2) @ rays
    best = torch.full_like(d[:, :1], float("inf"))
    ident = torch.full_like(best, -1)
    for i, (kind, a, b) in enumerate(scene):
        a = torch.tensor(a, dtype=d.dtype).view(1, 3, 1)
        if kind == "plane":
            s = (b - (a * C).sum(1, keepdim=True)) / (a * d).sum(1, keepdim=True)
        else:
            b = torch.tensor(b, dtype=d.dtype).view(1, 3, 1)
            t1, t2 = (a - C) / d, (b - C) / d
            near = torch.minimum(t1, t2).amax(1, keepdim=True)
            far = torch.maximum(t1, t2).amin(1, keepdim=True)
            s = torch.where(far >= near, near, torch.inf)
        s = torch.where(s > 0, s, torch.inf)
        ident = torch.where(s < best, i, ident)
        best = torch.minimum(best, s)
    hit = torch.isfinite(best)
    depth = torch.where(hit, best, 0)
    X = C + torch.where(hit, best, 0) * d
    return depth.view(B, 1, *shape), X.view(B, 3, *shape), ident.view(B, 1, *shape)


def texture(X: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(u_src, v_src, Z_src) of source-frame points [B, 3, *] -> [B, 3, *]."""
    B = X.shape[0]
    p = K @ X.reshape(B, 3, -1)
    return torch.cat([p[:, :2] / p[:, 2:], p[:, 2:]], 1).view_as(X)


def render(scene, T_cam_src: torch.Tensor, K: torch.Tensor):
    """Image (texture), depth, surface id and points of a camera."""
    uv = G.pixel_grid(H, W, dtype=K.dtype)[:2].expand(K.shape[0], 2, H, W)
    depth, X, ident = cast(scene, uv, K, T_cam_src)
    return texture(X, K), depth, ident, X


def interior(ident: torch.Tensor) -> torch.Tensor:
    """[B, 1, H, W] bool: the pixel and its 8 neighbours see the same surface."""
    pad = F.pad(ident, (1, 1, 1, 1), mode="replicate")
    same = torch.ones_like(ident, dtype=torch.bool)
    for dy in range(3):
        for dx in range(3):
            same &= pad[..., dy : dy + H, dx : dx + W] == ident
    return same & (ident >= 0)


def visible_from(scene, X: torch.Tensor, K: torch.Tensor, T_cam_src: torch.Tensor, margin: float = 1.0) -> torch.Tensor:
    """[B, 1, H, W] bool: points X (source coordinates) that a camera sees, inside its image, with a
    bilinear stencil on one surface (away from that camera's depth edges)."""
    uvz = texture(G.transform_points(T_cam_src, X), K)
    uv = uvz[:, :2]
    depth_cam, _, _ = cast(scene, uv, K, T_cam_src)
    seen = (depth_cam - uvz[:, 2:]).abs() < 1e-6 * uvz[:, 2:]
    inside = (
        (uv[:, :1] >= margin) & (uv[:, :1] <= W - 1 - margin) & (uv[:, 1:] >= margin) & (uv[:, 1:] <= H - 1 - margin)
    )
    ok_cam = interior(render(scene, T_cam_src, K)[2])
    stencil = torch.ones_like(seen)
    for fx in (torch.floor, torch.ceil):
        for fy in (torch.floor, torch.ceil):
            col = fx(uv[:, 0]).clamp(0, W - 1).long()
            row = fy(uv[:, 1]).clamp(0, H - 1).long()
            stencil &= ok_cam[:, 0].flatten(1).gather(1, (row * W + col).flatten(1)).view_as(seen)
    return seen & inside & stencil


def visible_in_source(scene, X: torch.Tensor, K: torch.Tensor, margin: float = 1.0) -> torch.Tensor:
    return visible_from(scene, X, K, torch.eye(4, dtype=X.dtype).expand(X.shape[0], 4, 4), margin)


class Case(NamedTuple):
    K: torch.Tensor  # [1, 3, 3]
    T_tgt_src: torch.Tensor  # [1, 4, 4]
    src: torch.Tensor  # [1, 3, H, W] source image (texture)
    depth_src: torch.Tensor  # [1, 1, H, W]
    tgt: torch.Tensor  # [1, 3, H, W] ray-cast target image
    depth_tgt: torch.Tensor  # [1, 1, H, W]
    ident_tgt: torch.Tensor  # [1, 1, H, W] surface seen by each target pixel
    check: torch.Tensor  # [1, 1, H, W] bool: target pixels a warp can reproduce (see interior, visible_in_source)


def _scene_case(scene, pose) -> Case:
    K = _K()
    T_tgt_src = _pose(pose)
    src, depth_src, _, _ = render(scene, torch.eye(4, dtype=DT)[None], K)
    tgt, depth_tgt, ident_tgt, X_tgt = render(scene, T_tgt_src, K)
    check = interior(ident_tgt) & visible_in_source(scene, X_tgt, K)
    return Case(K, T_tgt_src, src, depth_src, tgt, depth_tgt, ident_tgt, check)


def _max_err(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per channel max |a - b| over mask: [C]."""
    m = mask.expand_as(a)
    return torch.stack([(a[:, c] - b[:, c]).abs()[m[:, c]].max() for c in range(a.shape[1])])


# ---------------------------------------------------------------------------------------------
# Conventions: identity and integer shifts are exact
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identity_warps_return_the_input(dtype):
    g = torch.Generator().manual_seed(0)
    image = torch.rand(2, 3, H, W, generator=g, dtype=dtype)
    depth = 1 + 9 * torch.rand(2, 1, H, W, generator=g, dtype=dtype)
    K, T = _K(2, dtype), torch.eye(4, dtype=dtype).expand(2, 4, 4)
    tol = dict(atol=1e-5 if dtype == torch.float32 else 1e-12, rtol=0)
    warped, valid = G.inverse_warp(image, depth, T, K)
    torch.testing.assert_close(warped, image, **tol)
    assert valid.all()
    for upscale in (1, 2, 3):
        # With the pixel-centre intrinsics rule every sub-pixel splats back into its own pixel,
        # so the z-buffer returns the depth exactly (naive K scaling moves some by one pixel).
        warped, warped_depth, valid = G.forward_warp(image, depth, T, K, upscale)
        torch.testing.assert_close(warped, image, **tol)
        torch.testing.assert_close(warped_depth, depth, **tol)
        assert valid.all()


@pytest.mark.parametrize("shift", [1, 3])
def test_integer_shift_moves_content_exactly(shift):
    # Fronto-parallel plane at 5 m, f = 40: a 0.125 m translation per pixel of shift.
    image = torch.rand(1, 3, H, W, dtype=DT)
    depth = torch.full((1, 1, H, W), 5.0, dtype=DT)
    K = _K()
    T_src_tgt = torch.eye(4, dtype=DT)[None].clone()
    T_src_tgt[0, 0, 3] = shift * 5.0 / 40.0  # source sees target pixel u at u + shift
    warped, valid = G.inverse_warp(image, depth, T_src_tgt, K)
    torch.testing.assert_close(warped[..., : W - shift], image[..., shift:], atol=1e-9, rtol=0)
    assert valid[..., : W - shift].all() and not valid[..., W - shift :].any()
    # Forward: source pixel u + shift lands on target pixel u, the same picture.
    warped, warped_depth, valid = G.forward_warp(image, depth, G.invert_pose(T_src_tgt), K)
    torch.testing.assert_close(warped[..., : W - shift], image[..., shift:], atol=1e-9, rtol=0)
    assert valid[..., : W - shift].all() and not valid[..., W - shift :].any()
    assert (warped_depth[valid.bool()] == 5).all()


# ---------------------------------------------------------------------------------------------
# Analytic scenes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "scene, pose", [(FRONTO, SIDESTEP), (TILTED, SIDESTEP), (TILTED, FORWARD), (BOX_WALL, SIDESTEP)]
)
def test_inverse_warp_reproduces_rendered_target(scene, pose, dtype):
    c = _scene_case(scene, pose)
    src, depth_tgt, T_src_tgt, K = (x.to(dtype) for x in (c.src, c.depth_tgt, G.invert_pose(c.T_tgt_src), c.K))
    warped, valid = G.inverse_warp(src, depth_tgt, T_src_tgt, K)
    assert c.check.sum() > 0.3 * H * W
    assert valid.bool()[c.check].all()
    err = _max_err(warped.double(), c.tgt, c.check)
    # (u, v): bilinear sampling of an affine function is exact; Z_src is smooth on each surface.
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    assert err[0] < tol and err[1] < tol, err
    assert err[2] < 2e-3, err


@pytest.mark.parametrize(
    "scene, pose, tol_px",
    [(FRONTO, SIDESTEP, 0.01), (TILTED, SIDESTEP, 0.08), (TILTED, FORWARD, 0.08), (BOX_WALL, SIDESTEP, 0.01)],
)
@pytest.mark.parametrize("upscale", [1, 2])
def test_forward_warp_reproduces_rendered_target(scene, pose, tol_px, upscale):
    # Error sources: the splatted depth is that of a point up to half a pixel away (exact on a
    # fronto-parallel plane, ~1% on the tilted one), then bilinear sampling.
    c = _scene_case(scene, pose)
    warped, warped_depth, valid = G.forward_warp(c.src, c.depth_src, c.T_tgt_src, c.K, upscale)
    ok = c.check & valid.bool()
    assert ok.sum() > 0.3 * H * W
    err = _max_err(warped, c.tgt, ok)
    assert err[0] < tol_px and err[1] < tol_px, err
    assert err[2] < 0.01, err
    rel = ((warped_depth - c.depth_tgt).abs() / c.depth_tgt)[ok]
    assert rel.max() < 0.02, rel.max()
    # Nowhere valid on the wrong surface (e.g. a box point splatted through a hole onto wall).
    far_off = (warped_depth - c.depth_tgt).abs() > 0.05 * c.depth_tgt
    assert not (valid.bool() & interior(c.ident_tgt) & far_off).any()


def test_forward_warp_z_buffer_keeps_the_occluder():
    # The camera steps sideways: the near box slides over wall points that the source sees.
    c = _scene_case(BOX_WALL, WIDE)
    box = interior(c.ident_tgt) & (c.ident_tgt == 1)
    # Where the ray through a target box pixel continues, it hits the wall at a point the source sees.
    uv = G.pixel_grid(H, W, dtype=DT)[:2][None]
    _, X_wall, _ = cast(BOX_WALL[:1], uv, c.K, c.T_tgt_src)
    contested = box & visible_in_source(BOX_WALL, X_wall, c.K, margin=0)
    assert contested.sum() >= 30, contested.sum()
    for upscale in (1, 2, 3):
        _, warped_depth, valid = G.forward_warp(c.src, c.depth_src, c.T_tgt_src, c.K, upscale)
        won = valid.bool() & contested
        assert won.sum() >= 0.9 * contested.sum()
        torch.testing.assert_close(warped_depth[won], c.depth_tgt[won], rtol=0.01, atol=0)  # ~4 m, not 9 m


def test_hole_fraction_falls_with_upscale():
    def holes(scene, pose):
        c = _scene_case(scene, pose)
        out = []
        for upscale in (1, 2, 3):
            _, _, valid = G.forward_warp(c.src, c.depth_src, c.T_tgt_src, c.K, upscale)
            out.append(1 - valid[c.check].mean().item())
        return out

    # ~1.25x magnification: many holes at 1, none once the sub-pixel spacing is below a pixel.
    h = holes(BOX_WALL, FORWARD)
    assert h[0] > 0.2 and h[1] < 0.01 and h[2] <= h[1], h
    # ~2.2x (5 m -> 2.3 m): holes at 1 and 2, none at 3.
    h = holes(FRONTO, (0.01, 0.0, -2.7, 0.0, 0.01, 0.0))
    assert h[0] > h[1] > h[2] and h[1] > 0.05 and h[2] < 0.01, h


@pytest.mark.parametrize("scene, pose", [(TILTED, SIDESTEP), (TILTED, FORWARD), (BOX_WALL, SIDESTEP)])
def test_forward_then_inverse_returns_the_input(scene, pose):
    c = _scene_case(scene, pose)
    K, T_tgt_src, src, depth_src = c.K, c.T_tgt_src, c.src, c.depth_src
    warped, _, valid_fw = G.forward_warp(src, depth_src, T_tgt_src, K, 2)
    back, valid_back = G.inverse_warp(warped, depth_src, T_tgt_src, K)
    # Where the whole bilinear stencil in the forward-warped image is valid.
    stencil, _ = G.inverse_warp(valid_fw, depth_src, T_tgt_src, K)
    # And where the source point is seen by the target camera, away from its depth edges.
    _, _, ident_src, X_src = render(scene, torch.eye(4, dtype=DT)[None], K)
    seen = interior(ident_src) & visible_from(scene, X_src, K, T_tgt_src)
    ok = valid_back.bool() & (stencil > 1 - 1e-9) & seen
    assert ok.sum() > 0.3 * H * W
    err = _max_err(back, src, ok)
    assert err[0] < 0.06 and err[1] < 0.06, err


@pytest.mark.parametrize("scene", [TILTED, BOX_WALL])
def test_static_scene_forward_and_inverse_agree(scene):
    c = _scene_case(scene, SIDESTEP)
    fw, _, valid_fw = G.forward_warp(c.src, c.depth_src, c.T_tgt_src, c.K)
    iw, valid_iw = G.inverse_warp(c.src, c.depth_tgt, G.invert_pose(c.T_tgt_src), c.K)
    ok = c.check & valid_fw.bool() & valid_iw.bool()
    assert ok.sum() > 0.3 * H * W
    err = _max_err(fw, iw, ok)
    assert err[0] < 0.05 and err[1] < 0.05 and err[2] < 0.05, err


# ---------------------------------------------------------------------------------------------
# Validity rules
# ---------------------------------------------------------------------------------------------


def test_no_depth_and_behind_camera_are_invalid():
    image = torch.rand(1, 3, H, W, dtype=DT)
    depth = torch.full((1, 1, H, W), 5.0, dtype=DT)
    depth[..., 10:20, 10:20] = 0
    depth[..., 0:5, 0:5] = -1
    depth[..., 30:32, 40:44] = float("inf")
    K, T = _K(), torch.eye(4, dtype=DT)[None]
    _, valid = G.inverse_warp(image, depth, T, K)
    assert valid.sum() == H * W - 100 - 25 - 8
    warped, warped_depth, valid = G.forward_warp(image, depth, T, K)
    assert valid.sum() == H * W - 100 - 25 - 8
    assert not valid[..., 10:20, 10:20].any() and (warped_depth[..., 10:20, 10:20] == 0).all()
    assert (warped_depth[valid.bool()] == 5).all()
    # Moving 1 m back, a no-depth pixel's "point" (the camera centre) would sit at Z = 1 in the
    # target, in front of everything, at the principal point: it must never splat.
    T_away = T.clone()
    T_away[0, 2, 3] = 1.0
    _, warped_depth, valid = G.forward_warp(image, depth, T_away, K)
    assert valid[..., 14:30, 21:38].all()  # around the principal point: no pixel lost to a no-depth point
    torch.testing.assert_close(warped_depth[valid.bool()], torch.full_like(warped_depth[valid.bool()], 6.0))
    T_back = T.clone()
    T_back[0, 2, 3] = -6.0  # everything ends up behind the camera
    _, valid = G.inverse_warp(image, depth, T_back, K)
    assert not valid.any()
    _, warped_depth, valid = G.forward_warp(image, depth, T_back, K)
    assert not valid.any() and (warped_depth == 0).all()


def test_splat_rounds_to_nearest_pixel_and_drops_outside():
    # 1 x 4 image; points at u = -0.6 (outside), -0.3 (pixel 0), 0.7 (pixel 1), 2.49 (pixel 2), 3.6 (outside).
    u = torch.tensor([-0.6, -0.3, 0.7, 2.49, 3.6], dtype=DT)
    uv = torch.stack([u, torch.zeros_like(u)])[None]
    z = torch.tensor([[[1.0, 2.0, 3.0, 4.0, 5.0]]], dtype=DT)
    depth, valid = G.splat_depth(uv, z, 1, 4)
    assert depth.flatten().tolist() == [2.0, 3.0, 4.0, 0.0]
    assert valid.flatten().tolist() == [1.0, 1.0, 1.0, 0.0]


def test_splat_drops_non_finite_points():
    uv = torch.tensor([[[float("nan"), 1.0, float("inf")], [0.0, 0.0, 0.0]]], dtype=DT)
    depth, valid = G.splat_depth(uv, torch.tensor([[[1.0, 2.0, 3.0]]], dtype=DT), 1, 3)
    assert depth.flatten().tolist() == [0.0, 2.0, 0.0]


def test_splat_keeps_nearest_whatever_the_order():
    uv = torch.tensor([[[1.1, 0.9, 1.2, 3.0], [0.0, 0.2, -0.1, 0.0]]], dtype=DT)
    z = torch.tensor([[[4.0, 2.5, 7.0, -1.0]]], dtype=DT)  # z <= 0 never splats
    for perm in ([0, 1, 2, 3], [2, 1, 0, 3], [3, 2, 0, 1]):
        depth, valid = G.splat_depth(uv[..., perm], z[..., perm], 1, 4)
        assert depth.flatten().tolist() == [0.0, 2.5, 0.0, 0.0]


@pytest.mark.parametrize("upscale", [1, 2, 3])
def test_forward_warp_matches_the_plain_composition(upscale):
    # The fused fast path equals: nearest-upsample the depth, reproject with scaled K, splat_depth,
    # inverse-warp the image with the splatted depth and the inverse pose.
    g = torch.Generator().manual_seed(5)
    image = torch.rand(2, 3, H, W, generator=g, dtype=DT)
    depth = 2 + 6 * torch.rand(2, 1, H, W, generator=g, dtype=DT)
    depth[0, 0, 3:9, 4:12] = 0  # no depth
    K = _K(2)
    T_tgt_src = torch.cat([_pose(SIDESTEP), _pose(FORWARD)])
    warped, warped_depth, valid = G.forward_warp(image, depth, T_tgt_src, K, upscale)
    up = depth.repeat_interleave(upscale, -1).repeat_interleave(upscale, -2)
    uv, z = G.reproject(up, T_tgt_src, G.scale_intrinsics(K, upscale), K)
    ref_depth, _ = G.splat_depth(uv, torch.where(up > 0, z, 0), H, W)
    ref_warped, ref_valid = G.inverse_warp(image, ref_depth, G.invert_pose(T_tgt_src), K)
    assert torch.equal(valid, ref_valid)
    assert valid.mean() > 0.5
    torch.testing.assert_close(warped_depth, ref_depth * ref_valid, atol=1e-12, rtol=0)
    torch.testing.assert_close(warped, ref_warped, atol=1e-12, rtol=0)


def test_batch_elements_do_not_mix():
    c = _scene_case(BOX_WALL, SIDESTEP)
    T2 = torch.cat([c.T_tgt_src, _pose(FORWARD)])
    src2, depth2, K2 = (
        torch.cat([c.src, c.src.flip(-1)]),
        torch.cat([c.depth_src, c.depth_src.flip(-1)]),
        c.K.expand(2, 3, 3),
    )
    batched = G.forward_warp(src2, depth2, T2, K2, 2)
    for b in range(2):
        single = G.forward_warp(src2[b : b + 1], depth2[b : b + 1], T2[b : b + 1], K2[b : b + 1], 2)
        for x, y in zip(batched, single):
            torch.testing.assert_close(x[b : b + 1], y)


# ---------------------------------------------------------------------------------------------
# Gradients
# ---------------------------------------------------------------------------------------------


def _random_case(seed: int, h: int = 5, w: int = 6):
    """Small random double inputs: non-integer projections, no z-buffer ties."""
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(1, 2, h, w, generator=g, dtype=DT, requires_grad=True)
    depth = (2 + torch.rand(1, 1, h, w, generator=g, dtype=DT)).requires_grad_(True)
    pose = torch.tensor([[0.13, -0.07, 0.11, 0.04, -0.06, 0.03]], dtype=DT)
    pose = (pose + 0.01 * torch.rand(1, 6, generator=g, dtype=DT)).requires_grad_(True)
    K = torch.tensor([[[5.3, 0, 2.6], [0, 5.1, 2.2], [0, 0, 1]]], dtype=DT)
    return image, depth, pose, K


@pytest.mark.parametrize("seed", [0, 1])
def test_inverse_warp_gradcheck(seed):
    image, depth, pose, K = _random_case(seed)

    def f(image, depth, pose):
        return G.inverse_warp(image, depth, G.pose_vec_to_mat(pose), K)[0]

    assert G.inverse_warp(image, depth, G.pose_vec_to_mat(pose), K)[1].mean() > 0.5
    assert torch.autograd.gradcheck(f, (image, depth, pose))


def test_inverse_warp_at_is_the_whole_image_warp_at_those_pixels():
    """Values, validity, computed depth and gradients of a warp at a subset of pixels, rows with their own
    pose and image, against the whole-image warp."""
    g = torch.Generator().manual_seed(5)
    B, C, h, w, R = 3, 4, 9, 13, 5
    image = torch.rand(B, C, h, w, generator=g, dtype=DT, requires_grad=True)
    depth = (torch.rand(B, 1, h, w, generator=g, dtype=DT) * 4 + 1).requires_grad_()
    depth.data[1, 0, 2:4] = 0  # no depth
    pose = (torch.randn(R, 6, generator=g, dtype=DT) * 0.15).requires_grad_()
    K = torch.tensor([[10.0, 0, 6.2], [0, 10.5, 3.9], [0, 0, 1]], dtype=DT).repeat(R, 1, 1)
    view = torch.tensor([2, 0, 2, 1, 0])
    rows, pixels = (torch.rand(R, h * w, generator=g) < 0.4).nonzero(as_tuple=True)
    warped, valid, z = G.inverse_warp_at(image, depth, G.pose_vec_to_mat(pose), K, view=view, rows=rows, pixels=pixels)
    full = G.inverse_warp_with_depth(image[view], depth[view], G.pose_vec_to_mat(pose), K)
    at = [full[0].flatten(2)[rows, :, pixels], full[1].flatten(1)[rows, pixels], full[2].flatten(1)[rows, pixels]]
    assert 0.3 < valid.mean() < 0.95  # valid and invalid points
    for a, b in zip((warped, valid, z), at):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    weights = torch.rand(warped.shape, generator=g, dtype=DT), torch.rand(z.shape, generator=g, dtype=DT)
    grads = [
        torch.autograd.grad((x * weights[0]).sum() + (y * weights[1]).sum(), (image, depth, pose))
        for x, y in ((warped, z), (at[0], at[2]))
    ]
    for a, b in zip(*grads):
        assert b.abs().max() > 0
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("seed, upscale", [(0, 1), (1, 2), (2, 2)])
def test_forward_warp_gradcheck(seed, upscale):
    image, depth, pose, K = _random_case(seed)

    def f(image, depth, pose):
        warped, warped_depth, _ = G.forward_warp(image, depth, G.pose_vec_to_mat(pose), K, upscale)
        return warped, warped_depth

    assert G.forward_warp(image, depth, G.pose_vec_to_mat(pose), K, upscale)[2].mean() > 0.5
    assert torch.autograd.gradcheck(f, (image, depth, pose))


def test_forward_warp_image_has_pose_gradient():
    # Sampling the source at the splatted points makes the warped *image* depend on the pose.
    image, depth, pose, K = _random_case(3, 12, 14)
    warped, _, _ = G.forward_warp(image, depth, G.pose_vec_to_mat(pose), K)
    (grad_pose,) = torch.autograd.grad(warped.sum(), pose)
    assert grad_pose.abs().min() > 0


def test_splat_depth_gradcheck():
    g = torch.Generator().manual_seed(4)
    uv = torch.rand(1, 2, 40, generator=g, dtype=DT) * 5 - 0.4
    z = (1 + torch.rand(1, 1, 40, generator=g, dtype=DT)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda z: G.splat_depth(uv, z, 4, 4)[0], (z,))

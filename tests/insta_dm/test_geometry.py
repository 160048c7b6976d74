"""Unit tests of insta_dm.geometry: shape guard, poses, camera, intrinsics, image terms, masks.

The warps on analytic scenes are in test_geometry_warp.py.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from insta_dm import geometry as G
from insta_dm.geometry import poses


def _K(B: int = 2, f: float = 40.0, cx: float = 23.3, cy: float = 17.6, dtype=torch.float64) -> torch.Tensor:
    K = torch.tensor([[f, 0.0, cx], [0.0, 1.1 * f, cy], [0.0, 0.0, 1.0]], dtype=dtype)
    return K.expand(B, 3, 3).clone()


def _random_pose(B: int, scale: float = 0.3, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, 6, generator=g, dtype=dtype) - 0.5) * 2 * scale


def _Rx(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)


def _Ry(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)


def _Rz(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)


# ---------------------------------------------------------------------------------------------
# Shape guard
# ---------------------------------------------------------------------------------------------


class TestCheckShape:
    def test_binds_and_returns_dims(self):
        dims = G.check_shape(torch.zeros(2, 3, 4, 5), "B C H W", "image")
        assert dims == {"B": 2, "C": 3, "H": 4, "W": 5}
        dims = G.check_shape(torch.zeros(2, 1, 4, 5), "B 1 H W", "depth", dims)
        assert dims["H"] == 4

    def test_message_names_argument_expectation_and_value(self):
        dims = {"B": 2, "H": 4, "W": 5}
        with pytest.raises(ValueError) as err:
            G.check_shape(torch.zeros(2, 1, 4, 6), "B 1 H W", "depth", dims)
        assert str(err.value) == "depth: expected shape [B, 1, H, W] with B=2, H=4, W=5, got [2, 1, 4, 6]"

    @pytest.mark.parametrize(
        "shape, spec",
        [((2, 1, 4), "B 1 H W"), ((2, 2, 4, 5), "B 1 H W"), ((3, 3), "B 3 3"), ((2, 4), "... 3"), ((), "B ...")],
    )
    def test_rejects(self, shape, spec):
        with pytest.raises(ValueError, match="x: expected shape"):
            G.check_shape(torch.zeros(shape), spec, "x")

    @pytest.mark.parametrize("shape", [(3,), (7, 3), (2, 5, 3)])
    def test_ellipsis(self, shape):
        G.check_shape(torch.zeros(shape), "... 3", "x")
        G.check_shape(torch.zeros(2, 3, *shape), "B 3 ...", "x")

    def test_not_a_tensor(self):
        with pytest.raises(TypeError, match="depth: expected a torch.Tensor, got ndarray"):
            import numpy as np

            G.check_shape(np.zeros((1, 1, 2, 2)), "B 1 H W", "depth")


def _bad_calls():
    img, d, T, K = (
        torch.rand(2, 3, 6, 7),
        torch.rand(2, 1, 6, 7) + 1,
        torch.eye(4).expand(2, 4, 4),
        _K(dtype=torch.float32),
    )
    uv, z = torch.rand(2, 2, 5), torch.rand(2, 1, 5)
    return [
        ("inverse_warp", lambda: G.inverse_warp(img, d[:, :, :5], T, K), "depth: expected shape [B, 1, H, W]"),
        ("inverse_warp", lambda: G.inverse_warp(img, d, T[:, :3], K), "T_src_tgt: expected shape [B, 4, 4]"),
        ("inverse_warp", lambda: G.inverse_warp(img, d, T, K[0]), "K: expected shape [B, 3, 3]"),
        ("inverse_warp", lambda: G.inverse_warp(img[0], d, T, K), "image: expected shape [B, C, H, W]"),
        (
            "inverse_warp_at",
            lambda: G.inverse_warp_at(img, d, T, K[:1], view=T[:, 0, 0].long(), rows=T[:, 0, 0].long(), pixels=z),
            "K: expected shape [R, 3, 3] with R=2",
        ),
        ("forward_warp", lambda: G.forward_warp(img, d[:1], T, K), "depth: expected shape [B, 1, H, W] with B=2"),
        ("forward_warp", lambda: G.forward_warp(img, d, T[:1], K), "T_tgt_src: expected shape [B, 4, 4] with B=2"),
        ("forward_warp", lambda: G.forward_warp(img, d, T, K, 1.5), "upscale: expected an integer in [1, 16], got 1.5"),
        ("forward_warp", lambda: G.forward_warp(img, d, T, K, 0), "upscale: expected an integer in [1, 16], got 0"),
        ("splat_depth", lambda: G.splat_depth(uv, z[:, :, :4], 4, 4), "z: expected shape"),
        ("splat_depth", lambda: G.splat_depth(uv[:, :1], z, 4, 4), "uv: expected shape [B, 2, ...]"),
        ("backproject", lambda: G.backproject(d[:, 0], K), "depth: expected shape [B, 1, H, W]"),
        ("project", lambda: G.project(torch.rand(2, 4, 3, 3), K), "points: expected shape [B, 3, H, W]"),
        ("reproject", lambda: G.reproject(d, T, K, K[:1]), "K_dst: expected shape [B, 3, 3] with B=2"),
        ("pose_vec_to_mat", lambda: G.pose_vec_to_mat(torch.zeros(2, 7)), "pose: expected shape [B, 6]"),
        ("pose_vec_to_mat", lambda: G.pose_vec_to_mat(torch.zeros(2, 6), "quat"), "rotation: expected one of"),
        ("mat_to_pose_vec", lambda: G.mat_to_pose_vec(torch.zeros(2, 3, 4)), "T: expected shape [B, 4, 4]"),
        ("invert_pose", lambda: G.invert_pose(torch.zeros(3, 4)), "T_b_a: expected shape [..., 4, 4]"),
        ("euler_to_rotation", lambda: G.euler_to_rotation(torch.zeros(2, 4)), "angles: expected shape [..., 3]"),
        ("transform_points", lambda: G.transform_points(T, torch.rand(2, 4, 5)), "points: expected shape [B, 3, ...]"),
        ("scale_intrinsics", lambda: G.scale_intrinsics(K[:, :2], 2.0), "K: expected shape [B, 3, 3]"),
        ("inverse_warp_mask", lambda: G.inverse_warp_mask(img[0], d, T, K), "mask: expected shape [B, N, H, W]"),
    ]


@pytest.mark.parametrize("name, call, message", _bad_calls(), ids=[c[0] + str(i) for i, c in enumerate(_bad_calls())])
def test_public_functions_reject_bad_shapes(name, call, message):
    with pytest.raises(ValueError) as err:
        call()
    assert message in str(err.value), str(err.value)
    assert "got" in str(err.value)


# ---------------------------------------------------------------------------------------------
# Rotations and poses
# ---------------------------------------------------------------------------------------------


class TestRotations:
    def test_euler_is_rx_ry_rz(self):
        for rx, ry, rz in [(0.3, -0.2, 0.7), (-1.2, 0.9, -2.5), (0.0, 0.0, 0.0)]:
            R = G.euler_to_rotation(torch.tensor([rx, ry, rz], dtype=torch.float64))
            torch.testing.assert_close(R, _Rx(rx) @ _Ry(ry) @ _Rz(rz))

    def test_euler_direction(self):
        # +90 degrees about z turns the x axis into the y axis.
        R = G.euler_to_rotation(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
        torch.testing.assert_close(
            R @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 1, 0], dtype=torch.float64)
        )

    def test_euler_round_trip(self):
        g = torch.Generator().manual_seed(1)
        a = (torch.rand(200, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor(
            [2 * 3.1, 3.1, 2 * 3.1], dtype=torch.float64
        )
        torch.testing.assert_close(G.rotation_to_euler(G.euler_to_rotation(a)), a, atol=1e-10, rtol=0)

    @pytest.mark.parametrize("ry", [math.pi / 2, -math.pi / 2])
    def test_euler_gimbal_lock(self, ry):
        R = G.euler_to_rotation(torch.tensor([0.4, ry, -0.3], dtype=torch.float64))
        angles = G.rotation_to_euler(R)
        assert angles[2] == 0
        torch.testing.assert_close(G.euler_to_rotation(angles), R, atol=1e-7, rtol=0)

    def test_axis_angle_matches_matrix_exponential(self):
        w = torch.tensor([[0.3, -0.2, 0.5], [1e-9, 0.0, -2e-9], [0.0, 0.0, 0.0], [2.0, 1.0, -1.5]], dtype=torch.float64)
        expected = torch.linalg.matrix_exp(poses._skew(w))
        torch.testing.assert_close(G.axis_angle_to_rotation(w), expected, atol=1e-12, rtol=0)

    def test_axis_angle_round_trip(self):
        g = torch.Generator().manual_seed(2)
        axis = F.normalize(torch.randn(50, 3, generator=g, dtype=torch.float64), dim=-1)
        angle = torch.cat(
            [
                torch.rand(47, generator=g, dtype=torch.float64) * 3.1,
                torch.tensor([0.0, 1e-9, 1e-5], dtype=torch.float64),
            ]
        )
        w = axis * angle[:, None]
        torch.testing.assert_close(G.rotation_to_axis_angle(G.axis_angle_to_rotation(w)), w, atol=1e-9, rtol=0)

    def test_axis_angle_near_pi(self):
        # The axis of a half turn is only defined up to sign: compare the rotations.
        w = F.normalize(torch.tensor([[1.0, -2.0, 0.5], [0.0, 0.0, 1.0]], dtype=torch.float64), dim=-1) * (
            math.pi - 1e-7
        )
        R = G.axis_angle_to_rotation(w)
        w2 = G.rotation_to_axis_angle(R)
        torch.testing.assert_close(w2.norm(dim=-1), w.norm(dim=-1), atol=1e-6, rtol=0)
        torch.testing.assert_close(G.axis_angle_to_rotation(w2), R, atol=1e-9, rtol=0)

    def test_rotations_are_orthonormal(self):
        a = _random_pose(10, scale=2.0)[:, 3:]
        for R in (G.euler_to_rotation(a), G.axis_angle_to_rotation(a)):
            torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(10, 3, 3))
            torch.testing.assert_close(torch.linalg.det(R), torch.ones(10, dtype=torch.float64))


class TestPoses:
    @pytest.mark.parametrize("rotation", ["euler", "axis_angle"])
    def test_vec_mat_round_trip(self, rotation):
        v = _random_pose(8, scale=1.0)
        T = G.pose_vec_to_mat(v, rotation)
        assert T.shape == (8, 4, 4)
        torch.testing.assert_close(T[:, 3], torch.tensor([0.0, 0, 0, 1], dtype=torch.float64).expand(8, 4))
        torch.testing.assert_close(T[:, :3, 3], v[:, :3])
        torch.testing.assert_close(G.mat_to_pose_vec(T, rotation), v, atol=1e-10, rtol=0)

    def test_points_move_as_x_b_equals_R_x_a_plus_t(self):
        v = torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, math.pi / 2]], dtype=torch.float64)
        T_b_a = G.pose_vec_to_mat(v)
        X_a = torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
        torch.testing.assert_close(
            G.transform_points(T_b_a, X_a)[0, :, 0], torch.tensor([1.0, 3.0, 3.0], dtype=torch.float64)
        )

    def test_invert_is_exact(self):
        T = G.pose_vec_to_mat(_random_pose(6, scale=1.0))
        T_inv = G.invert_pose(T)
        eye = torch.eye(4, dtype=torch.float64).expand(6, 4, 4)
        torch.testing.assert_close(T @ T_inv, eye, atol=1e-14, rtol=0)
        torch.testing.assert_close(T_inv @ T, eye, atol=1e-14, rtol=0)
        torch.testing.assert_close(T_inv, torch.linalg.inv(T))
        # float32 too: the inverse is built from R^T, no Euler round trip.
        T32 = T.float()
        torch.testing.assert_close(G.invert_pose(T32) @ T32, eye.float(), atol=1e-6, rtol=0)

    def test_compose(self):
        T_b_a = G.pose_vec_to_mat(_random_pose(3, seed=1))
        T_c_b = G.pose_vec_to_mat(_random_pose(3, seed=2))
        X_a = torch.randn(3, 3, 5, 4, dtype=torch.float64)
        T_c_a = G.compose_poses(T_c_b, T_b_a)
        torch.testing.assert_close(
            G.transform_points(T_c_a, X_a), G.transform_points(T_c_b, G.transform_points(T_b_a, X_a))
        )
        torch.testing.assert_close(
            G.compose_poses(T_b_a, G.invert_pose(T_b_a)), torch.eye(4, dtype=torch.float64).expand(3, 4, 4)
        )

    @pytest.mark.parametrize("rotation", ["euler", "axis_angle"])
    def test_pose_vec_to_mat_gradcheck(self, rotation):
        v = _random_pose(2).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda p: G.pose_vec_to_mat(p, rotation), (v,))

    def test_axis_angle_gradcheck_at_zero(self):
        w = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(G.axis_angle_to_rotation, (w,))


# ---------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------


class TestCamera:
    def test_pixel_grid(self):
        grid = G.pixel_grid(2, 3)
        assert grid.shape == (3, 2, 3)
        assert grid[0].tolist() == [[0, 1, 2], [0, 1, 2]]
        assert grid[1].tolist() == [[0, 0, 0], [1, 1, 1]]
        assert (grid[2] == 1).all()

    def test_backproject_project_round_trip(self):
        K = _K()
        depth = 1 + torch.rand(2, 1, 5, 6, dtype=torch.float64)
        X = G.backproject(depth, K)
        torch.testing.assert_close(X[:, 2:], depth)
        uv = G.project(X, K)
        torch.testing.assert_close(uv, G.pixel_grid(5, 6, dtype=torch.float64)[:2].expand(2, 2, 5, 6))

    def test_principal_point(self):
        K = _K(B=1)
        uv = G.project(torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64).view(1, 3, 1, 1), K)
        torch.testing.assert_close(uv.flatten(), K[0, :2, 2])

    def test_reproject_matches_the_three_steps(self):
        K_src, K_dst = _K(), G.scale_intrinsics(_K(), 0.7, 0.6)
        T = G.pose_vec_to_mat(_random_pose(2))
        depth = 2 + torch.rand(2, 1, 5, 6, dtype=torch.float64)
        uv, z = G.reproject(depth, T, K_src, K_dst)
        X = G.transform_points(T, G.backproject(depth, K_src))
        torch.testing.assert_close(uv, G.project(X, K_dst))
        torch.testing.assert_close(z, X[:, 2:])
        torch.testing.assert_close(G.transform_depth(depth, T, K_src), X[:, 2:])

    def test_scale_intrinsics_matches_resize_convention(self):
        # A point projecting to pixel u of an image projects to s (u + 0.5) - 0.5 after a resize by
        # s, which is where torch's bilinear resize (align_corners=False) puts that content.
        H, W, s = 6, 8, 2
        K = _K(B=1, f=5.0, cx=3.7, cy=2.2)
        ramp = G.pixel_grid(H, W, dtype=torch.float64)[:2][None]  # image whose values are (u, v)
        big = F.interpolate(ramp, scale_factor=s, mode="bilinear", align_corners=False)
        K2 = G.scale_intrinsics(K, s)
        X = torch.tensor([0.3, -0.2, 2.0], dtype=torch.float64).view(1, 3, 1, 1)
        uv, uv2 = G.project(X, K), G.project(X, K2)
        torch.testing.assert_close(uv2, s * (uv + 0.5) - 0.5)
        sampled = F.grid_sample(big, G.pixel_to_grid(uv2, H * s, W * s), align_corners=False)
        torch.testing.assert_close(sampled, uv)
        torch.testing.assert_close(G.scale_intrinsics(K2, 1 / s), K)

    def test_scale_intrinsics_anisotropic(self):
        K = G.scale_intrinsics(_K(B=1, f=10.0, cx=4.0, cy=3.0), 0.5, 2.0)
        torch.testing.assert_close(K[0], torch.tensor([[5.0, 0, 1.75], [0, 22.0, 6.5], [0, 0, 1]], dtype=torch.float64))

    def test_crop_intrinsics(self):
        K = _K(B=1)
        X = torch.tensor([0.3, -0.2, 2.0], dtype=torch.float64).view(1, 3, 1, 1)
        uv = G.project(X, G.crop_intrinsics(K, 5, 3))
        torch.testing.assert_close(uv, G.project(X, K) - torch.tensor([5.0, 3.0], dtype=torch.float64).view(1, 2, 1, 1))

    def test_pixel_to_grid_centres(self):
        uv = torch.tensor([[-0.5, 0.0, 3.0, 3.5], [-0.5, 0.0, 1.0, 1.5]]).view(1, 2, 1, 4)
        grid = G.pixel_to_grid(uv, height=2, width=4)
        torch.testing.assert_close(grid[0, 0], torch.tensor([[-1.0, -1.0], [-0.75, -0.5], [0.75, 0.5], [1.0, 1.0]]))
        image = torch.rand(1, 3, 5, 7)
        same = F.grid_sample(image, G.pixel_to_grid(G.pixel_grid(5, 7)[:2][None], 5, 7), align_corners=False)
        torch.testing.assert_close(same, image)


# ---------------------------------------------------------------------------------------------
# Masks
# ---------------------------------------------------------------------------------------------


class TestMasks:
    def _setup(self):
        H, W = 8, 10
        mask = torch.zeros(1, 2, H, W)
        mask[0, 0, 2:5, 3:7] = 1
        mask[0, 1, 5:8, 0:3] = 1
        K = _K(B=1, f=10.0, cx=4.5, cy=3.5, dtype=torch.float32)
        depth = torch.full((1, 1, H, W), 5.0)
        return mask, depth, K

    def test_identity_keeps_mask(self):
        mask, depth, K = self._setup()
        T = torch.eye(4)[None]
        assert torch.equal(G.inverse_warp_mask(mask, depth, T, K), mask)
        assert torch.equal(G.forward_warp_mask(mask, depth, T, K), mask)

    def test_integer_shift_moves_mask_and_stays_binary(self):
        mask, depth, K = self._setup()
        T = torch.eye(4)[None].clone()
        T[0, 0, 3] = 1.0  # X_src = X_tgt + 1 m: at 5 m with f = 10 that is +2 px in the source
        out = G.inverse_warp_mask(mask, depth, T, K)
        assert torch.equal(out[..., :-2], mask[..., 2:])
        assert (out[..., -2:] == 0).all()  # outside the source: invalid, not a mask
        T[0, 0, 3] = 0.37  # fractional shift: still binary
        for out in (G.inverse_warp_mask(mask, depth, T, K), G.forward_warp_mask(mask, depth, G.invert_pose(T), K)):
            assert set(out.unique().tolist()) <= {0.0, 1.0}
            assert out.sum() > 0

    def test_binarize(self):
        m = torch.tensor([0.0, 0.49, 0.5, 0.8, 1.0]).view(1, 1, 1, 5)
        assert G.binarize_mask(m).flatten().tolist() == [0, 0, 1, 1, 1]

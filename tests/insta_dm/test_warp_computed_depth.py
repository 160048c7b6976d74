"""The third output of ``inverse_warp_with_depth``: the paper's scale-consistent depth ``D^sc``.

Each target pixel ``p`` with depth ``D(p)`` is the 3D point ``X = D(p) K^-1 [u, v, 1]`` in the
target camera; ``D^sc(p)`` is that point's Z in the source camera, ``(R X + t)_z`` with
``T_src_tgt = [R | t]``. Checked here against that formula in float64 numpy.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from insta_dm.geometry import inverse_warp_with_depth, transform_depth

H, W = 6, 10
K = np.array([[8.0, 0.0, 4.5], [0.0, 7.0, 2.5], [0.0, 0.0, 1.0]])


def pose(rx: float, ry: float, rz: float, t: tuple[float, float, float]) -> np.ndarray:
    """``[4, 4]`` with ``R = Rx(rx) Ry(ry) Rz(rz)``, written out independently of insta_dm."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rx @ Ry @ Rz, t
    return T


def expected_depth(depth: np.ndarray, T_src_tgt: np.ndarray) -> np.ndarray:
    """``[H, W]`` Z in the source camera of each target pixel's point."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    X = rays * depth.ravel()
    return (T_src_tgt[:3, :3] @ X + T_src_tgt[:3, 3:])[2].reshape(H, W)


def run(depth: np.ndarray, T_src_tgt: np.ndarray, dtype=torch.float64):
    image = torch.rand(1, 3, H, W, dtype=dtype)
    d = torch.from_numpy(depth)[None, None].to(dtype)
    T = torch.from_numpy(T_src_tgt)[None].to(dtype)
    k = torch.from_numpy(K)[None].to(dtype)
    return inverse_warp_with_depth(image, d, T, k), (d, T, k)


def test_forward_translation_adds_to_a_constant_depth():
    # Moving the source camera back by 1.5 (points 1.5 farther in it) with a sideways shift: Z + 1.5.
    depth = np.full((H, W), 10.0)
    (_, valid, computed), _ = run(depth, pose(0, 0, 0, (0.3, -0.2, 1.5)))
    assert computed.shape == (1, 1, H, W)
    np.testing.assert_allclose(computed[0, 0].numpy(), 11.5, rtol=0, atol=1e-12)
    assert valid.any()


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-9), (torch.float32, 1e-4)])
def test_rotation_and_translation_match_the_formula(dtype, atol):
    rng = np.random.default_rng(0)
    depth = rng.uniform(2.0, 30.0, (H, W))
    T = pose(0.05, -0.2, 0.1, (0.4, 0.1, -0.7))
    (_, _, computed), (d, T_t, k) = run(depth, T, dtype)
    np.testing.assert_allclose(computed[0, 0].double().numpy(), expected_depth(depth, T), atol=atol * 30, rtol=atol)
    # The same D^sc as the standalone scale-consistent transform.
    torch.testing.assert_close(computed, transform_depth(d, T_t, k))


def test_points_that_land_behind_the_source_camera_are_invalid():
    # Depth 1 everywhere, the source camera 2 ahead along Z: every point is behind it (Z = -1).
    depth = np.ones((H, W))
    (warped, valid, computed), _ = run(depth, pose(0, 0, 0, (0.0, 0.0, -2.0)))
    np.testing.assert_allclose(computed[0, 0].numpy(), -1.0)
    assert not valid.any() and not warped.any()

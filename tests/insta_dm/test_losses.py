"""Tests of the loss terms (insta_dm.losses) against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch

from insta_dm import geometry as G
from insta_dm import losses as L


def test_image_terms_reject_bad_shapes():
    img, d = torch.rand(2, 3, 4, 6), torch.rand(2, 1, 4, 6)
    with pytest.raises(ValueError, match=r"y: expected shape \[B, C, H, W\] with B=2, C=3"):
        L.ssim(img, img[:, :2])
    with pytest.raises(ValueError, match="image: expected shape"):
        L.edge_aware_smoothness(d, img[..., :5])


def _ssim_reference(x: torch.Tensor, y: torch.Tensor, c1: float = 0.01**2, c2: float = 0.03**2) -> torch.Tensor:
    """Loop-based SSIM over reflected 3x3 windows with population statistics."""
    H, W = x.shape[-2:]
    out = torch.empty_like(x)
    refl = lambda i, n: -i if i < 0 else (2 * (n - 1) - i if i >= n else i)  # noqa: E731
    for i in range(H):
        for j in range(W):
            rows = [refl(i + d, H) for d in (-1, 0, 1)]
            cols = [refl(j + d, W) for d in (-1, 0, 1)]
            a = x[..., rows, :][..., cols].flatten(-2)
            b = y[..., rows, :][..., cols].flatten(-2)
            ma, mb = a.mean(-1), b.mean(-1)
            va, vb = ((a - ma[..., None]) ** 2).mean(-1), ((b - mb[..., None]) ** 2).mean(-1)
            cov = ((a - ma[..., None]) * (b - mb[..., None])).mean(-1)
            out[..., i, j] = (2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2))
    return out


class TestImageTerms:
    def test_ssim_identical_is_one(self):
        x = torch.rand(2, 3, 6, 7, dtype=torch.float64)
        torch.testing.assert_close(L.ssim(x, x), torch.ones_like(x))

    def test_ssim_matches_loop_reference(self):
        g = torch.Generator().manual_seed(3)
        x, y = (
            torch.rand(2, 2, 5, 6, generator=g, dtype=torch.float64),
            torch.rand(2, 2, 5, 6, generator=g, dtype=torch.float64),
        )
        torch.testing.assert_close(L.ssim(x, y), _ssim_reference(x, y))
        assert (L.ssim(x, y).abs() <= 1).all()

    def test_smoothness_analytic(self):
        H, W = 4, 6
        ramp = G.pixel_grid(H, W, dtype=torch.float64)[:1][None]  # depth = u, slope 1 along x
        flat = torch.zeros(1, 3, H, W, dtype=torch.float64)
        assert L.edge_aware_smoothness(torch.full_like(ramp, 3.0), flat).item() == 0
        torch.testing.assert_close(
            L.edge_aware_smoothness(ramp, flat, normalize=False), torch.tensor(1.0, dtype=torch.float64)
        )
        # An image edge of height 2 over every column step: weight e^-2, squared e^-4.
        stripes = (ramp * 2).expand(1, 3, H, W)
        torch.testing.assert_close(
            L.edge_aware_smoothness(ramp, stripes, normalize=False), torch.tensor(math.exp(-4), dtype=torch.float64)
        )
        torch.testing.assert_close(
            L.edge_aware_smoothness(ramp, stripes, squared=False, normalize=False),
            torch.tensor(math.exp(-2), dtype=torch.float64),
        )

    def test_smoothness_normalised_is_scale_free(self):
        d = 1 + torch.rand(2, 1, 5, 6, dtype=torch.float64)
        img = torch.rand(2, 3, 5, 6, dtype=torch.float64)
        torch.testing.assert_close(L.edge_aware_smoothness(10 * d, img), L.edge_aware_smoothness(d, img))

    def test_image_terms_gradcheck(self):
        x = torch.rand(1, 2, 4, 5, dtype=torch.float64, requires_grad=True)
        y = torch.rand(1, 2, 4, 5, dtype=torch.float64)
        d = (1 + torch.rand(1, 1, 4, 5, dtype=torch.float64)).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda a: L.ssim(a, y), (x,))
        assert torch.autograd.gradcheck(lambda a: L.edge_aware_smoothness(a, y), (d,))


class TestPhotometric:
    def test_identical_views_cost_nothing(self):
        x = torch.rand(2, 3, 6, 7, dtype=torch.float64)
        assert L.photometric_error(x, x).abs().max() < 1e-12

    def test_constant_images_by_hand(self):
        c, c1, gamma = 0.4, 0.01**2, 0.85
        target = torch.zeros(1, 3, 5, 5, dtype=torch.float64)
        synthesized = torch.full_like(target, c)
        # SSIM of two constant images: only the luminance term is left, c1 / (c^2 + c1).
        expected = (1 - gamma) * c + gamma * (1 - c1 / (c * c + c1))
        torch.testing.assert_close(
            L.photometric_error(target, synthesized), torch.full((1, 1, 5, 5), expected).double()
        )


class TestGeometric:
    def test_normalised_difference(self):
        projected = torch.tensor([2.0, 1.0, 0.0, 3.0]).view(1, 1, 2, 2)
        computed = torch.tensor([1.0, 1.0, 5.0, -1.0]).view(1, 1, 2, 2)
        expected = torch.tensor([1 / 3, 0.0, 0.0, 0.0]).view(1, 1, 2, 2)  # no depth on either side: 0
        torch.testing.assert_close(L.depth_inconsistency(projected, computed), expected)

    def test_masked_mean_of_an_empty_mask_is_zero_with_finite_gradient(self):
        value = torch.rand(1, 1, 3, 3, requires_grad=True)
        mean = L.masked_mean(value, torch.zeros(1, 1, 3, 3))
        mean.backward()
        assert mean.item() == 0 and torch.isfinite(value.grad).all()
        torch.testing.assert_close(
            L.masked_mean(torch.full((1, 1, 2, 2), 3.0), torch.ones(1, 1, 2, 2)), torch.tensor(3.0)
        )


class TestTranslationPrior:
    def test_norm_and_cosine_terms_by_hand(self):
        t = torch.tensor([[1.0, 0, 0], [0, 3, 0], [0, 0, 0], [1, 1, 0]])
        prior = torch.tensor([[2.0, 0, 0], [0, 0, 4], [2, 0, 0], [1, 1, 0]])
        valid = torch.tensor([True, True, True, False])
        expected = torch.tensor([1.0, 1.0 + 1.0, 2.0, 0.0])  # same direction; orthogonal; no motion; invalid
        torch.testing.assert_close(L.translation_prior_loss(t, prior, valid), expected)

    def test_zero_translation_has_finite_gradient(self):
        t = torch.zeros(2, 3, requires_grad=True)
        L.translation_prior_loss(t, torch.zeros(2, 3), torch.ones(2, dtype=torch.bool)).sum().backward()
        assert torch.isfinite(t.grad).all()


class TestHeightPrior:
    def test_pixel_height(self):
        masks = torch.zeros(1, 3, 8, 8)
        masks[0, 0, 3:8, 2] = 1  # rows 3..7
        masks[0, 1, 4, 4] = 1  # one pixel
        torch.testing.assert_close(L.mask_pixel_height(masks), torch.tensor([[5.0, 1.0, 0.0]]))

    def test_value_and_gradients_by_hand(self):
        depth = torch.full((1, 1, 8, 8), 10.0, requires_grad=True)
        masks = torch.zeros(1, 3, 8, 8)
        masks[0, 0, 2:6, 1:3] = 1  # h = 4 px, 8 px area
        masks[0, 1, 7, 7] = 1  # one pixel: h = 1
        p_h = torch.tensor(0.5, requires_grad=True)
        fy = torch.tensor([40.0])
        loss = L.height_prior_loss(depth, masks, fy, p_h)
        # |10 - 40 * 0.5 / 4| / 10 + |10 - 40 * 0.5 / 1| / 10 = 0.5 + 1.0; the empty slot adds nothing.
        torch.testing.assert_close(loss, torch.tensor(1.5))
        loss.backward()
        # d/dp_h: -fy/h/10 for the first (depth above apparent), +fy/1/10 for the second.
        torch.testing.assert_close(p_h.grad, torch.tensor(-1.0 + 4.0))
        # The mean depth is detached: pixels outside every mask get no gradient.
        outside = masks.amax(1, keepdim=True) == 0
        assert depth.grad[outside].abs().max() == 0
        torch.testing.assert_close(depth.grad[0, 0, 2, 1], torch.tensor(1 / 8 / 10))

    def test_no_instances_is_zero(self):
        depth = torch.rand(2, 1, 4, 4, requires_grad=True)
        loss = L.height_prior_loss(depth, torch.zeros(2, 0, 4, 4), torch.ones(2), torch.tensor(1.0))
        loss.backward()
        assert loss.item() == 0 and torch.isfinite(depth.grad).all()

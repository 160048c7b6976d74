"""Instance-aware view synthesis on an analytic scene whose answer is known.

A textured wall at 10 m and a textured card at 5 m in front of it; between the frames the camera
moves 0.5 m to the right and the card 0.5 m to the right in the world, so the wall shifts 2 px left
and the card stays where it is in the image (f = 40 px). With the true depths, ego-motion and object
motion, the composed view reproduces the destination exactly away from the pixels the card hides or
reveals; without the object's motion the card is in the wrong place.
"""

from __future__ import annotations

import pytest
import torch

from insta_dm.geometry import binarize_mask, compose_poses, inverse_warp_with_depth, invert_pose, pose_vec_to_mat
from insta_dm.losses import depth_inconsistency, photometric_error, translation_prior
from insta_dm.synthesis import (
    InstancePixels,
    Synthesis,
    background_mask,
    compose,
    forward_project,
    synthesize_background,
    synthesize_instances,
)

H, W, F = 32, 64, 40.0
Z_WALL, Z_CARD = 10.0, 5.0
CAMERA_STEP, CARD_STEP = 0.5, 0.5  # metres to the right between source and destination
CARD = (8, 24, 20, 36)  # rows v0:v1, columns u0:u1 of the card in the source image


def _texture(generator: torch.Generator, h: int, w: int) -> torch.Tensor:
    return torch.rand(3, h, w, generator=generator, dtype=torch.float64)


def _scene():
    """Source and destination images, depths, masks and the true poses, float64."""
    g = torch.Generator().manual_seed(0)
    wall = _texture(g, H, W + 8)  # column c of the wall texture is seen at column c - 4 in the source
    card = _texture(g, CARD[1] - CARD[0], CARD[3] - CARD[2])
    shift_wall = round(F * CAMERA_STEP / Z_WALL)  # 2 px left
    shift_card = round(F * (CAMERA_STEP - CARD_STEP) / Z_CARD)  # 0 px

    def frame(wall_offset: int, card_offset: int):
        image = wall[:, :, 4 + wall_offset : 4 + wall_offset + W].clone()
        depth = torch.full((1, H, W), Z_WALL, dtype=torch.float64)
        mask = torch.zeros(1, H, W, dtype=torch.float64)
        v0, v1, u0, u1 = CARD
        u0, u1 = u0 - card_offset, u1 - card_offset
        image[:, v0:v1, u0:u1] = card
        depth[:, v0:v1, u0:u1] = Z_CARD
        mask[:, v0:v1, u0:u1] = 1
        return image[None], depth[None], mask[None]

    src = frame(0, 0)
    dst = frame(shift_wall, shift_card)
    K = torch.tensor([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]], dtype=torch.float64)[None]
    T_d_s = torch.eye(4, dtype=torch.float64)[None].clone()
    T_d_s[0, 0, 3] = -CAMERA_STEP  # X_d = X_s - step
    T_fw_d = torch.eye(4, dtype=torch.float64)[None].clone()
    T_fw_d[0, 0, 3] = -CARD_STEP  # the card's points were 0.5 m further left at the source's time
    return src, dst, K, T_d_s, T_fw_d


def _synthesize(object_warp: str, T_fw_d: torch.Tensor):
    (src, src_depth, src_mask), (dst, dst_depth, dst_mask), K, T_d_s, _ = _scene()
    T_s_d = invert_pose(T_d_s)
    bg = background_mask(src_mask, dst_mask)
    background = synthesize_background(src, src_depth, dst_depth, T_s_d, K, bg)
    one = torch.zeros(1, dtype=torch.long)
    if object_warp == "forward":
        fw = forward_project(src, src_mask, src_depth, T_d_s, K, upscale=2)
        instances = synthesize_instances(
            source=fw.image, source_depth=fw.depth, dst_depth=dst_depth, K=K, owner=one, T_motion=T_fw_d,
            source_masks=fw.masks,
        )  # fmt: skip
    else:
        instances = synthesize_instances(
            source=src, source_depth=src_depth, dst_depth=dst_depth, K=K, owner=one,
            T_motion=compose_poses(T_s_d, T_fw_d), dst_masks=dst_mask,
        )  # fmt: skip
    view = compose(background, instances)
    return view, dst, dst_mask


def _band(mask: torch.Tensor, width: int) -> torch.Tensor:
    """Pixels within ``width`` columns/rows of the card's edge in either frame (hidden or revealed)."""
    grown = torch.nn.functional.max_pool2d(mask, 2 * width + 1, 1, width)
    shrunk = -torch.nn.functional.max_pool2d(-mask, 2 * width + 1, 1, width)
    return grown - shrunk


@pytest.mark.parametrize("object_warp", ["forward", "inverse"])
def test_true_motion_reproduces_the_destination(object_warp):
    _, _, K, _, T_fw_d = _scene()
    view, dst, dst_mask = _synthesize(object_warp, T_fw_d)
    error = (view.image - dst).abs().amax(1, keepdim=True)
    away = (1 - _band(dst_mask, 3)) * view.mask
    assert away.sum() > 0.8 * H * W - 4 * W  # nearly every pixel is reconstructed...
    assert error[away > 0].max() < 1e-9  # ...exactly: integer shifts sample pixel centres
    on_card = dst_mask * (1 - _band(dst_mask, 1))
    assert (view.mask * on_card).sum() == on_card.sum()  # the card comes from its instance term
    assert view.inconsistency[away > 0].max() < 1e-9


@pytest.mark.parametrize("object_warp", ["forward", "inverse"])
def test_without_object_motion_the_card_is_wrong(object_warp):
    _, _, _, _, T_fw_d = _scene()
    right, dst, dst_mask = _synthesize(object_warp, T_fw_d)
    still, _, _ = _synthesize(object_warp, torch.eye(4, dtype=torch.float64)[None])
    card = dst_mask * (1 - _band(dst_mask, 1))
    err_right = (photometric_error(dst, right.image) * card * right.mask).sum()
    err_still = (photometric_error(dst, still.image) * card * still.mask).sum()
    assert err_right < 1e-9 < 0.05 * err_still


def test_background_mask_excludes_instances_of_both_frames():
    a = torch.zeros(1, 2, 4, 5)
    b = torch.zeros(1, 2, 4, 5)
    a[0, 0, 0, 0] = a[0, 1, 1, 1] = b[0, 1, 2, 2] = 1
    bg = background_mask(a, b)
    assert bg.shape == (1, 1, 4, 5)
    assert bg.sum() == 20 - 3 and bg[0, 0, 0, 0] == bg[0, 0, 1, 1] == bg[0, 0, 2, 2] == 0
    assert background_mask(a[:, :0], b[:, :0]).sum() == 20  # no instances: everything is background


def test_translation_prior_is_the_objects_motion():
    (src, src_depth, src_mask), (dst, dst_depth, dst_mask), K, T_d_s, _ = _scene()
    prior, valid = translation_prior(dst_depth, dst_mask, src_depth, src_mask, T_d_s, K)
    assert valid.all()
    torch.testing.assert_close(prior[0, 0], torch.tensor([CARD_STEP, 0.0, 0.0], dtype=torch.float64))
    # A static card (the wall's motion): no prior motion.
    static = dst_mask.roll(-round(F * CAMERA_STEP / Z_CARD), -1)
    static_depth = torch.where(static > 0, Z_CARD, Z_WALL).to(torch.float64)
    prior, _ = translation_prior(static_depth, static, src_depth, src_mask, T_d_s, K)
    torch.testing.assert_close(prior[0, 0], torch.zeros(3, dtype=torch.float64))


def test_compose_gives_each_pixel_one_owner_the_nearest():
    K = torch.tensor([[2.0, 0, 1.5], [0, 2, 1.5], [0, 0, 1]]).repeat(2, 1, 1)
    bg_mask = torch.zeros(2, 1, 4, 4)
    bg_mask[1, 0, 1, 2] = 1  # view 1, pixel 6: background too
    bg = synthesize_background(
        torch.ones(2, 3, 4, 4), torch.full((2, 1, 4, 4), 3.0), torch.ones(2, 1, 4, 4), torch.eye(4)[None].repeat(2, 1, 1),
        K, bg_mask,
    )  # fmt: skip
    # View 1: pixel 5 claimed by two instances (the second nearer), pixel 6 by an instance nearer than
    # the background (3 m); view 0: pixel 15 by one instance, pixel 14 by one behind nothing.
    view, pixel = torch.tensor([1, 1, 1, 0, 0]), torch.tensor([5, 6, 5, 15, 14])
    colour = torch.tensor([0.2, 0.5, 0.7, 0.4, 0.9])[:, None].repeat(1, 3)
    depth = torch.tensor([4.0, 2.0, 1.0, 5.0, 9.0])
    inst = InstancePixels(view, pixel, colour, torch.ones(5), torch.full((5,), 0.6), depth)
    out = compose(bg, inst)
    expected = torch.zeros(2, 3, 16)
    expected[1, :, 5], expected[1, :, 6], expected[0, :, 15], expected[0, :, 14] = 0.7, 0.5, 0.4, 0.9
    torch.testing.assert_close(out.image.flatten(2), expected)  # never a sum: one owner per pixel
    assert out.mask.flatten(1).nonzero().tolist() == [[0, 14], [0, 15], [1, 5], [1, 6]]
    assert out.mask.max() == 1 and out.inconsistency.flatten(1)[1, 5] == 0.6
    torch.testing.assert_close(out.depth.flatten(1)[1, [5, 6]], torch.tensor([1.0, 2.0]))
    # The background wins where it is nearer.
    far = InstancePixels(view[1:2], pixel[1:2], colour[1:2], torch.ones(1), torch.zeros(1), torch.tensor([7.0]))
    assert compose(bg, far).image.flatten(2)[1, 0, 6] == 1.0
    assert compose(bg, InstancePixels.none(bg.image)).image.flatten(2)[1, :, 6].eq(1).all()


def _dense_instances(source, source_depth, source_masks, dst_depth, T_motion, K):
    """The instances' synthesis computed on whole images: every instance's warp at every pixel."""
    warped, valid, computed = inverse_warp_with_depth(
        torch.cat([source, source_masks, source_depth], 1), dst_depth, T_motion, K
    )
    mask = binarize_mask(warped[:, 3:4]) * valid
    return warped[:, :3] * mask, mask, depth_inconsistency(warped[:, 4:5], computed) * mask


@pytest.mark.parametrize("object_warp", ["forward", "inverse"])
def test_instance_pixels_are_the_whole_image_warps_where_they_are_not_zero(object_warp):
    """Warping only the pixels an instance can reach gives what warping whole images gives, gradients too."""
    g = torch.Generator().manual_seed(1)
    V, C, H, W = 3, 5, 12, 20
    owner = torch.tensor([0, 0, 1, 2, 2])
    source = torch.rand(V, 3, H, W, generator=g, dtype=torch.float64)
    source_depth = torch.rand(V, 1, H, W, generator=g, dtype=torch.float64) * 4 + 1
    source_depth[0, 0, :3] = 0  # holes of the forward projection
    masks = torch.zeros(C, 1, H, W, dtype=torch.float64)
    for c, (v0, u0) in enumerate([(2, 3), (5, 9), (1, 1), (6, 12), (3, 4)]):
        masks[c, :, v0 : v0 + 5, u0 : u0 + 6] = 1
    dst_depth = (torch.rand(V, 1, H, W, generator=g, dtype=torch.float64) * 4 + 1).requires_grad_()
    motion = (torch.randn(C, 6, generator=g, dtype=torch.float64) * 0.05).requires_grad_()
    K = torch.tensor([[15.0, 0, 9.5], [0, 15, 5.5], [0, 0, 1]], dtype=torch.float64).repeat(V, 1, 1)
    T = pose_vec_to_mat(motion)
    if object_warp == "forward":
        pixels = synthesize_instances(
            source=source, source_depth=source_depth, dst_depth=dst_depth, K=K, owner=owner, T_motion=T,
            source_masks=masks,
        )  # fmt: skip
        image, mask, inconsistency = _dense_instances(
            source[owner], source_depth[owner], masks, dst_depth[owner], T, K[owner]
        )
    else:
        pixels = synthesize_instances(
            source=source, source_depth=source_depth, dst_depth=dst_depth, K=K, owner=owner, T_motion=T,
            dst_masks=masks,
        )  # fmt: skip
        image, mask, inconsistency = (
            x * masks for x in _dense_instances(
                source[owner], source_depth[owner], torch.ones_like(masks), dst_depth[owner], T, K[owner]
            )
        )  # fmt: skip
    assert 0 < pixels.mask.sum() and pixels.mask.numel() < C * H * W  # the instances' pixels, not the images
    background = Synthesis(*(torch.zeros(V, c, H, W, dtype=torch.float64) for c in (3, 1, 1)))
    sparse = compose(background, pixels)
    dense = Synthesis(*(x.new_zeros(V, *x.shape[1:]).index_add(0, owner, x) for x in (image, mask, inconsistency)))
    for a, b in zip((sparse.image, sparse.mask, sparse.inconsistency), (dense.image, dense.mask, dense.inconsistency)):
        torch.testing.assert_close(a, b)
    weights = [torch.rand(x.shape, generator=g, dtype=torch.float64) for x in (dense.image, dense.inconsistency)]

    def gradients(view):
        loss = (view.image * weights[0]).sum() + (view.inconsistency * weights[1]).sum()
        return torch.autograd.grad(loss, (dst_depth, motion), retain_graph=True)

    for a, b in zip(gradients(sparse), gradients(dense)):
        assert b.abs().max() > 0
        torch.testing.assert_close(a, b)

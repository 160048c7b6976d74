"""Composition where regions overlap or leave holes, at the true geometry (issue 15, item 1).

Analytic scenes: a textured wall at 10 m and two textured cards, A at 5 m (moving with the camera,
so it stays put in the image) and B at 10 m (moving on its own), f = 40 px, the camera 0.5 m to the
right between source and destination; every shift is a whole number of pixels, so the true depth
and motions reproduce each visible pixel exactly. Three layouts of the same cards and motions:

* apart: A and B never meet;
* overlap: B moves behind A in the destination, so B's motion carries B's colours onto A's pixels
  too (two instances claim one pixel);
* holes: B comes out from behind A, so part of B's destination mask was hidden in the source and
  no warped instance reaches it.

At the true geometry ``L_p`` (as the model reduces it) must be no larger in the overlap and hole
scenes than with the cards apart.
"""

from __future__ import annotations

import pytest
import torch

from insta_dm.geometry import compose_poses, invert_pose
from insta_dm.losses import masked_mean, photometric_error
from insta_dm.synthesis import background_mask, compose, forward_project, synthesize_background, synthesize_instances

H, W, F = 32, 96, 40.0
CAMERA_STEP = 0.5  # metres to the right
Z_WALL, Z_A, Z_B = 10.0, 5.0, 10.0
ROWS_A, ROWS_B = (6, 26), (10, 22)


def _pixels_per_metre(z: float) -> float:
    return F / z


def _layout(name: str) -> tuple[int, int, int]:
    """Source columns of A and B, and B's image shift (px, destination minus source)."""
    return {"apart": (10, 70, -4), "overlap": (30, 52, -8), "holes": (30, 44, 8)}[name]


def _scene(name: str):
    """Source and destination ``(image, depth, masks [1, 2, H, W])``, K, T_d_s and the cards' T_fw_d."""
    g = torch.Generator().manual_seed(3)
    wall = torch.rand(3, H, W + 16, generator=g, dtype=torch.float64)
    tex_a = torch.rand(3, ROWS_A[1] - ROWS_A[0], 16, generator=g, dtype=torch.float64)
    tex_b = torch.rand(3, ROWS_B[1] - ROWS_B[0], 14, generator=g, dtype=torch.float64)
    u_a, u_b, shift_b = _layout(name)
    wall_shift = -round(CAMERA_STEP * _pixels_per_metre(Z_WALL))  # -2 px

    def frame(t: int):
        image = wall[:, :, 8 - wall_shift * t : 8 - wall_shift * t + W].clone()
        depth = torch.full((1, H, W), Z_WALL, dtype=torch.float64)
        masks = torch.zeros(2, H, W, dtype=torch.float64)
        # Far to near: B (10 m) then A (5 m), which hides B where they meet.
        for k, (tex, (v0, v1), u0, z) in enumerate(((tex_b, ROWS_B, u_b + shift_b * t, Z_B), (tex_a, ROWS_A, u_a, Z_A))):
            u1 = u0 + tex.shape[-1]
            image[:, v0:v1, u0:u1] = tex
            depth[:, v0:v1, u0:u1] = z
            masks[:, v0:v1, u0:u1] = 0
            masks[1 - k, v0:v1, u0:u1] = 1
        return image[None], depth[None], masks[None]  # masks: channel 0 = A, 1 = B

    K = torch.tensor([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]], dtype=torch.float64)[None]
    T_d_s = torch.eye(4, dtype=torch.float64)[None].clone()
    T_d_s[0, 0, 3] = -CAMERA_STEP
    # A card's apparent shift s px at depth z moves it s z / f m in the camera; its own motion is that
    # plus the camera's step. T_fw_d takes its destination points back by its own motion.
    motions = []
    for shift, z in ((0, Z_A), (shift_b, Z_B)):
        T = torch.eye(4, dtype=torch.float64).clone()
        T[0, 3] = -(shift * z / F + CAMERA_STEP)
        motions.append(T)
    return frame(0), frame(1), K, T_d_s, torch.stack(motions)


def _photometric_loss(name: str, object_warp: str, summed: bool = False, region: str = "warped") -> float:
    """``L_p`` at the true geometry, as the model reduces it (``summed``: as the old composition did;
    ``region``: where a forward-projected object reconstructs the view, ``ObjectiveConfig.instance_region``)."""
    (src, src_depth, src_masks), (dst, dst_depth, dst_masks), K, T_d_s, T_fw_d = _scene(name)
    T_s_d = invert_pose(T_d_s)
    background = synthesize_background(src, src_depth, dst_depth, T_s_d, K, background_mask(src_masks, dst_masks))
    owner = torch.zeros(2, dtype=torch.long)
    if object_warp == "forward":
        fw = forward_project(src, src_masks, src_depth, T_d_s, K, upscale=2)
        instances = synthesize_instances(
            source=fw.image, source_depth=fw.depth, dst_depth=dst_depth, K=K, owner=owner, T_motion=T_fw_d,
            source_masks=fw.masks[0, :, None], dst_masks=dst_masks[0, :, None] if region == "destination" else None,
        )  # fmt: skip
    else:
        instances = synthesize_instances(
            source=src, source_depth=src_depth, dst_depth=dst_depth, K=K, owner=owner,
            T_motion=compose_poses(T_s_d.expand(2, 4, 4), T_fw_d), source_masks=src_masks[0, :, None],
            dst_masks=dst_masks[0, :, None],
        )  # fmt: skip
    if summed:  # what compose did before: every region added, the masks clipped, holes left at 0
        B = 1
        image = background.image.reshape(B, 3, H * W).index_put(
            (instances.view[:, None], torch.arange(3), instances.pixel[:, None]), instances.image, accumulate=True
        )
        mask, inconsistency = (
            region.reshape(B, H * W).index_put((instances.view, instances.pixel), values, accumulate=True).clamp(max=1)
            for region, values in ((background.mask, instances.mask), (background.inconsistency, instances.inconsistency))
        )
        image, mask, inconsistency = image.view(B, 3, H, W), mask.view(B, 1, H, W), inconsistency.view(B, 1, H, W)
        error = photometric_error(dst, image)
    else:
        view = compose(background, instances)
        image, mask, inconsistency = view.image, view.mask, view.inconsistency
        error = photometric_error(dst, image, valid=mask)
    return float(masked_mean(error, (1 - inconsistency) * mask, mask))


@pytest.mark.parametrize("object_warp", ["forward", "inverse"])
@pytest.mark.parametrize("layout", ["overlap", "holes"])
def test_overlap_and_holes_cost_no_more_than_instances_apart(layout, object_warp):
    apart = _photometric_loss("apart", object_warp)
    assert _photometric_loss(layout, object_warp) <= apart + 1e-12
    # The test has teeth: summing the regions and leaving holes at 0 costs more than the cards apart.
    assert _photometric_loss(layout, object_warp, summed=True) > _photometric_loss("apart", object_warp, summed=True)


def test_the_scenes_do_overlap_and_leave_holes():
    """The layouts test what they claim: in the overlap scene B's motion carries B onto pixels of A
    (two instances on one pixel); in the hole scene part of B's destination mask was hidden."""
    (src, src_depth, src_masks), (dst, dst_depth, dst_masks), K, T_d_s, T_fw_d = _scene("overlap")
    fw = forward_project(src, src_masks, src_depth, T_d_s, K, upscale=2)
    pixels = synthesize_instances(
        source=fw.image, source_depth=fw.depth, dst_depth=dst_depth, K=K, owner=torch.zeros(2, dtype=torch.long),
        T_motion=T_fw_d, source_masks=fw.masks[0, :, None],
    )  # fmt: skip
    covered = torch.zeros(H * W, dtype=torch.float64).index_add(0, pixels.pixel, pixels.mask)
    assert covered.max() == 2  # summed, these pixels would be about twice the image
    (_, _, src_masks), (_, _, dst_masks), *_ = _scene("holes")
    assert src_masks[0, 1].sum() < dst_masks[0, 1].sum()  # B was partly behind A


def test_ssim_reads_no_hole():
    """A hole left at 0 would make the SSIM of its neighbours jump; filled from the target it does not."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand(1, 3, 12, 12, generator=g, dtype=torch.float64)
    valid = torch.ones(1, 1, 12, 12, dtype=torch.float64)
    valid[..., 5:7, 5:7] = 0
    synthesized = target * valid  # exact where valid, 0 in the hole
    error = photometric_error(target, synthesized, valid=valid)
    assert error.abs().max() < 1e-12
    unfilled = photometric_error(target, synthesized)
    ring = torch.nn.functional.max_pool2d(1 - valid, 3, 1, 1) * valid
    assert (unfilled * ring).max() > 0.05  # what the hole did to its valid neighbours before


def test_a_forward_projected_object_claims_no_background_on_its_destination_mask():
    """Card A (5 m, moving with the camera) on the 10 m wall: the wall beside A, moved by A's motion
    (0.5 m: 2 px at 10 m, against 4 px at A's depth), lands on A in the intermediate view, so by the
    paper's letter A claims two columns of wall and paints them with its own colours. Kept on its
    destination mask it claims none. (Here the wall's own warp samples A there too, the wall having
    been behind A in the source, so ``L_p`` is the same either way.)"""
    (src, src_depth, src_masks), (dst, dst_depth, dst_masks), K, T_d_s, T_fw_d = _scene("apart")
    fw = forward_project(src, src_masks, src_depth, T_d_s, K, upscale=2)
    claimed = {}
    for region, restrict in (("warped", None), ("destination", dst_masks[0, :, None])):
        claimed[region] = synthesize_instances(
            source=fw.image, source_depth=fw.depth, dst_depth=dst_depth, K=K, owner=torch.zeros(2, dtype=torch.long),
            T_motion=T_fw_d, source_masks=fw.masks[0, :, None], dst_masks=restrict,
        )  # fmt: skip
    warped, kept = claimed["warped"], claimed["destination"]
    background = dst_masks.amax(1).reshape(-1) == 0
    outside = [int((background[px.pixel] & (px.mask > 0)).sum()) for px in (warped, kept)]
    assert outside == [2 * (ROWS_A[1] - ROWS_A[0]), 0]  # two columns of wall claimed, then none
    assert _photometric_loss("apart", "forward", region="destination") <= _photometric_loss("apart", "forward") + 1e-12

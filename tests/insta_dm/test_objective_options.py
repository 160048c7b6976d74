"""Issue 15, items 2-5: the authors' masks, the two balances of the terms, L_t on the object's
displacement, the encoder's start, and their command-line options."""

from __future__ import annotations

import logging
import math

import pytest
import torch
from click.testing import CliRunner
from snippets import snippet_batch, yaw_about

from insta_dm.geometry import pose_vec_to_mat
from insta_dm.losses import edge_aware_smoothness, object_displacement, photometric_error, ssim, translation_prior_loss
from insta_dm.model import InstaDM, ObjectiveConfig, _sum_of_view_means
from insta_dm.models import build_depth_net, build_pose_net
from insta_dm.synthesis import ForwardProjection, Synthesis

H, W = 8, 12


def _model(**config) -> InstaDM:
    torch.manual_seed(0)
    return InstaDM(build_depth_net(), build_pose_net(), build_pose_net(), ObjectiveConfig(**config))


# ---- item 2: the authors' masks ---------------------------------------------------------------


def _views():
    g = torch.Generator().manual_seed(0)
    dst = torch.rand(1, 3, H, W, generator=g)
    src = torch.rand(1, 3, H, W, generator=g)
    src[..., : W // 2] = dst[..., : W // 2]  # the left half moves with the camera: unchanged in the source
    synthesized = (dst + 0.05).clamp(max=1)  # a good reconstruction everywhere, not an exact one
    view = Synthesis(synthesized, torch.ones(1, 1, H, W), torch.zeros(1, 1, H, W))
    return {"dst": dst, "src": src}, view


def test_auto_mask_drops_what_the_unwarped_source_explains_better():
    v, view = _views()
    mask = _model(auto_mask=True, forward_mask=False)._loss_mask(view, v, None)
    assert mask[..., : W // 2].sum() == 0  # moving with the camera: the identity wins, dropped
    assert mask[..., W // 2 :].mean() > 0.9  # elsewhere the synthesis explains the target better
    assert _model(auto_mask=False, forward_mask=False)._loss_mask(view, v, None).eq(1).all()


def test_forward_mask_keeps_only_pixels_the_forward_projection_reached():
    v, view = _views()
    valid = torch.ones(1, 1, H, W)
    valid[..., :2, :] = 0  # entering the view: no source point landed there
    fw = ForwardProjection(torch.zeros(1, 3, H, W), torch.zeros(1, 0, H, W), torch.ones(1, 1, H, W), valid)
    mask = _model(auto_mask=False, forward_mask=True)._loss_mask(view, v, fw)
    torch.testing.assert_close(mask, valid)
    assert _model(auto_mask=False, forward_mask=False)._loss_mask(view, v, fw).eq(1).all()


def test_masks_change_what_the_loss_counts_in_a_training_step():
    batch = snippet_batch(64, 96, [(20, 40, 10, 40)], seed=1)
    on = _model()(batch).terms["valid_fraction"]
    off = _model(auto_mask=False, forward_mask=False)(batch).terms["valid_fraction"]
    assert 0 < on < off


def test_instance_region_keeps_forward_projected_objects_on_their_destination_masks(monkeypatch):
    # The synthesis itself is tested on an analytic scene (tests/insta_dm/test_composition.py); here,
    # that the setting reaches it in a training step, with the masks of each instance's own view.
    import insta_dm.model as model_module

    seen = []
    real = model_module.synthesize_instances
    monkeypatch.setattr(model_module, "synthesize_instances", lambda **kw: seen.append(kw) or real(**kw))
    batch = snippet_batch(64, 96, [(20, 40, 10, 40)], seed=1)
    for region in ("warped", "destination"):
        seen.clear()
        _model(instance_region=region)(batch)
        assert seen and all((kw["dst_masks"] is None) == (region == "warped") for kw in seen)
    for kw in seen:  # "destination": each instance's mask in its destination view
        assert kw["dst_masks"].shape == kw["source_masks"].shape and kw["dst_masks"].sum() > 0
    with pytest.raises(ValueError, match="instance_region"):
        ObjectiveConfig(instance_region="both")


# ---- item 3: two balances -------------------------------------------------------------------


def test_authors_balance_sums_the_four_directed_means():
    value = torch.arange(4.0).repeat_interleave(2)[:, None, None, None].expand(8, 1, H, W)  # view blocks 0..3
    weight = torch.ones(8, 1, H, W)
    weight[0] = 0  # one view of the first block is empty: its block's mean is its other view's
    assert float(_sum_of_view_means(value, weight)) == pytest.approx(0 + 1 + 2 + 3)


def test_authors_photometric_error_halves_ssim():
    g = torch.Generator().manual_seed(2)
    a, b = torch.rand(1, 3, H, W, generator=g), torch.rand(1, 3, H, W, generator=g)
    l1 = (a - b).abs().mean(1, keepdim=True)
    dissim = (1 - ssim(a, b)).mean(1, keepdim=True)
    halved = ((1 - ssim(a, b)) / 2).clamp(0, 1).mean(1, keepdim=True)
    torch.testing.assert_close(photometric_error(a, b), 0.15 * l1 + 0.85 * dissim)
    torch.testing.assert_close(photometric_error(a, b, halve_ssim=True), 0.15 * l1 + 0.85 * halved)


def test_authors_photometric_error_is_the_released_codes_on_images_in_minus_one_to_one():
    # SC-SfMLearner's / Insta-DM's compute_pairwise_loss, written out: images normalised to [-1, 1],
    # |diff| clamped to [0, 1] per channel, SSIM with the same constants, 0.15 / 0.85, mean over channels.
    g = torch.Generator().manual_seed(4)
    a = torch.rand(1, 3, H, W, generator=g)
    b = (a + 0.05 * torch.randn(1, 3, H, W, generator=g)).clamp(0, 1)  # a near reconstruction
    x, y = 2 * a - 1, 2 * b - 1
    released = (0.15 * (x - y).abs().clamp(0, 1) + 0.85 * ((1 - ssim(x, y)) / 2).clamp(0, 1)).mean(1, keepdim=True)
    torch.testing.assert_close(photometric_error(x, y, halve_ssim=True, max_l1=1.0), released)
    assert float(released.mean()) > 1.5 * float(photometric_error(a, b, halve_ssim=True).mean())  # the scale it had


def test_authors_balance_in_a_step_uses_l1_smoothness_over_three_frames():
    g = torch.Generator().manual_seed(3)
    B, h, w = 1, 64, 96
    batch = {
        "tgt": torch.rand(B, 3, h, w, generator=g), "refs": torch.rand(B, 2, 3, h, w, generator=g),
        "K": torch.tensor([[60.0, 0, 47.5], [0, 60, 31.5], [0, 0, 1]])[None], "tgt_masks": torch.zeros(B, 2, 0, h, w),
        "ref_masks": torch.zeros(B, 2, 0, h, w),
    }  # fmt: skip
    paper, authors = _model(instances=False), _model(instances=False, balance="authors")
    frames = torch.cat([batch["tgt"], batch["refs"][:, 0], batch["refs"][:, 1]])
    with torch.no_grad():
        depth = paper.depth_net.depth(frames)
    torch.testing.assert_close(paper(batch).terms["smoothness"], edge_aware_smoothness(depth, frames))
    expected = 3 * edge_aware_smoothness(depth, 2 * frames - 1, squared=False)  # the released code's [-1, 1] images
    torch.testing.assert_close(authors(batch).terms["smoothness"], expected)
    with pytest.raises(ValueError, match="objective"):
        ObjectiveConfig(balance="monodepth2")


# ---- item 4: L_t on the object's displacement -------------------------------------------------


def test_a_rotation_about_the_objects_centroid_costs_nothing():
    centroid = torch.tensor([0.0, 0.0, 15.0], dtype=torch.float64)
    T = yaw_about(centroid, 5.0)
    assert float(T[0, :3, 3].norm()) == pytest.approx(2 * 15 * math.sin(math.radians(2.5)), abs=1e-9)  # 1.31 m
    displacement = object_displacement(T, centroid[None])
    assert displacement.abs().max() < 1e-12
    still = torch.zeros(1, 3, dtype=torch.float64)  # the prior of an object that did not move
    valid = torch.ones(1, dtype=torch.bool)
    assert float(translation_prior_loss(displacement, still, valid)) == 0
    assert float(translation_prior_loss(T[:, :3, 3], still, valid)) > 1.3  # the pose's translation: penalised


def test_displacement_of_a_translation_is_the_translation():
    T = pose_vec_to_mat(torch.tensor([[0.3, -0.1, 1.2, 0, 0, 0]], dtype=torch.float64))
    points = torch.tensor([[2.0, 1.0, 9.0]], dtype=torch.float64)
    torch.testing.assert_close(object_displacement(T, points), T[:, :3, 3])


def test_the_prior_loss_trains_the_motion_not_the_centroid():
    motion = torch.tensor([[0.1, 0.0, 0.2, 0.0, 0.05, 0.0]], dtype=torch.float64, requires_grad=True)
    points = torch.tensor([[1.0, 0.0, 10.0]], dtype=torch.float64, requires_grad=True)
    prior = torch.tensor([[0.5, 0.0, 0.5]], dtype=torch.float64)
    loss = translation_prior_loss(object_displacement(pose_vec_to_mat(motion), points), prior, torch.ones(1, dtype=bool))
    loss.sum().backward()
    assert motion.grad.abs().sum() > 0 and points.grad is None


# ---- item 5: the encoder's start -------------------------------------------------------------


def test_pretrained_auto_takes_the_cached_file_or_says_it_starts_from_scratch(tmp_path, monkeypatch, caplog):
    from insta_dm.config import resolve_init
    from insta_dm.models import imagenet_weights_file

    monkeypatch.setenv("TORCH_HOME", str(tmp_path))  # torch.hub.get_dir() follows it
    path = imagenet_weights_file()
    assert tmp_path in path.parents
    with caplog.at_level(logging.WARNING, logger="insta_dm.config"):
        assert resolve_init("auto") == (None, "random (no ImageNet weights file)")
    assert [r.getMessage() for r in caplog.records if str(path) in r.getMessage() and "scratch" in r.getMessage()]
    path.parent.mkdir(parents=True)
    import torchvision

    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    assert resolve_init("auto") == (str(path), f"imagenet: {path}")
    assert build_depth_net(pretrained=resolve_init("auto")[0]) is not None  # the file loads
    assert resolve_init("none") == (None, "random") and resolve_init(None) == (None, "random")
    assert resolve_init("auto", arch="dispresnet") == (None, "random")


def test_train_command_offers_the_new_options():
    from insta_dm.cli import main

    result = CliRunner().invoke(main, ["train", "--help"])
    assert result.exit_code == 0
    for option in ("--objective", "--auto-mask / --no-auto-mask", "--forward-mask / --no-forward-mask", "--threads"):
        assert option in result.output
    assert "paper|authors" in result.output.replace("\n", "")


def test_depth_range_reaches_the_depth_net():
    from insta_dm.config import TrainConfig, build_model

    cfg = TrainConfig(data="-", output="-", height=64, width=96, min_depth=0.01, max_depth=50.0, pretrained="none")
    net = build_model(cfg).depth_net
    assert (net.min_depth, net.max_depth) == (0.01, 50.0)
    assert TrainConfig.from_dict(cfg.to_dict()).min_depth == 0.01
    old = {k: v for k, v in cfg.to_dict().items() if k not in ("min_depth", "max_depth")}
    assert TrainConfig.from_dict(old).min_depth == 0.1  # a run from before the option: DepthNet's old range
    assert TrainConfig(data="-", output="-").min_depth == 0.01


def test_pose_nets_learn_at_their_own_rate_and_older_runs_keep_two_groups():
    from insta_dm.config import TrainConfig, build_model
    from insta_dm.train import _optimizer

    cfg = TrainConfig(data="-", output="-", height=64, width=96, lr=1e-4, pretrained="none")
    model = build_model(cfg)
    groups = _optimizer(model, cfg).param_groups
    assert [g["lr"] for g in groups] == pytest.approx([1e-4, 1e-3, 1e-5])  # DepthNet, Pose-Nets x10, p_h
    poses = [*model.ego_pose_net.parameters(), *model.obj_pose_net.parameters()]
    assert [id(p) for p in groups[1]["params"]] == [id(p) for p in poses]
    assert [id(p) for p in groups[0]["params"]] == [id(p) for p in model.depth_net.parameters()]
    # A run from before the option trained the Pose-Nets in DepthNet's group: its optimizer state fits.
    old = TrainConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "pose_lr_scale"})
    assert old.pose_lr_scale == 1
    groups = _optimizer(model, old).param_groups
    assert [len(g["params"]) for g in groups] == [len(list(model.parameters())) - 1, 1]


# ---- monodepth2's minimum reprojection ----------------------------------------------------------


def test_better_source_keeps_each_target_pixel_in_the_view_that_reconstructs_it_better():
    from insta_dm.model import better_source

    low, high = torch.full((1, 1, H, W), 0.1), torch.full((1, 1, H, W), 0.5)
    left = torch.zeros(1, 1, H, W, dtype=torch.bool)
    left[..., : W // 2] = True
    from_prev = torch.where(left, low, high)  # the previous frame reconstructs the left half better
    from_next = torch.where(left, high, low)
    error = torch.cat([from_prev, high, from_next, high])
    mask = torch.ones(4, 1, H, W)
    mask[0, :, 0] = 0  # the previous frame does not reach the top row
    kept = better_source(error, mask)
    expected_prev = left.float()
    expected_prev[..., 0, :] = 0
    assert torch.equal(kept[0], expected_prev[0])
    assert torch.equal(kept[2], 1 - expected_prev[0])  # the rest, top row included, from the next frame
    assert torch.equal(kept[[1, 3]], mask[[1, 3]])  # the views into the neighbours are whole
    assert (kept[0] * kept[2]).sum() == 0  # one owner a pixel
    with pytest.raises(ValueError, match="multiple of 4"):
        better_source(error[:3], mask[:3])


class _Still(torch.nn.Module):
    """Constant depth, or (as a Pose-Net) no motion."""

    def depth(self, image):
        return torch.full_like(image[:, :1], 5.0)

    def forward(self, first, second):
        return first.new_zeros(first.shape[0], 6)


def test_min_reprojection_takes_the_target_from_the_neighbour_that_sees_it():
    g = torch.Generator().manual_seed(0)
    tgt = torch.rand(1, 3, 32, 32, generator=g)
    noise = torch.rand(1, 3, 32, 32, generator=g)  # a still camera whose next frame is covered up
    batch = {
        "tgt": tgt, "refs": torch.stack([tgt, noise], 1),
        "K": torch.tensor([[[20.0, 0, 16], [0, 20, 16], [0, 0, 1]]]),
        "tgt_masks": torch.zeros(1, 2, 0, 32, 32), "ref_masks": torch.zeros(1, 2, 0, 32, 32),
    }  # fmt: skip
    losses = {}
    for on in (False, True):
        config = ObjectiveConfig(instances=False, forward_mask=False, min_reprojection=on)
        model = InstaDM(_Still(), _Still(), _Still(), config)
        losses[on] = float(model(batch).terms["photometric"])
    # Without it the target's view from the covered frame counts in full; with it only the view into
    # that frame does (the target's pixels all come from the previous frame, which matches exactly).
    assert losses[True] < 0.75 * losses[False]
    assert losses[True] > 0

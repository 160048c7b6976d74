"""The Insta-DM objective with the real networks on small snippets: known answers, finiteness, gradients."""

from __future__ import annotations

import pytest
import torch

from insta_dm.model import TERMS, InstaDM, LossWeights, ObjectiveConfig
from insta_dm.models import build_depth_net, build_pose_net

H, W, N = 64, 96, 3


def _model(**config) -> InstaDM:
    torch.manual_seed(0)
    return InstaDM(build_depth_net(), build_pose_net(), build_pose_net(), ObjectiveConfig(**config))


def _batch(B: int = 2, *, masks: torch.Tensor | None = None, same: bool = False) -> dict:
    g = torch.Generator().manual_seed(1)
    tgt = torch.rand(B, 3, H, W, generator=g)
    refs = tgt[:, None].repeat(1, 2, 1, 1, 1) if same else torch.rand(B, 2, 3, H, W, generator=g)
    if masks is None:
        masks = torch.zeros(B, 2, N, H, W)
        masks[:, :, 0, 20:40, 10:40] = 1
        masks[:, :, 1, 30:50, 60:70] = 1
    K = torch.tensor([[60.0, 0, (W - 1) / 2], [0, 60, (H - 1) / 2], [0, 0, 1]])
    return {"tgt": tgt, "refs": refs, "K": K.expand(B, 3, 3).clone(), "tgt_masks": masks, "ref_masks": masks.clone()}


def _still(net: torch.nn.Module) -> torch.nn.Module:
    """A pose network whose output layer is zero: every motion is the identity."""
    last = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)][-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    return net


def test_identical_frames_and_no_motion_cost_nothing():
    model = _model(auto_mask=False)  # the auto-mask would drop every pixel: the unwarped source is as good
    _still(model.ego_pose_net)
    _still(model.obj_pose_net)
    out = model(_batch(same=True))
    assert out.terms["photometric"] < 1e-6
    assert out.terms["geometric"] < 1e-6
    assert out.terms["valid_fraction"] > 0.9


@pytest.mark.parametrize("object_height", ["fitted", "learned"])
def test_gradients_reach_all_three_networks_and_the_learned_height_prior(object_height):
    model = _model(object_height=object_height)
    out = model(_batch())
    out.loss.backward()
    for name in ("depth_net", "ego_pose_net", "obj_pose_net"):
        grads = [p.grad for p in getattr(model, name).parameters() if p.grad is not None]
        assert grads and sum(float(g.abs().sum()) for g in grads) > 0, name
    if object_height == "learned":
        assert model.height_prior.grad is not None and model.height_prior.grad != 0
    else:  # fitted each step: the parameter is not used
        assert model.height_prior.grad is None and out.terms["height"] > 0
    assert all(torch.isfinite(t) for t in out.terms.values())
    assert out.terms["instances"] == 2  # two instances in each of the four views


@pytest.mark.parametrize("case", ["empty", "one_pixel"])
def test_degenerate_instances_stay_finite(case):
    masks = torch.zeros(2, 2, N, H, W)
    if case == "one_pixel":
        masks[:, :, 0, 30, 40] = 1
        masks[:, :, 1, 0, 0] = 1
        masks[0, 1, 2, 63, 95] = 1
    model = _model()
    out = model(_batch(masks=masks))
    out.loss.backward()
    assert torch.isfinite(out.loss) and all(torch.isfinite(t) for t in out.terms.values())
    for p in model.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()
    if case == "empty":
        assert out.terms["translation"] == 0 and out.terms["height"] == 0 and out.terms["instances"] == 0


def test_no_instances_is_the_baseline():
    model = _model(instances=False)
    batch = _batch()
    out = model(batch)
    out.loss.backward()
    assert all(p.grad is None for p in model.obj_pose_net.parameters())
    assert out.terms["translation"] == 0 and out.terms["height"] == 0
    # The same networks with empty masks compute the same loss: the whole image is background.
    empty = _model()(_batch(masks=torch.zeros(2, 2, N, H, W)))
    torch.testing.assert_close(out.loss, empty.loss)


def test_inverse_object_warp_trains_the_same_networks():
    model = _model(object_warp="inverse")
    out = model(_batch())
    out.loss.backward()
    assert sum(float(p.grad.abs().sum()) for p in model.obj_pose_net.parameters() if p.grad is not None) > 0
    assert torch.isfinite(out.loss)


def test_the_loss_is_the_weighted_sum_of_its_terms():
    weights = LossWeights(photometric=1.0, geometric=0.5, smoothness=2.0, translation=0.25, height=4.0, stillness=3.0)
    out = _model(weights=weights)(_batch())
    expected = sum(getattr(weights, name) * out.terms[name] for name in TERMS)
    torch.testing.assert_close(out.loss.detach(), expected)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="object_warp"):
        ObjectiveConfig(object_warp="sideways")
    with pytest.raises(ValueError, match="loss weight photometric"):
        LossWeights(photometric=-1)
    with pytest.raises(ValueError, match="tgt_masks: expected shape"):
        _model()({**_batch(), "tgt_masks": torch.zeros(2, N, H, W)})

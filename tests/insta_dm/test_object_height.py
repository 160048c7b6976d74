"""L_h's object height fitted to each step's depths (``--object-height fitted``) against the paper's
learned ``p_h``: the fit is the loss's minimiser, follows the depth's scale, and pulls an object whose
depth disagrees with the others towards them."""

from __future__ import annotations

import torch
from snippets import snippet_batch

from insta_dm.losses import fitted_height_prior, height_prior_loss
from insta_dm.model import InstaDM, ObjectiveConfig
from insta_dm.models import build_depth_net, build_pose_net


def _cars(depths: list[float], heights: list[int], size: int = 48):
    """One image of boxes ``heights[k]`` rows high at ``depths[k]``, background at 20."""
    depth = torch.full((1, 1, size, size), 20.0)
    masks = torch.zeros(1, len(depths), size, size)
    for k, (d, h) in enumerate(zip(depths, heights)):
        masks[0, k, 2 : 2 + h, 10 * k + 1 : 10 * k + 8] = 1
        depth[0, 0, 2 : 2 + h, 10 * k + 1 : 10 * k + 8] = d
    return depth, masks, torch.tensor([40.0])


def test_the_fit_is_the_height_that_minimises_the_loss():
    g = torch.Generator().manual_seed(0)
    depth = torch.rand(2, 1, 16, 20, generator=g) + 1
    masks = (torch.rand(2, 3, 16, 20, generator=g) > 0.7).float()
    fy = torch.tensor([10.0, 12.0])
    fitted = fitted_height_prior(depth, masks, fy)
    grid = torch.linspace(0.01, 5, 4000)
    best = min(float(height_prior_loss(depth, masks, fy, p)) for p in grid)
    assert float(height_prior_loss(depth, masks, fy, fitted)) <= best + 1e-6
    assert fitted_height_prior(depth, masks[:, :0], fy) is None


def test_the_fit_follows_the_depth_scale_and_a_fixed_height_does_not():
    # Three cars 1.5 units high (at depth d a car h rows high has height d h / f_y).
    depth, masks, fy = _cars([10.0, 15.0, 30.0], [6, 4, 2])
    fitted = fitted_height_prior(depth, masks, fy)
    assert abs(float(fitted) - 1.5) < 1e-5
    for scale in (0.01, 7.0):  # the same scene in another depth unit
        refit = fitted_height_prior(depth * scale, masks, fy)
        assert abs(float(refit) - 1.5 * scale) < 1e-5 * scale
        assert float(height_prior_loss(depth * scale, masks, fy, refit)) < 1e-6
        assert float(height_prior_loss(depth * scale, masks, fy, fitted)) > 0.1  # p_h left at the old scale


def test_an_object_at_the_wrong_depth_is_pulled_towards_the_height_the_others_agree_on():
    depth, masks, fy = _cars([10.0, 15.0, 30.0, 50.0], [6, 4, 2, 6])  # the last is 5x too far
    depth.requires_grad_(True)
    height_prior_loss(depth, masks, fy, fitted_height_prior(depth, masks, fy)).backward()
    on = lambda k: depth.grad[0, 0][masks[0, k] > 0]  # noqa: E731
    assert (on(3) > 0).all()  # lowering its depth lowers the loss
    assert all(on(k).abs().max() < on(3).min() for k in range(3))  # the agreeing ones barely move


def test_a_training_step_logs_the_height_it_used():
    batch = snippet_batch(64, 96, [(30, 50, 10, 30), (35, 45, 50, 70)])
    for mode in ("learned", "fitted"):
        torch.manual_seed(0)
        model = InstaDM(build_depth_net(), build_pose_net(), build_pose_net(), ObjectiveConfig(object_height=mode))
        out = model(batch)
        used = float(out.terms["height_prior"])
        if mode == "learned":
            assert used == float(model.height_prior.detach())
        else:  # the network's depths at initialisation are ~0.02, not the 0.02-unit object height
            depth = model.depth_net.depth(torch.cat([batch["tgt"], batch["refs"][:, 0], batch["refs"][:, 1]]))
            assert used != float(model.height_prior.detach())
            assert 0.1 * float(depth.median()) < used < 10 * float(depth.median())
        assert out.terms["height"] > 0


def test_the_fit_is_the_default_and_runs_from_before_it_resume_with_the_learned_height():
    from insta_dm.config import TrainConfig

    cfg = TrainConfig(data="-", output="-")
    assert cfg.objective.object_height == "fitted"
    values = cfg.to_dict()
    values["objective"] = {k: v for k, v in values["objective"].items() if k != "object_height"}
    assert TrainConfig.from_dict(values).objective.object_height == "learned"
    assert TrainConfig.from_dict(cfg.to_dict()).objective.object_height == "fitted"

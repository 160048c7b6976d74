"""The stillness prior L_m (``--stillness-weight``): an object's own motion, as the distance it moves
its centroid over the centroid's distance, so that a parked car's parallax is left to the camera."""

from __future__ import annotations

import pytest
import torch
from snippets import snippet_batch, yaw_about

from insta_dm.geometry import pose_vec_to_mat
from insta_dm.losses import object_displacement, stillness_loss
from insta_dm.model import InstaDM, LossWeights, ObjectiveConfig
from insta_dm.models import build_depth_net, build_pose_net

VALID = torch.ones(1, dtype=torch.bool)


def test_a_translation_costs_its_length_over_the_distance():
    T = pose_vec_to_mat(torch.tensor([[0.6, 0.0, 0.8, 0, 0, 0]], dtype=torch.float64))  # |t| = 1 m
    centroid = torch.tensor([[3.0, 0.0, 4.0]], dtype=torch.float64)  # 5 m away
    loss = stillness_loss(object_displacement(T, centroid), centroid, VALID)
    assert float(loss) == pytest.approx(1 / 5, abs=1e-12)


def test_a_rotation_about_the_centroid_and_no_motion_cost_nothing():
    centroid = torch.tensor([[1.0, 0.5, 15.0]], dtype=torch.float64)
    turned = yaw_about(centroid[0], 5.0)  # its translation column is 1.3 m long
    assert float(stillness_loss(object_displacement(turned, centroid), centroid, VALID)) == pytest.approx(0, abs=1e-12)
    identity = torch.eye(4, dtype=torch.float64)[None]
    assert float(stillness_loss(object_displacement(identity, centroid), centroid, VALID)) == 0


def test_it_does_not_depend_on_the_depths_scale():
    motion = torch.tensor([[0.2, -0.1, 0.5, 0.01, 0.03, 0.0]], dtype=torch.float64)
    centroid = torch.tensor([[2.0, 1.0, 9.0]], dtype=torch.float64)
    T = pose_vec_to_mat(motion)
    scaled = T.clone()
    scaled[:, :3, 3] *= 7  # the same motion in a depth unit 7x smaller
    first = stillness_loss(object_displacement(T, centroid), centroid, VALID)
    second = stillness_loss(object_displacement(scaled, 7 * centroid), 7 * centroid, VALID)
    torch.testing.assert_close(first, second)


def test_it_trains_the_motion_only_and_skips_unknown_centroids():
    motion = torch.tensor([[0.1, 0.0, 0.2, 0.0, 0.05, 0.0]] * 2, dtype=torch.float64, requires_grad=True)
    points = torch.tensor([[1.0, 0.0, 10.0], [0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    valid = torch.tensor([True, False])
    loss = stillness_loss(object_displacement(pose_vec_to_mat(motion), points), points, valid)
    assert float(loss[1]) == 0 and float(loss[0]) > 0
    loss.sum().backward()
    assert motion.grad[0].abs().sum() > 0 and motion.grad[1].abs().sum() == 0 and points.grad is None


def test_in_a_step_it_reaches_obj_posenet_and_nothing_else():
    batch = snippet_batch(32, 64, [(8, 20, 6, 22), (14, 28, 30, 50)])
    torch.manual_seed(0)
    model = InstaDM(
        build_depth_net(), build_pose_net(), build_pose_net(),
        ObjectiveConfig(weights=LossWeights(**{name: 0.0 for name in ("photometric", "geometric", "smoothness",
                                                                       "translation", "height")}, stillness=1.0)),
    )  # fmt: skip
    out = model(batch)
    assert float(out.terms["stillness"]) > 0
    torch.testing.assert_close(out.loss.detach(), out.terms["stillness"])
    out.loss.backward()
    grads = {
        name: sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)
        for name, net in (("depth", model.depth_net), ("ego", model.ego_pose_net), ("obj", model.obj_pose_net))
    }
    assert grads["obj"] > 0 and grads["depth"] == 0 and grads["ego"] == 0


def test_without_instances_there_is_nothing_to_keep_still():
    torch.manual_seed(0)
    model = InstaDM(build_depth_net(), build_pose_net(), build_pose_net(), ObjectiveConfig(instances=False))
    assert float(model(snippet_batch(32, 64, [(8, 20, 6, 22)])).terms["stillness"]) == 0


def test_on_by_default_and_off_for_runs_written_before_it():
    from insta_dm.config import TrainConfig

    assert LossWeights().stillness == 1.0
    old = TrainConfig(data="d", output="o").to_dict()
    del old["objective"]["weights"]["stillness"]
    assert TrainConfig.from_dict(old).objective.weights.stillness == 0.0
    assert TrainConfig.from_dict(TrainConfig(data="d", output="o").to_dict()).objective.weights.stillness == 1.0

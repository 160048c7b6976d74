"""monodepth2's multi-scale training as an option (``--scales``): DepthNet's coarser disparity heads,
and the objective as the mean over scales of the single-scale objective."""

from __future__ import annotations

import pytest
import torch
from click.testing import CliRunner
from snippets import snippet_batch
from torch import nn

from insta_dm.model import InstaDM, ObjectiveConfig
from insta_dm.models import build_depth_net, build_pose_net
from insta_dm.settings import TERMS


def test_depth_net_gives_every_scale_at_full_size_and_the_finest_is_its_depth():
    torch.manual_seed(0)
    net = build_depth_net(scales=4).eval()
    image = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        depths = net.depths(image)
        finest = net.depth(image)
    assert net.scales == 4 and len(depths) == 4
    assert all(d.shape == (2, 1, 64, 96) for d in depths)
    torch.testing.assert_close(depths[0], finest)
    assert all(((d > net.min_depth) & (d < net.max_depth)).all() for d in depths)
    # the coarse maps are upsampled stride-2^s maps: smoother than the finest one from the same features
    assert not torch.allclose(depths[1], depths[0])


def test_coarser_heads_add_parameters_only_when_asked_so_single_scale_checkpoints_still_load():
    single, multi = build_depth_net(), build_depth_net(scales=3)
    extra = set(multi.state_dict()) - set(single.state_dict())
    assert extra and all(k.startswith("decoder.coarse_heads.") for k in extra)
    assert set(single.state_dict()) <= set(multi.state_dict())
    multi.load_state_dict(single.state_dict(), strict=False)  # the shared part is the same network
    with pytest.raises(ValueError, match="scales"):
        build_depth_net(scales=5)
    with pytest.raises(ValueError, match="DispResNet"):
        build_depth_net(arch="dispresnet", scales=2)


class _Scales(nn.Module):
    """A DepthNet stand-in with fixed depth maps, one a scale."""

    def __init__(self, maps: list[torch.Tensor]):
        super().__init__()
        self.maps = maps
        self.scales = len(maps)
        self.anchor = nn.Parameter(torch.zeros(()))

    def depth(self, image):
        return self.depths(image)[0]

    def depths(self, image):
        return [m.expand(image.shape[0], 1, *image.shape[-2:]) + self.anchor for m in self.maps]


@pytest.mark.parametrize("instances", [False, True])
def test_the_terms_are_the_mean_over_scales_of_each_scale_alone(instances):
    g = torch.Generator().manual_seed(1)
    maps = [2 + 8 * torch.rand(1, 1, 32, 48, generator=g) for _ in range(3)]
    torch.manual_seed(0)
    ego, obj = build_pose_net(), build_pose_net()
    batch = snippet_batch(32, 48, [(10, 20, 10, 30)], focal=30.0)
    multi = InstaDM(_Scales(maps), ego, obj, ObjectiveConfig(instances=instances, scales=3))(batch).terms
    singles = [InstaDM(_Scales([m]), ego, obj, ObjectiveConfig(instances=instances))(batch).terms for m in maps]
    for name in TERMS:
        expected = sum(s[name] for s in singles) / 3
        torch.testing.assert_close(multi[name], expected, rtol=1e-5, atol=1e-7, msg=name)
    assert len({round(float(s["photometric"]), 6) for s in singles}) == 3  # the scales do differ


def test_object_motions_are_estimated_once_and_every_head_learns():
    torch.manual_seed(0)
    model = InstaDM(build_depth_net(scales=4), build_pose_net(), build_pose_net(), ObjectiveConfig(scales=4))
    calls = []
    model.obj_pose_net.register_forward_hook(lambda *_: calls.append(1))
    batch = snippet_batch(32, 48, [(10, 20, 10, 30)], focal=30.0)
    batch = {k: v if k == "K" else torch.nn.functional.interpolate(v.flatten(0, -4), (64, 96)).unflatten(0, v.shape[:-3])
             for k, v in batch.items()}  # fmt: skip
    batch["K"] = batch["K"] * torch.tensor([[2.0], [2.0], [1.0]])
    out = model(batch)
    assert len(calls) == 1 and out.terms["instances"] > 0
    out.loss.backward()
    for head in [model.depth_net.decoder.head, *model.depth_net.decoder.coarse_heads]:
        assert head[1].weight.grad.abs().sum() > 0


def test_a_mismatched_network_and_the_command_line_say_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="build it with scales=4"):
        InstaDM(build_depth_net(), build_pose_net(), build_pose_net(), ObjectiveConfig(scales=4))
    with pytest.raises(ValueError, match="scales"):
        ObjectiveConfig(scales=0)
    from insta_dm.cli import main

    for args, message in (
        (["--scales", "5"], "scales"),
        (["--scales", "2", "--arch", "dispresnet"], "--arch resnet18"),
    ):
        result = CliRunner().invoke(main, ["train", "--data", str(tmp_path), "--output", str(tmp_path / "o"), *args])
        assert result.exit_code != 0 and message in result.output, result.output
        assert "Traceback" not in result.output

"""DepthNet (ResNet-18 U-Net, DispResNet) and PoseNet: output contracts, weights loading, gradients."""

from __future__ import annotations

import pytest
import torch
import torchvision

from insta_dm.geometry import pose_vec_to_mat, rotation_to_euler
from insta_dm.models import ARCHS, DepthNet, ResNetEncoder, build_depth_net, build_pose_net, imagenet_weights_file


@pytest.fixture(scope="module", params=ARCHS)
def depth_net(request) -> DepthNet:
    torch.manual_seed(0)
    return build_depth_net(arch=request.param, min_depth=0.5, max_depth=20.0)


def _resnet18_state(**kwargs) -> dict[str, torch.Tensor]:
    torch.manual_seed(1)
    return torchvision.models.resnet18(weights=None, **kwargs).state_dict()


class TestDepthNet:
    @pytest.mark.parametrize("size", [(32, 32), (64, 96), (32, 160)])
    def test_disparity_and_depth_shapes_and_ranges(self, depth_net, size):
        image = torch.rand(2, 3, *size)
        with torch.no_grad():
            disp = depth_net(image)
            depth = depth_net.depth(image)
        assert disp.shape == depth.shape == (2, 1, *size)
        assert (disp >= 1 / 20.0).all() and (disp <= 1 / 0.5).all()
        assert (depth >= 0.5).all() and (depth <= 20.0).all()
        torch.testing.assert_close(depth, 1 / disp)

    def test_saturated_logits_reach_the_range_ends(self):
        net = build_depth_net(min_depth=0.5, max_depth=20.0)
        head = net.decoder.head[-1]
        image = torch.rand(1, 3, 32, 64)
        with torch.no_grad():
            for bias, expected in ((50.0, 0.5), (-50.0, 20.0)):
                head.weight.zero_()
                head.bias.fill_(bias)
                torch.testing.assert_close(net.depth(image), torch.full((1, 1, 32, 64), expected))

    @pytest.mark.parametrize("size", [(33, 64), (64, 48), (250, 832)])
    def test_size_not_divisible_by_32_is_an_error(self, depth_net, size):
        with pytest.raises(ValueError, match=rf"divisible by 32, got {size[0]}x{size[1]}"):
            depth_net(torch.rand(1, 3, *size))

    def test_bad_shape_is_an_error(self, depth_net):
        with pytest.raises(ValueError, match=r"image: expected shape \[B, 3, H, W\], got \[1, 1, 32, 32\]"):
            depth_net(torch.rand(1, 1, 32, 32))

    def test_gradients_reach_every_parameter(self, depth_net):
        depth_net.train()
        depth_net.zero_grad()
        depth_net(torch.rand(2, 3, 64, 64)).mean().backward()
        dead = [n for n, p in depth_net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
        assert dead == []

    def test_eval_forward_is_deterministic_and_per_sample(self, depth_net):
        depth_net.eval()
        image = torch.rand(3, 3, 32, 64)
        with torch.no_grad():
            first, again, alone = depth_net(image), depth_net(image), depth_net(image[1:2])
        assert torch.equal(first, again)
        torch.testing.assert_close(alone, first[1:2], rtol=1e-5, atol=1e-6)

    @pytest.mark.parametrize(
        ("kwargs", "message"),
        [
            ({"arch": "resnet50"}, r"arch: expected one of \('resnet18', 'dispresnet'\), got 'resnet50'"),
            ({"min_depth": 10.0, "max_depth": 1.0}, "0 < min_depth < max_depth"),
            ({"min_depth": 0.0}, "0 < min_depth < max_depth"),
            ({"arch": "dispresnet", "pretrained": "imagenet"}, "DispResNet has no ImageNet weights"),
        ],
    )
    def test_bad_options_are_errors(self, kwargs, message):
        with pytest.raises(ValueError, match=message):
            build_depth_net(**kwargs)


class TestImageNetWeights:
    def test_state_dict_file_sets_the_encoder_weights_exactly(self, tmp_path):
        state = _resnet18_state()
        torch.save(state, tmp_path / "resnet18.pth")
        net = build_depth_net(pretrained=tmp_path / "resnet18.pth")
        loaded = net.encoder.state_dict()
        assert set(loaded) == {k for k in state if not k.startswith("fc.")}
        for key, value in loaded.items():
            assert torch.equal(value, state[key]), key
        # A fresh encoder differs: the file, not the seed, set the weights.
        assert not torch.equal(ResNetEncoder().conv1.weight, state["conv1.weight"])

    def test_encoder_computes_torchvision_features_of_the_imagenet_normalised_image(self, tmp_path):
        resnet = torchvision.models.resnet18(weights=None).eval()
        torch.save(resnet.state_dict(), tmp_path / "resnet18.pth")
        net = build_depth_net(pretrained=tmp_path / "resnet18.pth").eval()
        image = torch.rand(2, 3, 64, 96)
        normalised = torchvision.transforms.functional.normalize(image, [0.485, 0.456, 0.406], [0.229, 0.224, 0.225])
        with torch.no_grad():
            expected = torch.nn.Sequential(*list(resnet.children())[:-2])(normalised)  # up to layer4
            torch.testing.assert_close(net.encoder(image)[-1], expected)

    def test_a_file_without_batch_norm_counters_loads(self, tmp_path):
        # torchvision's resnet18-f37072fd.pth predates num_batches_tracked.
        state = {k: v for k, v in _resnet18_state().items() if not k.endswith("num_batches_tracked")}
        torch.save(state, tmp_path / "old.pth")
        net = build_depth_net(pretrained=str(tmp_path / "old.pth"))
        assert torch.equal(net.encoder.layer4[1].bn2.running_var, state["layer4.1.bn2.running_var"])

    def test_imagenet_reads_the_torchvision_cache(self, tmp_path, monkeypatch):
        monkeypatch.setenv("TORCH_HOME", str(tmp_path))
        path = imagenet_weights_file()
        assert path == tmp_path / "hub" / "checkpoints" / "resnet18-f37072fd.pth"
        with pytest.raises(
            FileNotFoundError, match=r"put resnet18-f37072fd\.pth in .*never downloaded \(the file is https://"
        ):
            build_depth_net(pretrained="imagenet")
        path.parent.mkdir(parents=True)
        state = _resnet18_state()
        torch.save(state, path)
        net = build_depth_net(pretrained="imagenet")
        assert torch.equal(net.encoder.conv1.weight, state["conv1.weight"])

    def test_missing_file_says_where_to_put_it(self, tmp_path):
        with pytest.raises(FileNotFoundError, match=rf"weights file {tmp_path}/nope\.pth does not exist"):
            build_depth_net(pretrained=tmp_path / "nope.pth")

    def test_mismatched_keys_and_shapes_are_errors(self, tmp_path):
        state = _resnet18_state()
        del state["layer2.0.conv1.weight"]
        state["extra.weight"] = torch.zeros(1)
        state["conv1.weight"] = torch.zeros(64, 6, 7, 7)
        torch.save(state, tmp_path / "bad.pth")
        with pytest.raises(ValueError) as info:
            build_depth_net(pretrained=tmp_path / "bad.pth")
        message = str(info.value)
        assert message.startswith(f"{tmp_path / 'bad.pth'}: not the weights of this torchvision ResNet-18 model")
        assert "entries missing, e.g. 'layer2.0.conv1.weight'" in message
        assert "1 unknown entries, e.g. 'extra.weight'" in message
        assert "conv1.weight (64, 6, 7, 7) instead of (64, 3, 7, 7)" in message

    def test_another_architecture_is_an_error(self, tmp_path):
        torch.save(torchvision.models.resnet18(weights=None, num_classes=10).state_dict(), tmp_path / "r.pth")
        build_depth_net(pretrained=tmp_path / "r.pth")  # a different classifier does not matter
        torch.save(torchvision.models.squeezenet1_1(weights=None).state_dict(), tmp_path / "squeeze.pth")
        with pytest.raises(
            ValueError,
            match=r"squeeze.pth: not the weights of this torchvision ResNet-18 model \(\d+ of its \d+ entries missing",
        ):
            build_depth_net(pretrained=tmp_path / "squeeze.pth")

    @pytest.mark.parametrize(
        ("content", "message"),
        [
            (b"not a checkpoint", "torch can load safely .*not a file torch.save wrote"),
            (None, "expected a torchvision ResNet-18 state_dict"),
        ],
    )
    def test_files_that_are_not_state_dicts_are_errors(self, tmp_path, content, message):
        path = tmp_path / "weights.pth"
        if content is None:
            torch.save([torch.zeros(1)], path)
        else:
            path.write_bytes(content)
        with pytest.raises(ValueError, match=message):
            build_depth_net(pretrained=path)


class TestPoseNet:
    @pytest.mark.parametrize("size", [(32, 32), (37, 101), (256, 832)])
    def test_shape(self, size):
        net = build_pose_net().eval()
        with torch.no_grad():
            out = net(torch.rand(2, 3, *size), torch.rand(2, 3, *size))
        assert out.shape == (2, 6) and out.isfinite().all()

    def test_out_scale_scales_the_output(self):
        small, large = build_pose_net(out_scale=0.01), build_pose_net(out_scale=0.05)
        large.load_state_dict(small.state_dict())
        a, b = torch.rand(2, 1, 3, 32, 48)
        with torch.no_grad():
            torch.testing.assert_close(large(a, b), 5 * small(a, b))
            assert small(a, b).abs().max() < 0.05  # a fresh network predicts small motions

    def test_ego_and_object_nets_have_separate_weights(self):
        ego, obj = build_pose_net(), build_pose_net()
        assert not torch.equal(ego.head.weight, obj.head.weight)
        assert {p.data_ptr() for p in ego.parameters()}.isdisjoint(p.data_ptr() for p in obj.parameters())

    def test_the_network_has_seven_stride_2_convolutions(self):
        convs = [m for m in build_pose_net().features if isinstance(m, torch.nn.Conv2d)]
        assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [
            (16, 7, 2), (32, 5, 2), (64, 3, 2), (128, 3, 2), (256, 3, 2), (256, 3, 2), (256, 3, 2)
        ]  # fmt: skip

    def test_output_is_a_pose_vector_for_pose_vec_to_mat(self):
        net = build_pose_net(out_scale=1.0)  # motions large enough to exercise the rotation
        first, second = torch.rand(2, 3, 3, 64, 64)
        pose = net(first, second)
        T = pose_vec_to_mat(pose)
        assert T.shape == (3, 4, 4)
        torch.testing.assert_close(T[:, :3, 3], pose[:, :3])
        torch.testing.assert_close(rotation_to_euler(T[:, :3, :3]), pose[:, 3:])
        T.sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())

    def test_first_and_second_must_match(self):
        net = build_pose_net()
        with pytest.raises(ValueError, match=r"second: expected shape \[B, 3, H, W\] with B=2, H=32, W=32"):
            net(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 64))

    def test_eval_forward_is_deterministic(self):
        net = build_pose_net().eval()
        a, b = torch.rand(2, 2, 3, 32, 32)
        with torch.no_grad():
            assert torch.equal(net(a, b), net(a, b))
            torch.testing.assert_close(net(a[:1], b[:1]), net(a, b)[:1])

    @pytest.mark.parametrize("out_scale", [0.0, -1.0, float("nan")])
    def test_bad_out_scale_is_an_error(self, out_scale):
        with pytest.raises(ValueError, match="out_scale: expected a positive number"):
            build_pose_net(out_scale=out_scale)

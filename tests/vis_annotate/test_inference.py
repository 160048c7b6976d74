"""Where the models run: device names, precision, inference mode and the frames' way to the device."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vis_annotate.models.inference import Runtime, check_device_name

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
without_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the errors of a machine without CUDA")


@pytest.mark.parametrize("name", ["auto", "cpu", "cuda", "cuda:1"])
def test_device_names(name):
    check_device_name(name)


@pytest.mark.parametrize("name", ["gpu", "cuda:", "cuda:x", "mps", "", "CPU"])
def test_unknown_device_names_are_errors(name):
    with pytest.raises(ValueError, match="--device must be auto, cpu, cuda or cuda:N"):
        check_device_name(name)


def test_auto_is_cuda_when_torch_sees_it_else_the_cpu():
    runtime = Runtime.resolve("auto")
    assert runtime.device.type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert runtime.precision == "fp32" and runtime.dtype == torch.float32


@without_cuda
def test_cuda_without_a_device_is_an_error_not_the_cpu():
    with pytest.raises(ValueError, match="--device cuda: torch sees 0 CUDA device"):
        Runtime.resolve("cuda")
    with pytest.raises(ValueError, match="fp16 runs on CUDA only"):
        Runtime.resolve("auto", "fp16")


def test_fp16_on_the_cpu_and_unknown_precisions_are_errors():
    with pytest.raises(ValueError, match="fp16 runs on CUDA only"):
        Runtime.resolve("cpu", "fp16")
    with pytest.raises(ValueError, match="--precision must be one of"):
        Runtime.resolve("cpu", "bf16")


def test_inference_on_the_cpu_has_no_autograd_and_no_autocast():
    runtime = Runtime.resolve("cpu")
    x = torch.ones(2, requires_grad=True)
    with runtime.inference():
        assert torch.is_inference_mode_enabled()
        assert not torch.is_autocast_enabled("cpu") and not torch.is_autocast_enabled("cuda")
        assert not (x * 2).requires_grad
    assert runtime.describe() == {"device": "cpu", "dtype": "float32"}


def test_frames_go_to_the_device_as_floats_in_0_1():
    rgb = np.random.default_rng(0).integers(0, 256, (2, 5, 7, 3), dtype=np.uint8)
    images = Runtime.resolve("cpu").images(list(rgb))
    assert images.shape == (2, 3, 5, 7) and images.dtype == torch.float32 and images.is_contiguous()
    np.testing.assert_allclose(images.numpy(), rgb.transpose(0, 3, 1, 2) / 255.0, rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match=r"of one size, got shapes \[\(5, 7, 3\), \(5, 8, 3\)\]"):
        Runtime.resolve("cpu").images([rgb[0], np.zeros((5, 8, 3), np.uint8)])


@needs_cuda
def test_fp16_on_cuda_runs_convolutions_in_float16():
    runtime = Runtime.resolve("cuda", "fp16")
    conv = torch.nn.Conv2d(3, 4, 3).to(runtime.device)
    images = runtime.images([np.zeros((8, 8, 3), np.uint8)])
    assert images.device.type == "cuda" and images.dtype == torch.float32
    with runtime.inference():
        assert torch.is_autocast_enabled("cuda")
        assert conv(images).dtype == torch.float16
    record = runtime.describe()
    assert record["dtype"] == "float16" and record["device"].startswith("cuda") and record["device_name"]
    assert record["tf32_convolutions"] is False

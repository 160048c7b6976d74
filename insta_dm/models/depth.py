"""DepthNet: one image in, one full-resolution disparity map out (the paper trains single-scale;
monodepth2's multi-scale training adds disparity heads at strides 2, 4 and 8, :meth:`DepthNet.depths`).

Two architectures share one output contract (:class:`DepthNet`): ``"resnet18"``, a ResNet-18
encoder with a U-Net decoder (the paper's best rows), and ``"dispresnet"``
(:mod:`insta_dm.models.dispresnet`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from insta_dm.models.dispresnet import DispResNetDecoder, DispResNetEncoder
from insta_dm.models.resnet import ResNetEncoder, load_encoder_weights
from insta_dm.settings import ARCHS, MAX_SCALES
from insta_dm.shapes import check_shape

__all__ = ["ARCHS", "MAX_SCALES", "SIZE_MULTIPLE", "DepthDecoder", "DepthNet", "build_depth_net"]

SIZE_MULTIPLE = 32
"""Input heights and widths must be multiples of this (the encoders' total stride)."""


class _Pad(nn.Module):
    """Reflection padding by one pixel; a map one pixel high or wide (a 32-pixel input at stride 32)
    has nothing to reflect and repeats its pixel, which is what reflecting it would give."""

    def forward(self, x: Tensor) -> Tensor:
        return F.pad(x, (1, 1, 1, 1), mode="reflect" if min(x.shape[-2:]) > 1 else "replicate")


def _conv_elu(in_channels: int, out_channels: int) -> nn.Sequential:
    """3x3 convolution with reflection padding, then ELU."""
    return nn.Sequential(_Pad(), nn.Conv2d(in_channels, out_channels, 3), nn.ELU())


class _UpBlock(nn.Module):
    """Convolve, upsample x2 (nearest), concatenate the encoder's skip feature, convolve again."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        self.reduce = _conv_elu(in_channels, out_channels)
        self.fuse = _conv_elu(out_channels + skip_channels, out_channels)

    def forward(self, x: Tensor, skip: Tensor | None) -> Tensor:
        """``[B, C_in, h, w]`` (and a skip ``[B, C_skip, 2h, 2w]``) -> ``[B, C_out, 2h, 2w]``."""
        x = F.interpolate(self.reduce(x), scale_factor=2, mode="nearest")
        return self.fuse(x if skip is None else torch.cat([x, skip], 1))


class DepthDecoder(nn.Module):
    """U-Net decoder for a five-level encoder (strides 2 to 32): disparity logits at full resolution.

    Each level halves the stride: a 3x3 conv + ELU, nearest upsampling, the encoder feature of
    that stride concatenated, another 3x3 conv + ELU (reflection padding throughout, against
    border artefacts), then a 3x3 conv to one channel at stride 1; with ``scales`` > 1, such a
    conv also at strides 2, ..., ``2^(scales - 1)`` (monodepth2's heads, for multi-scale training).

    Args:
        encoder_channels: channels of the encoder's features, finest (stride 2) first.
        channels: the decoder's channels at strides 1, 2, 4, 8, 16.
        scales: how many strides (from 1) get a disparity head, 1 to 4.
    """

    def __init__(
        self,
        encoder_channels: Sequence[int] = ResNetEncoder.channels,
        channels: Sequence[int] = (16, 32, 64, 128, 256),
        *,
        scales: int = 1,
    ) -> None:
        super().__init__()
        if len(encoder_channels) != len(channels):
            raise ValueError(
                f"encoder_channels: expected {len(channels)} levels, one per decoder level, got {len(encoder_channels)}"
            )
        if not 1 <= scales <= MAX_SCALES:
            raise ValueError(f"scales: expected 1 to {MAX_SCALES}, got {scales}")
        skips = (*reversed(encoder_channels[:-1]), 0)  # strides 16, 8, 4, 2; none at stride 1
        c_in = (encoder_channels[-1], *reversed(channels[1:]))
        self.blocks = nn.ModuleList(_UpBlock(i, s, o) for i, s, o in zip(c_in, skips, reversed(channels)))
        self.head = nn.Sequential(_Pad(), nn.Conv2d(channels[0], 1, 3))
        self.coarse_heads = nn.ModuleList(nn.Sequential(_Pad(), nn.Conv2d(c, 1, 3)) for c in channels[1:scales])

    @property
    def scales(self) -> int:
        return 1 + len(self.coarse_heads)

    def forward(self, features: list[Tensor]) -> Tensor:
        """Decode.

        Args:
            features: the encoder's five features ``[B, C_i, H / 2^(i+1), W / 2^(i+1)]``, finest first.

        Returns:
            ``[B, 1, H, W]`` disparity logits.
        """
        return self.head(self._levels(features)[0])

    def forward_scales(self, features: list[Tensor]) -> list[Tensor]:
        """Decode at every scale with a head: ``[B, 1, H / 2^s, W / 2^s]`` logits for ``s`` in
        ``0 .. scales - 1``, finest first."""
        levels = self._levels(features)
        return [self.head(levels[0])] + [head(x) for head, x in zip(self.coarse_heads, levels[1:])]

    def _levels(self, features: list[Tensor]) -> list[Tensor]:
        """The decoder's features at strides 1, 2, 4, 8, 16, finest first."""
        x, levels = features[-1], []
        for block, skip in zip(self.blocks, [*reversed(features[:-1]), None]):
            x = block(x, skip)
            levels.append(x)
        return levels[::-1]


class DepthNet(nn.Module):
    """Disparity (inverse depth) from one image.

    ``disp = 1 / max_depth + (1 / min_depth - 1 / max_depth) * sigmoid(decoder(encoder(image)))``,
    so depth ``1 / disp`` lies in ``(min_depth, max_depth)`` (reached only where the sigmoid
    saturates in floating point).

    Args:
        encoder: maps ``[B, 3, H, W]`` in ``[0, 1]`` to a list of features.
        decoder: maps that list to ``[B, 1, H, W]`` logits.
        min_depth: smallest depth, in the unit of the training translations.
        max_depth: largest depth.
    """

    def __init__(self, encoder: nn.Module, decoder: nn.Module, *, min_depth: float = 0.1, max_depth: float = 100.0):
        super().__init__()
        if not (math.isfinite(min_depth) and math.isfinite(max_depth) and 0 < min_depth < max_depth):
            raise ValueError(
                f"depth range: expected 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}"
            )
        self.encoder, self.decoder = encoder, decoder
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)

    def forward(self, image: Tensor) -> Tensor:
        """Predict disparity.

        Args:
            image: ``[B, 3, H, W]`` RGB in ``[0, 1]``, ``H`` and ``W`` multiples of 32.

        Returns:
            ``[B, 1, H, W]`` disparity in ``(1 / max_depth, 1 / min_depth)``.

        Raises:
            ValueError: the shape is not ``[B, 3, H, W]`` or ``H``, ``W`` are not multiples of 32.
        """
        return self._disparity(self.decoder(self.encoder(self._checked(image))))

    @property
    def scales(self) -> int:
        """How many scales :meth:`depths` gives (1 unless the decoder has coarser heads)."""
        return getattr(self.decoder, "scales", 1)

    def depths(self, image: Tensor) -> list[Tensor]:
        """Depth at every scale of the decoder, for multi-scale training.

        As monodepth2 does, each coarser disparity is upsampled (bilinear) to the image's size before
        it becomes depth, so every scale's loss is computed at full resolution.

        Args:
            image: ``[B, 3, H, W]`` RGB in ``[0, 1]``, ``H`` and ``W`` multiples of 32.

        Returns:
            :attr:`scales` maps ``[B, 1, H, W]`` of depth in ``(min_depth, max_depth)``, the finest
            (the one :meth:`depth` gives) first.
        """
        image = self._checked(image)
        if self.scales == 1:
            return [self.depth(image)]
        size = image.shape[-2:]
        logits = self.decoder.forward_scales(self.encoder(image))
        disps = [self._disparity(x if x.shape[-2:] == size else F.interpolate(x, size, mode="bilinear")) for x in logits]
        return [1 / d for d in disps]

    def _disparity(self, logits: Tensor) -> Tensor:
        min_disp, max_disp = 1 / self.max_depth, 1 / self.min_depth
        return min_disp + (max_disp - min_disp) * torch.sigmoid(logits)

    @staticmethod
    def _checked(image: Tensor) -> Tensor:
        check_shape(image, "B 3 H W", "image")
        H, W = image.shape[-2:]
        if H % SIZE_MULTIPLE or W % SIZE_MULTIPLE:
            raise ValueError(f"image: expected height and width divisible by {SIZE_MULTIPLE}, got {H}x{W}")
        return image

    def depth(self, image: Tensor) -> Tensor:
        """Predict depth, ``1 / disparity``.

        Args:
            image: ``[B, 3, H, W]`` RGB in ``[0, 1]``, ``H`` and ``W`` multiples of 32.

        Returns:
            ``[B, 1, H, W]`` depth in ``(min_depth, max_depth)``.
        """
        return 1 / self(image)


def build_depth_net(
    *,
    arch: str = "resnet18",
    pretrained: str | Path | None = None,
    min_depth: float = 0.1,
    max_depth: float = 100.0,
    scales: int = 1,
) -> DepthNet:
    """Build a DepthNet.

    Args:
        arch: ``"resnet18"`` (ResNet-18 encoder, U-Net decoder) or ``"dispresnet"`` (Ranjan et al.).
        pretrained: ResNet-18 only: a local torchvision ImageNet state_dict file for the encoder
            (e.g. ``resnet18-f37072fd.pth``), or ``"imagenet"`` for torchvision's cache
            (``$TORCH_HOME/hub/checkpoints/``). Never downloaded. ``None``: random initialisation.
        min_depth: smallest depth the network can output.
        max_depth: largest depth the network can output.
        scales: ResNet-18 only: how many scales the decoder has disparity heads at (1 to
            :data:`MAX_SCALES`; more than 1 for multi-scale training).

    Returns:
        The network, in training mode.

    Raises:
        ValueError: an unknown ``arch``, ``pretrained`` or ``scales`` > 1 with ``"dispresnet"``, a bad
            depth range or number of scales, or a weights file that does not fit.
        FileNotFoundError: the weights file does not exist.
    """
    if arch not in ARCHS:
        raise ValueError(f"arch: expected one of {ARCHS}, got {arch!r}")
    if arch == "dispresnet":
        if pretrained is not None:
            raise ValueError("pretrained: DispResNet has no ImageNet weights; use arch='resnet18' or pretrained=None")
        if scales != 1:
            raise ValueError(f"scales: DispResNet trains at one scale here; use arch='resnet18' for scales={scales}")
        encoder, decoder = DispResNetEncoder(), DispResNetDecoder()
    else:
        encoder = ResNetEncoder()
        if pretrained is not None:
            load_encoder_weights(encoder, pretrained)
        decoder = DepthDecoder(encoder.channels, scales=scales)
    return DepthNet(encoder, decoder, min_depth=min_depth, max_depth=max_depth)

"""The ResNet-18 encoder of the depth network and its ImageNet initialisation from a local file.

Weights are never downloaded: :func:`load_encoder_weights` reads a torchvision state_dict file that
the user put on disk (or torchvision's own cache, where ``torchvision`` would have saved it), with
the loader vis-annotate's models use (:mod:`vis_annotate.models.weights`).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torchvision
from torch import Tensor, nn

from vis_annotate.models.weights import cached_weights_path, load_weights, weights_path

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "ResNetEncoder", "imagenet_weights_file", "load_encoder_weights"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_WEIGHTS = torchvision.models.ResNet18_Weights.IMAGENET1K_V1


class ResNetEncoder(nn.Module):
    """torchvision's ResNet-18 without its classifier: five feature maps for a U-Net decoder.

    Inputs are RGB in ``[0, 1]``; the ImageNet normalisation that torchvision's weights expect is
    done inside. Parameters keep torchvision's names (``conv1.weight``, ``layer1.0.bn1.weight``...),
    so a torchvision ResNet-18 state_dict loads as it is, less its ``fc.*`` classifier.

    Attributes:
        channels: channels of the five features, at strides 2, 4, 8, 16 and 32.
    """

    channels = (64, 64, 128, 256, 512)

    def __init__(self) -> None:
        super().__init__()
        net = torchvision.models.resnet18(weights=None)
        self.conv1, self.bn1, self.relu, self.maxpool = net.conv1, net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        # Not persistent: constants, and absent from torchvision's files.
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: Tensor) -> list[Tensor]:
        """Encode images.

        Args:
            image: ``[B, 3, H, W]`` RGB in ``[0, 1]``.

        Returns:
            Five features ``[B, C_i, H / 2^(i+1), W / 2^(i+1)]`` (sizes rounded up), ``C_i`` from
            :attr:`channels`: after the stem's ReLU, then after ``layer1`` to ``layer4``.
        """
        x = self.relu(self.bn1(self.conv1((image - self.mean) / self.std)))
        features = [x]
        x = self.maxpool(x)
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            features.append(x)
        return features


def imagenet_weights_file() -> Path:
    """Where torchvision caches its ResNet-18 ImageNet weights.

    Returns:
        ``$TORCH_HOME/hub/checkpoints/resnet18-f37072fd.pth`` (``TORCH_HOME`` defaults to
        ``~/.cache/torch``), the file torchvision's ``ResNet18_Weights.IMAGENET1K_V1`` downloads.
    """
    return cached_weights_path(_WEIGHTS)


def load_encoder_weights(encoder: ResNetEncoder, pretrained: str | Path) -> None:
    """Initialise the encoder from a local torchvision ResNet-18 state_dict (ImageNet weights).

    The file is read with ``torch.load(..., weights_only=True)``; its ``fc.*`` classifier is left
    out, every other tensor must match the encoder's, name and shape (files saved before PyTorch
    0.4 lack the batch norms' ``num_batches_tracked`` counters, which is fine).

    Args:
        encoder: the encoder to initialise, in place.
        pretrained: the ``.pth`` file, or ``"imagenet"`` for torchvision's cache
            (:func:`imagenet_weights_file`).

    Raises:
        FileNotFoundError: the file does not exist (the message says where to put it).
        ValueError: the file is not a state_dict, or its tensors do not fit a ResNet-18.
    """
    path = weights_path(
        None if pretrained == "imagenet" else pretrained, _WEIGHTS, what="ResNet-18 ImageNet", option="--pretrained"
    )
    load_weights(encoder, path, what="torchvision ResNet-18", ignore=("fc.",))

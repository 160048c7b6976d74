"""What ``insta-dm train`` is told to do (:class:`TrainConfig`) and the model it describes
(:func:`build_model`).

Apart from the training loop (:mod:`insta_dm.train`) so that whatever reads a checkpoint
(``insta-dm predict``, ``evaluate --checkpoint``) rebuilds the model without importing the loop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from insta_dm.model import InstaDM, LossWeights, ObjectiveConfig

__all__ = ["TrainConfig", "build_model"]


@dataclass(frozen=True)
class TrainConfig:
    """Everything ``insta-dm train`` does, resolved from the command line.

    Attributes:
        data: the vis-annotate dataset (its train.txt picks the sequences).
        output: the run folder.
        epochs: epochs to have trained when the run ends (with ``resume``, the total, not more).
        epoch_size: batches per epoch.
        batch_size: snippets per batch (per process under torchrun).
        height, width: training resolution (divisible by 32).
        lr: learning rate of the networks; ``p_h`` learns at ``lr * height_prior_lr_scale``.
        lr_decay_every: epochs between halvings of the learning rate (``lr_decay`` the factor).
        max_instances: instances per frame pair, largest first.
        workers: data-loading processes.
        seed: base seed of sampling, augmentation and initialisation.
        device: ``"auto"`` (CUDA when there is one), ``"cpu"``, ``"cuda"``, ``"cuda:1"``...
        amp: mixed precision on CUDA.
        log_every: steps between rows of metrics.jsonl (and TensorBoard scalars).
        image_every: steps between sample images (0: at the end of each epoch only).
        checkpoint_every: steps between checkpoints besides the one at the end of each epoch (0: none).
        keep_checkpoints: how many checkpoints to keep (the newest).
        val_batches: validation batches (val.txt, no augmentation) at the end of each epoch (0: none).
        arch: DepthNet architecture (``"resnet18"`` or ``"dispresnet"``).
        pretrained: ImageNet weights of the ResNet-18 encoder: a local state_dict file, ``"imagenet"``
            for the torchvision cache, or None for random initialisation.
        objective: how the loss is computed (weights, instances, object warp, forward-warp upscale).
        resume: continue the run in ``output`` from its last checkpoint.
    """

    data: str
    output: str
    epochs: int = 200
    epoch_size: int = 1000
    batch_size: int = 4
    height: int = 256
    width: int = 832
    lr: float = 1e-4
    lr_decay_every: int = 50
    lr_decay: float = 0.5
    height_prior_lr_scale: float = 0.1
    max_instances: int = 3
    workers: int = 2
    seed: int = 0
    device: str = "auto"
    amp: bool = True
    log_every: int = 10
    image_every: int = 0
    checkpoint_every: int = 0
    keep_checkpoints: int = 3
    val_batches: int = 20
    arch: str = "resnet18"
    pretrained: str | None = None
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    resume: bool = False

    def __post_init__(self) -> None:
        positive = ("epochs", "epoch_size", "batch_size", "height", "width", "log_every", "keep_checkpoints")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        for name in ("workers", "image_every", "checkpoint_every", "val_batches", "max_instances"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if self.height % 32 or self.width % 32:
            raise ValueError(f"--height and --width must be multiples of 32, got {self.height}x{self.width}")
        if not self.lr > 0:
            raise ValueError(f"--lr must be > 0, got {self.lr}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The inverse of :meth:`to_dict`."""
        values = dict(values)
        objective = dict(values.pop("objective", {}))
        weights = LossWeights(**objective.pop("weights", {}))
        return cls(**values, objective=ObjectiveConfig(weights=weights, **objective))


def build_model(cfg: TrainConfig) -> InstaDM:
    """DepthNet, Ego-PoseNet and Obj-PoseNet as the configuration says, around the objective."""
    from insta_dm.models import build_depth_net, build_pose_net

    depth_net = build_depth_net(arch=cfg.arch, pretrained=cfg.pretrained)
    return InstaDM(depth_net, build_pose_net(), build_pose_net(), cfg.objective)

"""``insta-dm train``: the paper's schedule on a dataset vis-annotate wrote.

Adam (0.9, 0.999), learning rate 1e-4 halved every 50 epochs, ``p_h`` at a tenth of it; an epoch is
``epoch_size`` randomly sampled batches (the paper's 1,000) and ``step`` counts batches. One process
trains on the CPU or one GPU; ``torchrun --nproc-per-node N`` runs the same command with
DistributedDataParallel (each process takes its share of every epoch's samples; ``batch_size`` is
per process).

Reproducible and resumable: the samples of epoch ``e`` and the augmentation of each sample are drawn
from ``(seed, e, position)``, not from a generator's running state, so ``--resume`` from a checkpoint
continues with exactly the batches an uninterrupted run would have seen, whatever the number of
data-loading workers. What a run writes::

    RUN/config.json                 the resolved configuration (and the command's versions)
    RUN/metrics.jsonl               one JSON object per logged step: step, epoch, lr, loss, every term
    RUN/checkpoints/step_*.pt       model, optimiser, schedule, scaler, RNG states, step
    RUN/samples/step_*.png          target | depth | synthesised target | valid mask, per logged image
    RUN/tensorboard/                scalars and images, when tensorboard is installed
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import platform
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from insta_dm.checkpoint import (
    checkpoint_path,
    list_checkpoints,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from insta_dm.distributed import World, distribute, gather, setup_world
from insta_dm.epochs import EpochDraws, epoch_samples, make_loader
from insta_dm.model import TERMS, InstaDM, LossWeights, ObjectiveConfig
from insta_dm.run_log import RunLog

__all__ = ["TrainConfig", "NonFiniteLoss", "TrainSummary", "build_model", "resolve_init", "train"]

log = logging.getLogger(__name__)

#: Fields that must not change when a run is resumed (they decide what the checkpoint means).
_FIXED_ON_RESUME = (
    "height", "width", "batch_size", "epoch_size", "max_instances", "arch", "seed", "objective", "min_depth", "max_depth",
)  # fmt: skip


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
        pretrained: ImageNet weights of the ResNet-18 encoder: ``"auto"`` (torchvision's cached
            ``resnet18-f37072fd.pth`` when it is there, the paper's start; otherwise random weights,
            said in one line), ``"imagenet"`` (the cache, required), a local state_dict file, or
            ``"none"``/None for random initialisation. config.json records which (``init``).
        threads: torch's intra-op CPU threads (0: torch's default, one per core). One thread is
            the default: on a loaded 2-core machine a step ran 3-5x slower with two (bench/train_step.py).
        min_depth, max_depth: DepthNet's output range, in the unit of the learnt translations (the
            sigmoid disparity spans ``1 / max_depth .. 1 / min_depth``). 0.01 by default: from
            scratch the depth scale follows Pose-Nets' small initial translations down, and with
            0.1 the near surfaces sat on the floor (docs/BENCHMARKS.md, the ablation).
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
    pretrained: str | None = "auto"
    threads: int = 1
    min_depth: float = 0.01
    max_depth: float = 100.0
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    resume: bool = False

    def __post_init__(self) -> None:
        positive = ("epochs", "epoch_size", "batch_size", "height", "width", "log_every", "keep_checkpoints")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        for name in ("threads", "workers", "image_every", "checkpoint_every", "val_batches", "max_instances"):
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
        # Runs written before the depth range was an option trained with DepthNet's old 0.1 .. 100.
        values.setdefault("min_depth", 0.1)
        values.setdefault("max_depth", 100.0)
        objective = dict(values.pop("objective", {}))
        weights = LossWeights(**objective.pop("weights", {}))
        return cls(**values, objective=ObjectiveConfig(weights=weights, **objective))


class NonFiniteLoss(RuntimeError):
    """A NaN or inf loss: the run stopped, the last good checkpoint is kept."""


@dataclass(frozen=True)
class TrainSummary:
    """Where a run ended: the step, the last checkpoint, the run folder."""

    step: int
    epoch: int
    checkpoint: Path | None
    output: Path


def resolve_init(pretrained: str | None, arch: str = "resnet18") -> tuple[str | None, str]:
    """The encoder's starting weights: ``(weights file or "imagenet" or None, what config.json records)``.

    ``"auto"`` takes torchvision's cached ResNet-18 ImageNet file when it is there and otherwise says,
    in one warning, that training starts from scratch and where the file would go.
    """
    from insta_dm.models import imagenet_weights_file

    if pretrained in (None, "none") or arch != "resnet18":
        return None, "random"
    if pretrained == "auto":
        path = imagenet_weights_file()
        if path.is_file():
            return str(path), f"imagenet: {path}"
        log.warning(
            "no ImageNet ResNet-18 weights at %s: training starts from scratch (random weights); "
            "put torchvision's resnet18-f37072fd.pth there for the paper's start", path
        )
        return None, "random (no ImageNet weights file)"
    return pretrained, f"imagenet: {pretrained}"


def build_model(cfg: TrainConfig) -> InstaDM:
    """DepthNet, Ego-PoseNet and Obj-PoseNet as the configuration says, around the objective."""
    from insta_dm.models import build_depth_net, build_pose_net

    pretrained, _ = resolve_init(cfg.pretrained, cfg.arch)
    depth_net = build_depth_net(arch=cfg.arch, pretrained=pretrained, min_depth=cfg.min_depth, max_depth=cfg.max_depth)
    return InstaDM(depth_net, build_pose_net(), build_pose_net(), cfg.objective)


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


def _optimizer(model: InstaDM, cfg: TrainConfig) -> torch.optim.Adam:
    nets = [p for name, p in model.named_parameters() if name != "height_prior"]
    groups = [
        {"params": nets, "lr": cfg.lr},
        {"params": [model.height_prior], "lr": cfg.lr * cfg.height_prior_lr_scale},
    ]
    return torch.optim.Adam(groups, betas=(0.9, 0.999))


def _check_finite(step: int, loss: torch.Tensor, terms: dict[str, torch.Tensor], last: Path | None) -> None:
    values = torch.stack([loss.detach(), *(terms[name] for name in TERMS)])
    if bool(torch.isfinite(values).all()):
        return
    names = ("loss", *TERMS)
    bad = [f"{n} = {float(v)}" for n, v in zip(names, values.tolist()) if not math.isfinite(v)]
    kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
    raise NonFiniteLoss(f"step {step}: non-finite loss ({', '.join(bad)}); training stopped, {kept}")


def _record(cfg: TrainConfig, world: World, init: str) -> dict[str, Any]:
    import torchvision

    from insta_dm import __version__

    return {
        "config": cfg.to_dict(),
        "init": init,
        "threads": torch.get_num_threads(),
        "versions": {
            "insta_dm": __version__,
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torchvision": torchvision.__version__,
            "numpy": np.__version__,
        },
        "world_size": world.size,
        "device": str(world.device),
        "host": platform.node(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _resume_state(cfg: TrainConfig, run: Path) -> tuple[dict | None, Path | None]:
    """The checkpoint to continue from (None for a new run), after checking the run folder."""
    found = list_checkpoints(run)
    if not cfg.resume:
        if found:
            raise ValueError(
                f"{run} already holds a run (checkpoints up to step {found[-1][0]}): pass --resume to continue "
                "it, or choose another --output"
            )
        return None, None
    if not found:
        raise FileNotFoundError(f"--resume: {run / 'checkpoints'} holds no checkpoint to continue from")
    step, path = found[-1]
    state = load_checkpoint(path)
    saved = TrainConfig.from_dict(state["config"])
    changed = [name for name in _FIXED_ON_RESUME if getattr(saved, name) != getattr(cfg, name)]
    if changed:
        detail = ", ".join(f"{n}: {getattr(saved, n)!r} -> {getattr(cfg, n)!r}" for n in changed)
        raise ValueError(f"--resume: {path} was trained with other settings ({detail})")
    return state, path


def train(cfg: TrainConfig, *, progress: bool = True) -> TrainSummary:
    """Train (or continue) the run ``cfg.output``; returns where it ended.

    Raises:
        ValueError, FileNotFoundError: a bad dataset, option or run folder (one clear message).
        NonFiniteLoss: a NaN or inf loss (names the step and the term; no checkpoint is written
            after it).
    """
    from insta_dm.data import VISDataset

    world = setup_world(cfg.device)
    run = Path(cfg.output)
    state, last = _resume_state(cfg, run)
    dataset = VISDataset(
        cfg.data, "train", height=cfg.height, width=cfg.width, max_instances=cfg.max_instances, augment=True
    )
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    pretrained, init = resolve_init(cfg.pretrained, cfg.arch) if state is None else (None, "checkpoint")
    torch.manual_seed(cfg.seed)  # identical initial weights in every process
    model = build_model(dataclasses.replace(cfg, pretrained=pretrained or "none")).to(world.device)
    optimizer = _optimizer(model, cfg)
    schedule = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
    amp = cfg.amp and world.device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    step = 0
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        scaler.load_state_dict(state["scaler"])
        set_rng_state(state["rng"][min(world.rank, len(state["rng"]) - 1)])
        step = int(state["step"])
        log.info("resuming %s from step %d", last, step)
    else:
        torch.manual_seed(cfg.seed + world.rank)
    trained = distribute(model, world)
    logger = RunLog(run, world.main, step)
    if world.main:
        (run / "config.json").write_text(json.dumps(_record(cfg, world, init), indent=2) + "\n")
    val = _val_dataset(cfg)
    draws = EpochDraws()
    loader = make_loader(
        dataset, draws, batch_size=cfg.batch_size, workers=cfg.workers, pin_memory=world.device.type == "cuda"
    )

    try:
        while step < cfg.epochs * cfg.epoch_size:
            epoch, done_in_epoch = divmod(step, cfg.epoch_size)
            indices, seeds = epoch_samples(
                len(dataset), seed=cfg.seed, epoch=epoch, epoch_size=cfg.epoch_size, batch_size=cfg.batch_size,
                rank=world.rank, world_size=world.size,
            )  # fmt: skip
            skip = done_in_epoch * cfg.batch_size
            draws.set(indices[skip:], seeds[skip:])
            for batch in _bar(loader, epoch, cfg, progress and world.main, done_in_epoch):
                batch = _to_device(batch, world.device)
                trained.train()
                out = trained(batch, autocast=amp)
                _check_finite(step + 1, out.loss, out.terms, last)
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(out.loss).backward()
                scaler.step(optimizer)
                scaler.update()
                step += 1
                if step % cfg.log_every == 0:
                    logger.scalars(_row(step, epoch, optimizer, out))
                if cfg.image_every and step % cfg.image_every == 0:
                    logger.images(step, batch, out.visuals)
                end_of_epoch = step % cfg.epoch_size == 0
                if end_of_epoch:
                    schedule.step()
                if end_of_epoch or (cfg.checkpoint_every and step % cfg.checkpoint_every == 0):
                    last = _save(run, cfg, model, optimizer, schedule, scaler, step, world) or last
            if world.main:
                if not cfg.image_every:
                    logger.images(step, batch, out.visuals)
                if val is not None and cfg.val_batches:
                    logger.scalars(_validate(model, val, cfg, world, step, epoch))
    finally:
        logger.close()
    return TrainSummary(step=step, epoch=step // cfg.epoch_size, checkpoint=last, output=run)


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _bar(loader, epoch: int, cfg: TrainConfig, enabled: bool, initial: int) -> Iterator[dict]:
    if not enabled:
        yield from loader
        return
    from tqdm import tqdm

    with tqdm(
        loader, total=cfg.epoch_size, initial=initial, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="step"
    ) as bar:
        yield from bar


def _row(step: int, epoch: int, optimizer: torch.optim.Optimizer, out) -> dict[str, Any]:
    row: dict[str, Any] = {
        "step": step,
        "epoch": epoch,
        "lr": optimizer.param_groups[0]["lr"],
        "loss": float(out.loss.detach()),
    }
    row.update({name: float(value) for name, value in out.terms.items()})
    return row


def _save(
    run: Path, cfg: TrainConfig, model: InstaDM, optimizer, schedule, scaler, step: int, world: World
) -> Path | None:
    """Checkpoint on the main process (every process's RNG state gathered into it)."""
    states = gather(rng_state(), world)
    if not world.main:
        return None
    path = save_checkpoint(
        checkpoint_path(run, step),
        {
            "step": step,
            "epoch": step // cfg.epoch_size,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "schedule": schedule.state_dict(),
            "scaler": scaler.state_dict(),
            "rng": states,
            "config": cfg.to_dict(),
        },
    )
    for _, old in list_checkpoints(run)[: -cfg.keep_checkpoints]:
        old.unlink(missing_ok=True)
    return path


def _val_dataset(cfg: TrainConfig):
    from insta_dm.data import VISDataset

    if not cfg.val_batches:
        return None
    try:
        val = VISDataset(
            cfg.data, "val", height=cfg.height, width=cfg.width, max_instances=cfg.max_instances, augment=False
        )
    except (FileNotFoundError, ValueError) as e:
        log.warning("no validation: %s", e)
        return None
    return val if len(val) else None


@torch.no_grad()
def _validate(model: InstaDM, val, cfg: TrainConfig, world: World, step: int, epoch: int) -> dict[str, Any]:
    """Mean loss and terms over the first ``val_batches`` batches of val.txt's snippets (evenly spread)."""
    model.eval()
    n = min(len(val), cfg.val_batches * cfg.batch_size)
    picks = np.linspace(0, len(val) - 1, n).round().astype(np.int64)
    loader = make_loader(val, EpochDraws(picks, np.zeros(n, np.int64)), batch_size=cfg.batch_size, workers=0)
    totals: dict[str, float] = {}
    for batch in loader:
        out = model(_to_device(batch, world.device))
        for key, value in {"loss": out.loss, **out.terms}.items():
            totals[key] = totals.get(key, 0.0) + float(value) * batch["tgt"].shape[0]
    return {"step": step, "epoch": epoch, "split": "val", **{k: v / n for k, v in totals.items()}}

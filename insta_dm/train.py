"""``insta-dm train``: the paper's schedule on a dataset vis-annotate wrote.

Adam (0.9, 0.999), learning rate 1e-4 halved every 50 epochs, the Pose-Nets at ten times it and
``p_h`` at a tenth (``--pose-lr-scale``, ``--height-prior-lr-scale``); an epoch is
``epoch_size`` randomly sampled batches (the paper's 1,000) and ``step`` counts batches. One process
trains on the CPU or one GPU; ``torchrun --nproc-per-node N`` runs the same command with
DistributedDataParallel (each process takes its share of every epoch's samples; ``batch_size`` is
per process).

Reproducible and resumable: the samples of epoch ``e`` and the augmentation of each sample are drawn
from ``(seed, e, position)``, not from a generator's running state, so ``--resume`` from a checkpoint
continues with exactly the batches an uninterrupted run would have seen, whatever the number of
data-loading workers; on the CPU the kernels are deterministic too, so the resumed run's losses and
weights equal the uninterrupted run's bit for bit. What a run writes::

    RUN/config.json                 the resolved configuration (and the command's versions)
    RUN/metrics.jsonl               one JSON object per logged step: step, epoch, lr, loss, every term
    RUN/checkpoints/step_*.pt       model, optimiser, schedule, scaler, RNG states, step
    RUN/samples/step_*.png          target | depth | synthesised target | valid mask, per logged image
    RUN/tensorboard/                scalars and images, when tensorboard is installed
    RUN/lock.json                   while a run trains: its process (one run writes a folder at a time)

SIGINT and SIGTERM stop a run after the step under way, with a checkpoint of that step.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import platform
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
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
    sweep_temporaries,
)
from insta_dm.config import TrainConfig, build_model, resolve_init
from insta_dm.distributed import World, deterministic_kernels, distribute, gather, ranks_with, setup_world
from insta_dm.epochs import EpochDraws, epoch_samples, make_loader
from insta_dm.metrics import Crop
from insta_dm.model import TERMS, InstaDM
from insta_dm.run_log import RunLog
from insta_dm.stop import StopSignals, TrainingInterrupted
from vis_annotate.errors import UserError, is_user_error
from vis_annotate.progress import Progress, format_seconds
from vis_annotate.writers.atomic import output_errors

# TrainConfig and build_model live in insta_dm.config; they are re-exported here for older imports.
__all__ = ["TrainConfig", "NonFiniteLoss", "TrainSummary", "TrainingInterrupted", "build_model", "train"]

log = logging.getLogger(__name__)

#: The run folder's lock (vis_annotate.run.lock): one training process writes a run.
LOCK = "lock.json"
#: Fields that must not change when a run is resumed (they decide what the checkpoint means).
_FIXED_ON_RESUME = (
    "height", "width", "batch_size", "epoch_size", "max_instances", "arch", "seed", "objective", "min_depth", "max_depth",
    "pose_lr_scale",
)  # fmt: skip


#: Steps in a row with no pixel in the loss after which a run is stopped as diverged.
EMPTY_STEPS = 20


class NonFiniteLoss(RuntimeError):
    """A NaN or inf loss, weights an update made NaN or inf, or a loss with no pixel to count for
    :data:`EMPTY_STEPS` steps in a row (a diverged motion that sent every pixel out of view, where
    the loss is 0 and nothing pulls it back): the run stopped, the last good checkpoint is kept."""


@dataclass(frozen=True)
class TrainSummary:
    """Where a run ended: the step, the last checkpoint, the run folder."""

    step: int
    epoch: int
    checkpoint: Path | None
    output: Path
    main: bool = True  # rank 0 of a torchrun job (or the only process): the one that reports


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


def _optimizer(model: InstaDM, cfg: TrainConfig) -> torch.optim.Adam:
    """Adam on DepthNet (``--lr``), the Pose-Nets (``--lr`` times ``--pose-lr-scale``) and ``p_h``.

    At a scale of 1 the Pose-Nets share DepthNet's group, the two groups runs had before the option
    existed, so that their checkpoints resume.
    """
    nets = list(model.depth_net.parameters())
    poses = [*model.ego_pose_net.parameters(), *model.obj_pose_net.parameters()]
    groups = [{"params": nets, "lr": cfg.lr}]
    if cfg.pose_lr_scale == 1:
        nets += poses
    else:
        groups.append({"params": poses, "lr": cfg.lr * cfg.pose_lr_scale})
    groups.append({"params": [model.height_prior], "lr": cfg.lr * cfg.height_prior_lr_scale})
    return torch.optim.Adam(groups, betas=(0.9, 0.999))


def _check_finite(
    step: int, loss: torch.Tensor, terms: dict[str, torch.Tensor], last: Path | None, world: World
) -> None:
    """NonFiniteLoss in every process when any process's loss or a term is NaN or inf."""
    values = torch.stack([loss.detach(), *(terms[name] for name in TERMS)])
    finite = bool(torch.isfinite(values).all())
    others = ranks_with(not finite, world)
    if not others:
        return
    kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
    if finite:
        where = ", ".join(str(r) for r in others)
        raise NonFiniteLoss(f"step {step}: non-finite loss in process {where}; training stopped, {kept}")
    names = ("loss", *TERMS)
    bad = [f"{n} = {float(v)}" for n, v in zip(names, values.tolist()) if not math.isfinite(v)]
    raise NonFiniteLoss(f"step {step}: non-finite loss ({', '.join(bad)}); training stopped, {kept}")


def _check_counted(step: int, terms: dict[str, torch.Tensor], empty: int, last: Path | None, world: World) -> int:
    """The count of steps in a row whose loss counted no pixel in any process, with this one;
    NonFiniteLoss (in every process alike) at :data:`EMPTY_STEPS`."""
    counted = ranks_with(float(terms["valid_fraction"]) > 0, world)
    empty = empty + 1 if not counted else 0
    if empty < EMPTY_STEPS:
        return empty
    kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
    raise NonFiniteLoss(
        f"step {step}: no pixel counted in the loss for {EMPTY_STEPS} steps (the predicted motion sends every "
        f"pixel out of view; a smaller --lr or --pose-lr-scale may help); training stopped, {kept}"
    )


def _check_weights(step: int, model: InstaDM, last: Path | None) -> None:
    """NonFiniteLoss when step ``step``'s update left a weight NaN or inf (it is never saved)."""
    params = [p.detach() for p in model.parameters()]
    norms = torch.stack(torch._foreach_norm(params))
    if bool(torch.isfinite(norms).all()):
        return
    names = [name for (name, _), ok in zip(model.named_parameters(), torch.isfinite(norms).tolist()) if not ok]
    shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
    kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
    raise NonFiniteLoss(f"step {step}: the update made weights non-finite ({shown}); training stopped, {kept}")


def _record(cfg: TrainConfig, world: World, amp: bool, init: str) -> dict[str, Any]:
    """``RUN/config.json``: the configuration in force (``amp`` false where it cannot be on, on a
    CPU), what was asked for where that differs (``requested``), versions, device."""
    import torchvision

    from insta_dm import __version__

    in_force = cfg.to_dict() | {"amp": amp, "resume": False}
    requested = {k: v for k, v in cfg.to_dict().items() if k in ("amp", "device") and in_force[k] != v}
    requested |= {"device": cfg.device} if cfg.device != str(world.device) else {}
    return {
        "config": in_force | {"device": str(world.device)},
        "requested": requested,
        "versions": {
            "insta_dm": __version__,
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torchvision": torchvision.__version__,
            "numpy": np.__version__,
        },
        "world_size": world.size,
        "device": str(world.device),
        "init": init,
        "threads": torch.get_num_threads(),
        "host": platform.node(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


#: Options a resumed run may change (``--epochs`` to train on, how it logs, where it runs; the run
#: folder itself, however the path to it is written); the others come from ``RUN/config.json``
#: and must not be given with other values.
RESUMABLE = (
    "data", "output", "epochs", "workers", "device", "amp", "log_every", "image_every", "checkpoint_every",
    "keep_checkpoints", "val_batches", "val_depth", "val_crop", "best_metric", "resume",
)  # fmt: skip


def resume_config(output: str | Path, given: dict[str, Any]) -> TrainConfig:
    """The configuration of ``insta-dm train --output RUN --resume``: the run's own options from
    ``RUN/config.json`` (what was asked for, as ``requested`` records it; else the newest
    checkpoint's), with the options ``given`` on the command line (keyed by option name) replacing
    them where :data:`RESUMABLE` allows.

    Raises:
        FileNotFoundError: RUN holds neither config.json nor a checkpoint.
        UserError: a given option differs from the run's where that is not allowed (names them).
    """
    from insta_dm.config import config_from_options, train_options

    run = Path(output)
    record_path = run / "config.json"
    try:
        record = json.loads(record_path.read_text())
        saved = record["config"] | record.get("requested", {})
    except FileNotFoundError:
        found = list_checkpoints(run)
        if not found:
            raise FileNotFoundError(f"--resume: {run} holds no run (no config.json, no checkpoint)") from None
        saved = load_checkpoint(found[-1][1])["config"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UserError(f"{record_path}: not a run's config.json ({type(e).__name__}: {e})") from None
    values = {}
    for option in train_options():
        node: Any = saved
        try:
            for key in option.path:
                node = node[key]
        except (KeyError, TypeError):
            continue
        values[option.name] = node
    fixed = {o.name for o in train_options() if o.path[0] not in RESUMABLE}
    changed = sorted(n for n, v in given.items() if n in fixed and n in values and v != values[n])
    if changed:
        detail = ", ".join(f"--{n.replace('_', '-')} {values[n]!r} -> {given[n]!r}" for n in changed)
        raise UserError(
            f"--resume: {run} was trained with other options ({detail}); leave them out to continue the run as it was"
        )
    values |= given
    values["output"] = str(output)
    values["resume"] = True
    return config_from_options(values)


def _resume_state(cfg: TrainConfig, run: Path) -> tuple[dict | None, Path | None]:
    """The checkpoint to continue from (None for a new run), after checking the run folder."""
    found = list_checkpoints(run)
    if not cfg.resume:
        if found:
            raise UserError(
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
        raise UserError(f"--resume: {path} was trained with other settings ({detail})")
    return state, path


def train(
    cfg: TrainConfig, *, progress: bool = True, echo: Callable[[str], None] | None = None
) -> TrainSummary:
    """Train (or continue) the run ``cfg.output``; returns where it ended.

    ``echo`` gets the run's report lines (device, configuration and planned steps at the start,
    warnings, one line per epoch); None logs them. ``progress`` shows the steps of each epoch and
    the validation (:mod:`vis_annotate.progress`: a bar on a terminal, periodic lines in a log).

    The main process holds ``RUN/lock.json`` while it trains (a second run into the same folder
    is refused, naming the holder; a dead holder's lock is taken over) and first removes what
    killed checkpoint saves left behind.

    Raises:
        UserError, FileNotFoundError: a bad dataset, option or run folder (one clear message).
        LockedError: another live run trains into ``cfg.output``.
        OutputError: the run folder cannot be written (no space left, read-only): the previous
            checkpoint is intact.
        NonFiniteLoss: a NaN or inf loss or weight, or no pixel in the loss for
            :data:`EMPTY_STEPS` steps (names the step; no checkpoint is written after it).
        TrainingInterrupted: SIGINT or SIGTERM; the last finished step was checkpointed first.
    """
    from vis_annotate.run.lock import acquire

    world = setup_world(cfg.device)
    run = Path(cfg.output)
    created = not run.exists()
    lock = acquire(run / LOCK) if world.main else None
    try:
        if world.main:
            for path in sweep_temporaries(run):
                log.warning("%s: removed, the temporary file of a checkpoint save that was killed", path)
        with StopSignals() as stop, deterministic_kernels(world.device):
            return _train(cfg, world, run, stop, progress, echo)
    finally:
        if lock is not None:
            lock.release()
            if created and not any(run.iterdir()):
                run.rmdir()  # a run refused before it wrote anything leaves no folder


def _train_split(cfg: TrainConfig):
    """The training snippets, or a UserError naming train.txt when it yields none."""
    from insta_dm.data import VISDataset

    dataset = VISDataset(
        cfg.data, "train", height=cfg.height, width=cfg.width, max_instances=cfg.max_instances, augment=True
    )
    if len(dataset) == 0:
        listing = Path(cfg.data) / "train.txt"
        named = [line.strip() for line in listing.read_text(encoding="utf-8").splitlines() if line.strip()]
        why = (
            "it lists no sequence"
            if not named
            else f"none of its {len(named)} sequence(s) has 3 frames or more (a snippet is a frame and both neighbours)"
        )
        raise UserError(f"{listing}: nothing to train on, {why}")
    return dataset


def _train(
    cfg: TrainConfig, world: World, run: Path, stop: StopSignals, progress: bool, echo: Callable[[str], None] | None
) -> TrainSummary:
    def say(message: str) -> None:
        if not world.main:
            return
        if echo is not None:
            echo(message)
        else:  # a library caller: warnings as warnings, the report as information
            (log.warning if message.startswith("warning") else log.info)(message)

    state, last = _resume_state(cfg, run)
    dataset = _train_split(cfg)
    val = _val_dataset(cfg, say)
    val_depth = _val_ground_truth(cfg, val, say)  # a bad --val-depth before anything is written
    val_crop = _val_crop(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if state is None:
        pretrained, init = resolve_init(cfg.pretrained, cfg.arch, warn=world.main)
    else:
        pretrained, init = None, "checkpoint"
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
        if state["scaler"]:  # {} from a run without mixed precision (on a CPU, --no-amp)
            scaler.load_state_dict(state["scaler"])
        set_rng_state(state["rng"][min(world.rank, len(state["rng"]) - 1)])
        step = int(state["step"])
    else:
        torch.manual_seed(cfg.seed + world.rank)
    trained = distribute(model, world)
    logger = RunLog(run, world.main, step)
    if world.main:
        with output_errors(run):
            (run / "config.json").write_text(json.dumps(_record(cfg, world, amp, init), indent=2) + "\n")
    total = cfg.epochs * cfg.epoch_size
    say(_start_report(cfg, world, amp, dataset, val, val_depth, val_crop, step, last))
    _warn_about_data(cfg, dataset, val, say)
    best = _Best(run, cfg.best_metric, say)
    draws = EpochDraws()
    loader = make_loader(
        dataset, draws, batch_size=cfg.batch_size, workers=cfg.workers, pin_memory=world.device.type == "cuda"
    )
    saved = step if state is not None else None  # the step the newest checkpoint holds
    if world.main and val and state is not None and step and step % cfg.epoch_size == 0:
        if not logger.has_row(step, "val"):  # stopped between the epoch's last step and its validation
            scores = _validate(model, val, cfg, world, step, step // cfg.epoch_size - 1, val_depth, val_crop, progress)
            logger.scalars(scores)
            if last is not None:
                best.consider(scores, last, step)
            say(f"validation of epoch {step // cfg.epoch_size}, which the stop had left out: " + _scores(scores))
    signum = None
    started, first_step = time.monotonic(), step
    empty = 0  # steps in a row whose loss counted no pixel

    try:
        while step < total and signum is None:
            epoch, done_in_epoch = divmod(step, cfg.epoch_size)
            indices, seeds = epoch_samples(
                len(dataset), seed=cfg.seed, epoch=epoch, epoch_size=cfg.epoch_size, batch_size=cfg.batch_size,
                rank=world.rank, world_size=world.size,
            )  # fmt: skip
            skip = done_in_epoch * cfg.batch_size
            draws.set(indices[skip:], seeds[skip:])
            in_step = False
            epoch_started, losses = time.monotonic(), []
            shown = Progress(
                cfg.epoch_size, f"epoch {epoch + 1}/{cfg.epochs}", "step", enabled=progress and world.main,
                initial=done_in_epoch, leave=False,
            )  # fmt: skip
            try:
                for batch in loader:
                    in_step = True
                    batch = _to_device(batch, world.device)
                    trained.train()
                    out = trained(batch, autocast=amp)
                    _check_finite(step + 1, out.loss, out.terms, last, world)
                    empty = _check_counted(step + 1, out.terms, empty, last, world)
                    optimizer.zero_grad(set_to_none=True)
                    scaler.scale(out.loss).backward()
                    scaler.step(optimizer)
                    scaler.update()
                    _check_weights(step + 1, model, last)
                    step += 1
                    losses.append(float(out.loss.detach()))
                    shown.set_postfix(loss=losses[-1])
                    shown.update()
                    if step % cfg.log_every == 0:
                        logger.scalars(_row(step, epoch, optimizer, out))
                    if cfg.image_every and step % cfg.image_every == 0:
                        logger.images(step, batch, out.visuals)
                    end_of_epoch = step % cfg.epoch_size == 0
                    if end_of_epoch:
                        schedule.step()
                    if end_of_epoch or (cfg.checkpoint_every and step % cfg.checkpoint_every == 0):
                        last = _save(run, cfg, model, optimizer, schedule, scaler, step, world) or last
                        saved = step
                    in_step = False
                    signum = stop.requested(world)
                    if signum is not None:
                        break
            except Exception as e:
                # A signal from the terminal or the scheduler also stops the loader's workers: the
                # batch that failed to load was not trained on, so the last finished step is whole.
                if in_step or stop.signum is None or world.size > 1:
                    unwrapped = _unwrapped(e)
                    if unwrapped is e:
                        raise
                    raise unwrapped from None
                signum = stop.signum
            finally:
                shown.close()
            if world.main and signum is None:
                if not cfg.image_every:
                    logger.images(step, batch, out.visuals)
                scores = None
                if val and cfg.val_batches:
                    scores = _validate(model, val, cfg, world, step, epoch, val_depth, val_crop, progress)
                    logger.scalars(scores)
                    if last is not None and step % cfg.epoch_size == 0:
                        best.consider(scores, last, step)
                elapsed = time.monotonic() - started
                eta = (total - step) * elapsed / max(step - first_step, 1)
                say(_epoch_line(cfg, epoch, step, losses, scores, time.monotonic() - epoch_started, eta))
        if signum is not None and step < total:
            if saved != step:
                last = _save(run, cfg, model, optimizer, schedule, scaler, step, world) or last
            raise TrainingInterrupted(signum, step, last)
    finally:
        logger.close()
    return TrainSummary(step=step, epoch=step // cfg.epoch_size, checkpoint=last, output=run, main=world.main)


def _unwrapped(error: Exception) -> Exception:
    """A user's error raised in a DataLoader worker as its own one line (PyTorch re-raises it in the
    main process with the worker's whole traceback as its message); any other error unchanged."""
    text = str(error)
    if not is_user_error(error) or "Original Traceback" not in text:
        return error
    last = text.rstrip().splitlines()[-1]
    m = re.match(r"^[\w.]+: (.*)$", last)
    return UserError(m.group(1) if m else last)


def _start_report(
    cfg: TrainConfig,
    world: World,
    amp: bool,
    dataset,
    val,
    val_depth: Path | None,
    val_crop: Crop,
    step: int,
    last: Path | None,
) -> str:
    """The lines a run starts with: where it runs, what it trains on, how long it is."""
    total = cfg.epochs * cfg.epoch_size
    device = f"device {world.device}" + (f" x{world.size} processes" if world.size > 1 else "")
    device += f", mixed precision {'on' if amp else 'off'}"
    if world.device.type == "cpu":
        device += f", {torch.get_num_threads()} threads"
    snippets = f"{len(dataset)} train snippets ({len(dataset.sequences)} sequences)"
    snippets += f", {len(val) if val else 0} val snippets"
    if val_depth is not None:
        snippets += f" with depth ground truth ({val_depth}; {val_crop} crop)"
    plan = (
        f"{cfg.epochs} epochs x {cfg.epoch_size} steps = {total} steps of {cfg.batch_size} snippets "
        f"at {cfg.height}x{cfg.width}"
    )
    if step:
        plan = f"resumed from step {step} ({last}); {total - step} steps left of {plan}"
    lines = [f"insta-dm train: {device}", f"data {cfg.data}: {snippets}", f"run {cfg.output}: {plan}"]
    if world.device.type == "cpu" and cfg.height * cfg.width * cfg.batch_size >= 128 * 416 * 4:
        lines.append(
            "  a step at this size takes minutes on a CPU (the progress line gives the rate): a GPU, or "
            "--height/--width 128x416 and a smaller --batch-size, makes it practical"
        )
    options = {k: v for k, v in cfg.to_dict().items() if k not in ("data", "output")}
    lines.append("config: " + json.dumps(options | {"amp": amp, "device": str(world.device)}, separators=(", ", ": ")))
    return "\n".join(lines)


def _warn_about_data(cfg: TrainConfig, dataset, val, say: Callable[[str], None]) -> None:
    """Say what makes the run less than it seems: no instances to learn object motion from, no validation."""
    if cfg.objective.instances and cfg.max_instances > 0 and not _holds_instances(dataset):
        say(
            f"warning: {cfg.data} holds no instance in any train frame: object motion is not learnt, "
            "the run is the --no-instances baseline in effect (see the dataset's manifest.json warnings)"
        )
    if cfg.val_batches and val is None:
        say(f"warning: no validation: {Path(cfg.data) / 'val.txt'} lists no sequence with 3 frames or more")


def _holds_instances(dataset) -> bool:
    """Whether any train frame's id map has a track (reads the maps until one has)."""
    from insta_dm.data import read_track_map

    for seq in dataset.sequences:
        for stem in seq.frames:
            if read_track_map(dataset.root / "instances" / seq.name / f"{stem}.png").any():
                return True
    return False


def _epoch_line(
    cfg: TrainConfig, epoch: int, step: int, losses: list[float], scores: dict | None, seconds: float, eta: float
) -> str:
    """``epoch 1/2 (step 15): train loss 0.213 over 15 steps (30 snippets) | val loss 0.201, abs_rel 0.31
    (9 snippets) | 0:45, run ETA 0:45``."""
    parts = [f"epoch {epoch + 1}/{cfg.epochs} (step {step})"]
    if losses:
        snippets = len(losses) * cfg.batch_size
        parts[0] += f": train loss {np.mean(losses):.4g} over {len(losses)} steps ({snippets} snippets)"
    if scores is not None:
        parts.append(_scores(scores))
    parts.append(f"{format_seconds(seconds)} this epoch, run ETA {format_seconds(eta)}")
    return " | ".join(parts)


def _scores(scores: dict) -> str:
    """``val loss 0.201, abs_rel 0.31 (9 snippets)``."""
    shown = [f"val loss {scores['loss']:.4g}"]
    shown += [f"{k} {scores[k]:.4g}" for k in ("abs_rel", "rmse", "a1") if k in scores]
    return ", ".join(shown) + f" ({scores['snippets']} snippets)"


class _Best:
    """``RUN/checkpoints/best.pt``: the epoch checkpoint with the best validation ``metric`` so far
    (``best.json`` says which step and value); lower is better but for ``a1``..``a3``."""

    def __init__(self, run: Path, metric: str, say: Callable[[str], None]) -> None:
        self.path = run / "checkpoints" / "best.pt"
        self.record = run / "checkpoints" / "best.json"
        self.metric, self.say, self.warned = metric, say, False
        self.higher = metric in ("a1", "a2", "a3")
        self.value: float | None = None
        try:
            record = json.loads(self.record.read_text())
            kept, value = record["metric"], float(record["value"])
        except (OSError, ValueError, KeyError, TypeError):
            return
        if kept == metric:
            self.value = value
        else:  # a resumed run's --best-metric: an old value of another metric says nothing
            say(f"best.pt was the best by {kept} (step {record.get('step')}): from now on, by {metric}")

    def consider(self, scores: dict, checkpoint: Path, step: int) -> None:
        if self.metric not in scores:
            if not self.warned:
                self.say(f"warning: validation has no {self.metric} (no depth ground truth): best.pt is not kept")
                self.warned = True
            return
        value = float(scores[self.metric])
        if self.value is not None and (value <= self.value if self.higher else value >= self.value):
            return
        self.value = value
        tmp = self.path.with_name(".best.pt.tmp")
        tmp.unlink(missing_ok=True)
        try:
            os.link(checkpoint, tmp)  # a second name of the same file: no copy of 210 MB
        except OSError:
            shutil.copyfile(checkpoint, tmp)
        os.replace(tmp, self.path)
        record = {"metric": self.metric, "value": value, "step": step, "from": checkpoint.name}
        self.record.write_text(json.dumps(record) + "\n")


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _row(step: int, epoch: int, optimizer: torch.optim.Optimizer, out) -> dict[str, Any]:
    row: dict[str, Any] = {
        "step": step,
        "epoch": epoch + 1,  # 1-based, as the progress bar counts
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


def _val_dataset(cfg: TrainConfig, say: Callable[[str], None]):
    """val.txt's snippets, None when there is no validation (said, unless ``--val-batches 0``)."""
    from insta_dm.data import VISDataset

    if not cfg.val_batches:
        return None
    try:
        val = VISDataset(
            cfg.data, "val", height=cfg.height, width=cfg.width, max_instances=cfg.max_instances, augment=False
        )
    except (FileNotFoundError, ValueError) as e:
        say(f"warning: no validation ({Path(cfg.data) / 'val.txt'}): {e}")
        return False
    return val if len(val) else None


def _val_ground_truth(cfg: TrainConfig, val, say: Callable[[str], None]) -> Path | None:
    """Where the val frames' true depth is (``<seq>/<stem>.npy``): ``--val-depth``, else the synth
    scenes' ``gt/depth`` beside the input the dataset was annotated from (its manifest.json says)."""
    if not val:
        return None
    if cfg.val_depth is not None:
        folder = Path(cfg.val_depth)
        if not folder.is_dir():
            raise FileNotFoundError(f"--val-depth {folder}: no such folder")
    else:
        source = _annotation_config(cfg).get("input")
        if not isinstance(source, str):
            return None
        folder = Path(source).parent / "gt" / "depth"
        if not (folder.is_dir() and (Path(source).parent / "synth.json").is_file()):
            return None
    covered = sum((folder / seq.name / f"{stem}.npy").is_file() for seq in val.sequences for stem in seq.frames)
    if not covered:
        if cfg.val_depth is not None:
            say(f"warning: --val-depth {folder} holds no depth of a val frame (<seq>/<stem>.npy): no depth metrics")
        return None
    return folder


def _annotation_config(cfg: TrainConfig) -> dict[str, Any]:
    """The ``vis-annotate run`` configuration the dataset's manifest.json records ({} without one)."""
    try:
        config = json.loads((Path(cfg.data) / "manifest.json").read_text())["config"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    return config if isinstance(config, dict) else {}


def _val_crop(cfg: TrainConfig) -> Crop:
    """``--val-crop``; ``auto`` is Garg's crop on frames vis-annotate read from KITTI raw (the
    Eigen protocol, which ``insta-dm evaluate depth --kitti-raw`` applies too), none elsewhere."""
    if cfg.val_crop != "auto":
        return cfg.val_crop
    return "garg" if _annotation_config(cfg).get("reader") == "kitti" else "none"


@torch.no_grad()
def _validate(
    model: InstaDM,
    val,
    cfg: TrainConfig,
    world: World,
    step: int,
    epoch: int,
    depth_dir: Path | None = None,
    crop: Crop = "none",
    progress: bool = False,
) -> dict[str, Any]:
    """Mean loss and terms over the first ``val_batches`` batches of val.txt's snippets (evenly
    spread); with ``depth_dir``, the seven depth metrics of the targets' depth against it
    (median-scaled within ``crop``, :func:`insta_dm.metrics.evaluate_depth`: the protocol of
    ``insta-dm evaluate``)."""
    from insta_dm.evaluate import load_depth_map
    from insta_dm.metrics import DepthSample, evaluate_depth, resize_to

    model.eval()
    n = min(len(val), cfg.val_batches * cfg.batch_size)
    picks = np.linspace(0, len(val) - 1, n).round().astype(np.int64)
    loader = make_loader(val, EpochDraws(picks, np.zeros(n, np.int64)), batch_size=cfg.batch_size, workers=0)
    totals: dict[str, float] = {}
    samples = []
    shown = Progress(len(loader), f"validate epoch {epoch + 1}", "batch", enabled=progress, leave=False)
    with shown:
        for batch in loader:
            out = model(_to_device(batch, world.device))
            for key, value in {"loss": out.loss, **out.terms}.items():
                totals[key] = totals.get(key, 0.0) + float(value) * batch["tgt"].shape[0]
            if depth_dir is not None:
                depth = out.visuals["depth"][:, 0].float().cpu().numpy()
                for k, (name, stem) in enumerate(zip(batch["sequence"], batch["frame"])):
                    path = depth_dir / name / f"{stem}.npy"
                    if path.is_file():
                        gt = load_depth_map(path)
                        samples.append(DepthSample(f"{name}/{stem}", resize_to(depth[k], gt.shape), gt))
            shown.set_postfix(loss=float(out.loss))
            shown.update()
    row = {"step": step, "epoch": epoch + 1, "split": "val", "snippets": n, **{k: v / n for k, v in totals.items()}}
    if samples:
        try:
            row |= evaluate_depth(samples, crop=crop).metrics
        except ValueError as e:  # e.g. a val frame whose ground truth has no valid pixel
            log.warning("validation depth metrics skipped: %s", e)
    return row

"""What ``insta-dm train`` is told to do (:class:`TrainConfig`) and the model it describes
(:func:`build_model`).

Apart from the training loop (:mod:`insta_dm.train`) so that whatever reads a checkpoint
(``insta-dm predict``, ``evaluate --checkpoint``) rebuilds the model without importing the loop.

Every setting has one home: its dataclass field, which gives its default, and for
:class:`TrainConfig` also its help text and valid range. ``insta-dm train``'s options are made from
these fields (:func:`train_options`), those of the objective (:class:`~insta_dm.settings.ObjectiveConfig`,
:class:`~insta_dm.settings.LossWeights`) from their fields with the help text of
:data:`OBJECTIVE_HELP` and :data:`WEIGHT_HELP`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from insta_dm.settings import (
    ARCHS,
    BALANCES,
    INSTANCE_REGIONS,
    OBJECT_HEIGHTS,
    OBJECT_WARPS,
    LossWeights,
    ObjectiveConfig,
)
from vis_annotate.errors import UserError

if TYPE_CHECKING:
    from insta_dm.model import InstaDM

__all__ = [
    "TrainConfig",
    "TrainOption",
    "OBJECTIVE_HELP",
    "WEIGHT_HELP",
    "NOT_OFFERED",
    "train_options",
    "config_from_options",
    "build_model",
    "resolve_init",
]

log = logging.getLogger(__name__)


def _setting(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    low: float | None = None,
    above: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] | None = None,
    folder: bool = False,
) -> Any:
    """A field of :class:`TrainConfig`: its default (none: a required option), help text and valid
    range (``low <= value``, ``above < value``, ``value <= high``, one of ``choices``); ``folder``:
    the option names a folder."""
    metadata = {"help": help, "low": low, "above": above, "high": high, "choices": choices, "folder": folder}
    return field(default=default, metadata=metadata)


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
        lr: learning rate of DepthNet; the Pose-Nets learn at ``lr * pose_lr_scale`` (10 by
            default: their translations start at about a hundredth of a unit, and at DepthNet's rate
            they hardly grow, so from scratch the depth scale ran away from them instead and two
            seeds out of three never left a near-still camera; docs/BENCHMARKS.md) and ``p_h`` at
            ``lr * height_prior_lr_scale``.
        lr_decay_every: epochs between decays of the learning rate by ``lr_decay`` (the paper halves it).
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
        val_depth: ground-truth depth of the val frames (``<seq>/<stem>.npy``, metres); None: the
            synth scenes' ``gt/depth`` when the dataset was annotated from a ``vis-annotate synth`` folder.
        val_crop: the crop of those metrics: ``"garg"`` (Garg et al.'s, as the Eigen split is scored),
            ``"none"``, or ``"auto"``: Garg's when the dataset's manifest names the KITTI raw reader.
        best_metric: the validation metric that picks ``RUN/checkpoints/best.pt`` (``loss``, or a
            depth metric when there is ground truth; ``a1``..``a3`` higher is better).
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

    data: str = _setting(help="dataset written by vis-annotate", folder=True)
    output: str = _setting(help="run folder (checkpoints, logs)", folder=True)
    epochs: int = _setting(200, "epochs to have trained in all", low=1)
    epoch_size: int = _setting(1000, "batches per epoch", low=1)
    batch_size: int = _setting(4, "snippets per batch (per process)", low=1)
    height: int = _setting(256, "training height (multiple of 32)", low=32)
    width: int = _setting(832, "training width (multiple of 32)", low=32)
    lr: float = _setting(1e-4, "learning rate of the networks", above=0.0)
    lr_decay_every: int = _setting(50, "epochs between decays of the learning rate", low=1)
    lr_decay: float = _setting(0.5, "factor of each decay", above=0.0, high=1.0)
    pose_lr_scale: float = _setting(10.0, "the Ego- and Obj-PoseNets' learning rate, times --lr", above=0.0)
    height_prior_lr_scale: float = _setting(0.1, "the height prior's learning rate, times --lr", low=0.0)
    max_instances: int = _setting(3, "instances per frame pair", low=0)
    workers: int = _setting(2, "data-loading processes", low=0)
    seed: int = _setting(0, "seed of sampling, augmentation and initialisation", low=0)
    device: str = _setting("auto", "auto, cpu, cuda, cuda:N")
    amp: bool = _setting(True, "mixed precision on CUDA")
    log_every: int = _setting(10, "steps between metrics.jsonl rows", low=1)
    image_every: int = _setting(0, "steps between sample images (0: at each epoch's end)", low=0)
    checkpoint_every: int = _setting(0, "steps between extra checkpoints (0: at each epoch's end only)", low=0)
    keep_checkpoints: int = _setting(3, "checkpoints kept (the newest)", low=1)
    val_batches: int = _setting(20, "val.txt batches after each epoch", low=0)
    val_depth: str | None = _setting(
        None,
        "ground-truth depth <seq>/<stem>.npy (metres) of val.txt's frames: validation adds depth metrics "
        "[default: the synth scenes' gt/depth when the dataset was annotated from `vis-annotate synth`]",
        folder=True,
    )
    val_crop: str = _setting(
        "auto",
        "crop of the validation depth metrics: garg, none, or auto (garg on a dataset annotated from KITTI raw, "
        "as `insta-dm evaluate depth --kitti-raw` crops)",
        choices=("auto", "garg", "none"),
    )
    best_metric: str = _setting(
        "loss",
        "validation metric that picks RUN/checkpoints/best.pt (abs_rel... need depth ground truth)",
        choices=("loss", "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"),
    )
    arch: str = _setting("resnet18", "DepthNet architecture", choices=ARCHS)
    pretrained: str | None = _setting(
        "auto",
        "ResNet-18 ImageNet start: auto (torchvision's cached file when there, else from scratch, said in one "
        "line), imagenet (the cache, required), a state_dict file, or none",
    )
    threads: int = _setting(1, "torch CPU threads (0: one per core)", low=0)
    min_depth: float = _setting(0.01, "DepthNet's smallest depth (network units)", above=0.0)
    max_depth: float = _setting(100.0, "DepthNet's largest depth", above=0.0)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    resume: bool = _setting(False, "continue the run in --output from its last checkpoint")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name != "objective":
                _check(_flag(f.name), getattr(self, f.name), f.metadata)
        if self.min_depth >= self.max_depth:
            raise UserError(f"--min-depth must be below --max-depth, got {self.min_depth} and {self.max_depth}")
        if self.arch == "dispresnet" and self.pretrained not in (None, "none", "auto"):
            raise UserError("--pretrained: DispResNet has no ImageNet weights (use --arch resnet18)")
        if self.height % 32 or self.width % 32:
            raise UserError(f"--height and --width must be multiples of 32, got {self.height}x{self.width}")
        objective = self.objective
        if not (isinstance(objective.upscale, int) and objective.upscale >= 1):
            raise UserError(f"--upscale must be an integer >= 1, got {objective.upscale!r}")
        if objective.scales != 1 and self.arch != "resnet18":
            raise UserError(f"--scales {objective.scales}: multi-scale training needs --arch resnet18")
        for name in WEIGHT_HELP:
            value = getattr(objective.weights, name)
            if not math.isfinite(value):
                raise UserError(f"--{name}-weight must be finite, got {value}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The inverse of :meth:`to_dict`."""
        values = dict(values)
        # Runs written before the depth range was an option trained with DepthNet's old 0.1 .. 100.
        values.setdefault("min_depth", 0.1)
        values.setdefault("max_depth", 100.0)
        # ... and before the Pose-Nets had their own learning rate, with DepthNet's.
        values.setdefault("pose_lr_scale", 1.0)
        objective = dict(values.pop("objective", {}))
        # ... and before L_h's height was fitted, with the learned p_h.
        objective.setdefault("object_height", "learned")
        # ... and before L_m, without it.
        weights = LossWeights(**{"stillness": 0.0, **objective.pop("weights", {})})
        return cls(**values, objective=ObjectiveConfig(weights=weights, **objective))


def build_model(cfg: TrainConfig) -> InstaDM:
    """DepthNet, Ego-PoseNet and Obj-PoseNet as the configuration says, around the objective."""
    from insta_dm.model import InstaDM
    from insta_dm.models import build_depth_net, build_pose_net

    pretrained, _ = resolve_init(cfg.pretrained, cfg.arch)
    depth_net = build_depth_net(
        arch=cfg.arch,
        pretrained=pretrained,
        min_depth=cfg.min_depth,
        max_depth=cfg.max_depth,
        scales=cfg.objective.scales,
    )
    return InstaDM(depth_net, build_pose_net(), build_pose_net(), cfg.objective)


def resolve_init(pretrained: str | None, arch: str = "resnet18", *, warn: bool = True) -> tuple[str | None, str]:
    """The encoder's starting weights: ``(weights file or "imagenet" or None, what config.json records)``.

    ``"auto"`` takes torchvision's cached ResNet-18 ImageNet file when it is there and otherwise says,
    in one warning (unless not ``warn``: the other processes of a torchrun job), that training
    starts from scratch and where the file would go.
    """
    from insta_dm.models import imagenet_weights_file

    if pretrained in (None, "none") or arch != "resnet18":
        return None, "random"
    if pretrained == "auto":
        path = imagenet_weights_file()
        if path.is_file():
            return str(path), f"imagenet: {path}"
        (log.warning if warn else log.debug)(
            "no ImageNet ResNet-18 weights at %s: training starts from scratch (random weights); "
            "put torchvision's resnet18-f37072fd.pth there for the paper's start",
            path,
        )
        return None, "random (no ImageNet weights file)"
    return pretrained, f"imagenet: {pretrained}"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check(flag: str, value: Any, metadata: Mapping[str, Any]) -> None:
    """``value`` within the range of its field's ``metadata`` (:func:`_setting`), else ValueError naming ``flag``."""
    low, above, high, choices = (metadata.get(k) for k in ("low", "above", "high", "choices"))
    if isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"{flag} must be finite, got {value}")
    if low is not None and not value >= low:
        raise UserError(f"{flag} must be >= {low}, got {value}")
    if above is not None and not value > above:
        raise UserError(f"{flag} must be > {above}, got {value}")
    if high is not None and not value <= high:
        raise UserError(f"{flag} must be <= {high}, got {value}")
    if choices is not None and value not in choices:
        raise UserError(f"{flag} must be one of {', '.join(choices)}, got {value!r}")


#: Help text of the objective's settings the command line offers (their defaults are
#: :class:`~insta_dm.settings.ObjectiveConfig`'s).
OBJECTIVE_HELP = {
    "instances": "instance masks (--no-instances: the whole image as background, the ablation's baseline)",
    "object_warp": "how object regions are synthesised: the paper's forward projection, or inverse warping",
    "instance_region": "where a forward-projected object reconstructs the view: where its warped mask lands "
    "(the paper's letter), or there and on its own mask in the destination only (the authors' practice)",
    "upscale": "forward projection's depth upsampling",
    "balance": "how the terms are balanced: the paper's text (means, 1 - SSIM, squared smoothness) or the authors' "
    "code (sums of the four directions' means, (1 - SSIM)/2, L1 smoothness over three frames)",
    "auto_mask": "the authors' auto-mask (pixels the unwarped source explains better are left out)",
    "forward_mask": "the authors' forward-warp validity mask (pixels no source pixel reaches are left out)",
    "min_reprojection": "monodepth2's per-pixel minimum: a target pixel counts only from the neighbour that "
    "reconstructs it better",
    "object_height": "L_h's object height p_h: fitted to each step's depths (the instances agree on one height) "
    "or the paper's learned parameter",
    "scales": "DepthNet scales the loss is computed at: 1 (the paper) to 4 (monodepth2's multi-scale, "
    "coarser disparities upsampled to full size; ResNet-18 only)",
}
#: Objective fields offered under another option name than their own (``--objective paper|authors``).
OPTION_NAMES = {"balance": "objective"}
#: Help text of the loss weights, offered as ``--<term>-weight`` (defaults: :class:`~insta_dm.settings.LossWeights`).
WEIGHT_HELP = {
    "photometric": "lambda_p",
    "geometric": "lambda_g",
    "smoothness": "lambda_s",
    "translation": "lambda_t",
    "height": "lambda_h",
    "stillness": "lambda_m, each object's displacement over its distance (not the paper's, 0 there: "
    "leaves parked cars' parallax to the camera's motion)",
}
#: Fields of the objective the command line does not offer: their defaults hold.
NOT_OFFERED = ("gamma", "height_prior")
_CHOICES = {
    "object_warp": OBJECT_WARPS,
    "instance_region": INSTANCE_REGIONS,
    "balance": BALANCES,
    "object_height": OBJECT_HEIGHTS,
}


@dataclass(frozen=True)
class TrainOption:
    """One option of ``insta-dm train`` and the field it sets.

    Attributes:
        name: the option's parameter name (``photometric_weight``); its flag is ``--photometric-weight``.
        path: the field it sets, from :class:`TrainConfig` down (``("objective", "weights", "photometric")``).
        default: the field's default; ``dataclasses.MISSING`` for a required option.
        kind: ``int``, ``float``, ``str`` or ``bool`` (an on/off flag pair).
        help: the help text.
        choices: the values allowed, or None.
        folder: the value names a folder.
    """

    name: str
    path: tuple[str, ...]
    default: Any
    kind: type
    help: str
    choices: tuple[str, ...] | None = None
    folder: bool = False

    @property
    def flag(self) -> str:
        return _flag(self.name)

    @property
    def required(self) -> bool:
        return self.default is dataclasses.MISSING


def _kind(f: dataclasses.Field) -> type:
    return str if f.default in (None, dataclasses.MISSING) else type(f.default)


def train_options() -> list[TrainOption]:
    """Every option of ``insta-dm train``, in :class:`TrainConfig`'s order (the objective's where
    its field stands)."""
    options = []
    for f in dataclasses.fields(TrainConfig):
        if f.name != "objective":
            meta = f.metadata
            options.append(
                TrainOption(f.name, (f.name,), f.default, _kind(f), meta["help"], meta["choices"], meta["folder"])
            )
            continue
        for g in dataclasses.fields(ObjectiveConfig):
            if g.name == "weights":
                for w in dataclasses.fields(LossWeights):
                    path = ("objective", "weights", w.name)
                    help = WEIGHT_HELP.get(w.name, "")
                    options.append(TrainOption(f"{w.name}_weight", path, w.default, float, help))
            elif g.name not in NOT_OFFERED:
                help = OBJECTIVE_HELP.get(g.name, "")
                path = ("objective", g.name)
                name = OPTION_NAMES.get(g.name, g.name)
                options.append(TrainOption(name, path, g.default, _kind(g), help, _CHOICES.get(g.name)))
    return options


def config_from_options(values: Mapping[str, Any]) -> TrainConfig:
    """The configuration of ``insta-dm train``'s option values (keyed by :attr:`TrainOption.name`;
    an option left out keeps its field's default).

    Raises:
        ValueError: a value out of its range (names the option).
    """
    nested: dict[str, Any] = {}
    for option in train_options():
        if option.name in values and option.path[:2] == ("objective", "weights"):
            _check(option.flag, values[option.name], {"low": 0.0})
        if option.name in values:
            *parents, leaf = option.path
            node = nested
            for parent in parents:
                node = node.setdefault(parent, {})
            node[leaf] = values[option.name]
    unknown = set(values) - {option.name for option in train_options()}
    if unknown:
        raise ValueError(f"not options of insta-dm train: {', '.join(sorted(unknown))}")
    try:
        return TrainConfig.from_dict(nested)
    except UserError:
        raise
    except ValueError as e:  # the objective's own checks (insta_dm.model) of a value given here
        raise UserError(str(e)) from None

"""``insta-dm``: the command line. It parses options and calls the library (train, evaluate, predict).

Heavy imports (torch, the networks) happen inside the commands, so ``--help`` is fast.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import click

from insta_dm.metrics import MAX_DEPTH, MIN_DEPTH
from insta_dm.odometry import SEGMENT_LENGTHS
from vis_annotate.errors import UserError

#: Every command's examples: the group's help lists them all, each command's help its own.
_EXAMPLES = [
    "insta-dm train --data kitti_vis --output runs/kitti --epochs 200 --epoch-size 1000",
    "insta-dm train --data kitti_vis --output runs/kitti --epochs 300 --resume",
    "insta-dm predict --checkpoint runs/kitti/checkpoints/step_00200000.pt --input clip.mp4 --output pred",
    "insta-dm evaluate depth --checkpoint runs/kitti/checkpoints/step_00200000.pt --kitti-raw /data/kitti_raw",
    "insta-dm evaluate depth --pred pred/depth --gt data/synth/gt/depth --masks kitti_vis",
    "insta-dm evaluate depth --kitti-raw /data/kitti_raw --pred predictions.npy --json",
    "insta-dm evaluate pose --pred pred/poses --gt /data/kitti_odometry/poses",
]


def _examples(command: str | None = None) -> str:
    """The help's epilog: the examples of ``command`` (every command's for None), unwrapped (``\\b``)."""
    chosen = [e for e in _EXAMPLES if command is None or e.split()[1] == command]
    return "\n\b\nExamples:\n" + "".join(f"  {e}\n" for e in chosen) if chosen else ""


class UsageError(click.ClickException):
    """An error in the input or the options: printed as one line, exit code 2."""

    exit_code = 2


@contextmanager
def user_errors() -> Iterator[None]:
    """A user's mistake (:class:`~vis_annotate.errors.UserError`), an OS error (names the path) or
    a missing package: one line and exit code 2, not a traceback. Anything else is a bug and keeps
    its traceback."""
    from vis_annotate.errors import error_line, is_user_error

    try:
        yield
    except Exception as e:
        if not is_user_error(e):
            raise
        raise UsageError(error_line(e)) from None


@click.group(epilog=_examples(), context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="vis-annotate")
@click.option("-v", "--verbose", is_flag=True, help="log every step")
def main(verbose: bool) -> None:
    """Self-supervised monocular depth, ego-motion and object motion in dynamic scenes (Insta-DM)
    trained on the video instance segmentation datasets vis-annotate writes."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )


def _train_options(f):
    """An option for each field of the training configuration; name, type, default and help text
    come from :func:`insta_dm.config.train_options` (the dataclasses' fields)."""
    from insta_dm.config import train_options

    for option in reversed(train_options()):
        names = [option.flag, option.name]
        # Settings that are on or off get both flags, whatever their default; --resume is an action.
        toggle = option.kind is bool and option.name != "resume"
        if toggle:
            names[0] = f"{option.flag}/--no-{option.flag[2:]}"
        if option.kind is bool:
            kind = bool
        elif option.folder:
            kind = click.Path(file_okay=False)
        elif option.choices:
            kind = click.Choice(list(option.choices))
        else:
            kind = option.kind
        if option.required:
            settings = {"required": True}
        elif option.kind is bool and not toggle:
            settings = {"is_flag": True}
        else:
            settings = {"default": option.default, "show_default": option.default is not None}
        f = click.option(*names, type=kind, help=option.help, **settings)(f)
    return f


@main.command(epilog=_examples("train"))
@_train_options
def train(**options) -> None:
    """Train DepthNet, Ego-PoseNet and Obj-PoseNet on a vis-annotate dataset (the paper's method)."""
    from insta_dm.config import config_from_options
    from insta_dm.train import NonFiniteLoss, TrainingInterrupted, resume_config
    from insta_dm.train import train as run_training

    ctx = click.get_current_context()
    given = {k: v for k, v in options.items() if ctx.get_parameter_source(k) == click.core.ParameterSource.COMMANDLINE}
    with user_errors():
        cfg = resume_config(options["output"], given) if options["resume"] else config_from_options(options)
        try:
            summary = run_training(cfg, echo=lambda line: click.echo(line, err=True))
        except NonFiniteLoss as e:
            click.echo(f"Error: {e}", err=True)
            raise SystemExit(1) from None
        except TrainingInterrupted as e:
            click.echo(str(e), err=True)
            raise SystemExit(e.exit_code) from None
    if not summary.main:  # another process of a torchrun job: rank 0 reports
        return
    best = summary.output / "checkpoints" / "best.pt"
    click.echo(
        f"trained to step {summary.step} (epoch {summary.epoch}); checkpoint: {summary.checkpoint}; "
        + (f"best by validation {cfg.best_metric}: {best}; " if best.is_file() else "")
        + f"metrics: {summary.output / 'metrics.jsonl'}; depth samples: {summary.output / 'samples'}"
    )


@main.group(epilog=_examples("evaluate"))
def evaluate() -> None:
    """Score depth maps and trajectories against ground truth."""


@evaluate.command("depth")
@click.option(
    "--pred",
    type=click.Path(),
    help="predicted depth .npy files (folder), or one [N, H, W] .npy with --kitti-raw",
)
@click.option("--checkpoint", type=click.Path(), help="a model (a .pt file, a run folder or its checkpoints/) instead of --pred")
@click.option(
    "--images", type=click.Path(), help="with --checkpoint and --gt: a vis-annotate dataset, frame folder or video"
)
@click.option("--device", default="auto", show_default=True, help="with --checkpoint: auto, cpu, cuda")
@click.option(
    "--gt", "gt_dir", type=click.Path(), help="ground-truth depth .npy files (metres, 0 = none), named as --pred"
)
@click.option(
    "--kitti-raw", type=click.Path(), help="KITTI raw root: ground truth from the velodyne scans of the split's frames"
)
@click.option("--split-file", type=click.Path(), help="with --kitti-raw: frames to evaluate [Eigen test split]")
@click.option(
    "--skip-missing",
    is_flag=True,
    help="with --kitti-raw: skip (and count) frames whose scan or calibration is missing",
)
@click.option(
    "--masks",
    type=click.Path(),
    help="instance masks by the same names (.png id maps, .npy), or a vis-annotate dataset",
)
@click.option(
    "--median-scaling/--no-median-scaling",
    default=True,
    show_default=True,
    help="per-image median scaling (off for metric models)",
)
@click.option(
    "--crop", type=click.Choice(["garg", "none"]), help="evaluation crop [garg with --kitti-raw, none otherwise]"
)
@click.option("--min-depth", type=float, default=MIN_DEPTH, show_default=True, help="metres")
@click.option("--max-depth", type=float, default=MAX_DEPTH, show_default=True, help="metres")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object: the seven metrics, count, skipped, extra")
def evaluate_depth_command(
    pred,
    checkpoint,
    images,
    device,
    gt_dir,
    kitti_raw,
    split_file,
    skip_missing,
    masks,
    median_scaling,
    crop,
    min_depth,
    max_depth,
    as_json,
) -> None:
    """The seven depth metrics of predicted depth maps.

    abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3 by the Eigen protocol: ground truth kept in
    (min, max) depth, per-image median scaling, predictions clipped to [min, max] after scaling,
    metrics averaged over images. With --masks, abs_rel also over background and object pixels.
    """
    with user_errors():
        from insta_dm import evaluate as ev
        from insta_dm.kitti import EIGEN_TEST_FILES, KittiGroundTruth, read_split_file
        from insta_dm.metrics import evaluate_depth

        if (gt_dir is None) == (kitti_raw is None):
            raise UserError("give either --gt DIR or --kitti-raw ROOT")
        if gt_dir is not None and (split_file or skip_missing):
            raise UserError("--split-file and --skip-missing go with --kitti-raw")
        if (pred is None) == (checkpoint is None):
            raise UserError("give either --pred (depth maps on disk) or --checkpoint (a model to run)")
        if checkpoint is not None and kitti_raw is None and images is None:
            raise UserError("--checkpoint with --gt needs --images (the frames to predict)")
        if images is not None and checkpoint is None:
            raise UserError("--images goes with --checkpoint")
        if masks is None and images is not None and (Path(images) / "instances").is_dir():
            masks = images  # a vis-annotate dataset brings its instances
        mask_folder = ev.MaskFolder(masks) if masks else None
        predictor = None
        if checkpoint is not None:
            from insta_dm.predict import Predictor

            predictor = Predictor(checkpoint, device=device)
        missing: list[str] = []
        if kitti_raw is not None:
            frames = read_split_file(split_file or EIGEN_TEST_FILES)
            ground_truth = KittiGroundTruth(kitti_raw, frames, skip_missing=skip_missing)
            if predictor is None:
                samples = ev.kitti_samples(ground_truth, pred, mask_folder)
            else:
                samples = ev.predicted_kitti_samples(predictor, ground_truth, mask_folder)
            missing = ground_truth.missing
        elif predictor is not None:
            from insta_dm.predict import read_input

            samples = ev.predicted_samples(predictor, read_input(images), gt_dir, mask_folder)
        else:
            samples = ev.folder_samples(pred, gt_dir, mask_folder)
        protocol = {
            "median_scaling": median_scaling,
            "crop": crop or ("garg" if kitti_raw else "none"),
            "min_depth": min_depth,
            "max_depth": max_depth,
        }
        result = evaluate_depth(samples, **protocol)
        report = ev.depth_report(result, protocol=protocol, missing=missing)
    click.echo(json.dumps(report, indent=2) if as_json else ev.format_depth(report))


@evaluate.command("pose")
@click.option(
    "--pred", required=True, type=click.Path(), help="predicted poses: a KITTI odometry file or a folder of <seq>.txt"
)
@click.option("--gt", "gt", required=True, type=click.Path(), help="ground-truth poses, the same layout as --pred")
@click.option(
    "--align",
    type=click.Choice(["scale", "none"]),
    default="scale",
    show_default=True,
    help="scale the trajectory before t_err / r_err (none: metric poses)",
)
@click.option("--snippet-length", type=int, default=5, show_default=True, help="frames per ATE snippet")
@click.option(
    "--segment-lengths",
    default=",".join(f"{x:g}" for x in SEGMENT_LENGTHS),
    show_default=True,
    help="t_err / r_err segment lengths, metres",
)
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def evaluate_pose_command(pred, gt, align, snippet_length, segment_lengths, as_json) -> None:
    """Snippet ATE and t_err / r_err of predicted trajectories.

    5-frame snippet ATE (SfMLearner) and t_err (%) / r_err (deg / 100 m) (KITTI devkit). Pose
    files hold one pose a line, the first three rows of T_w_c (12 numbers). Each predicted
    sequence needs its ground truth; several sequences are also pooled.
    """
    with user_errors():
        from insta_dm import evaluate as ev

        try:
            lengths = [float(x) for x in segment_lengths.split(",")]
        except ValueError:
            raise UserError(f"--segment-lengths: expected comma-separated metres, got {segment_lengths!r}") from None
        if not lengths or min(lengths) <= 0:
            raise UserError(f"--segment-lengths: expected positive lengths, got {segment_lengths!r}")
        protocol = {"align": align, "snippet_length": snippet_length, "segment_lengths": lengths}
        results = ev.evaluate_poses(
            ev.pose_pairs(pred, gt), align=align, snippet_length=snippet_length, lengths=lengths
        )
        report = ev.pose_report(results, protocol=protocol)
    click.echo(json.dumps(report, indent=2) if as_json else ev.format_poses(report))


@main.command(epilog=_examples("predict"))
@click.option(
    "--checkpoint",
    required=True,
    type=click.Path(),
    help="a RUN/checkpoints/*.pt file, or RUN or RUN/checkpoints (its newest)",
)
@click.option(
    "--input", "input_", required=True, type=click.Path(), help="a vis-annotate dataset, a folder of frames, or a video"
)
@click.option("--output", required=True, type=click.Path(file_okay=False), help="where depth, poses and motions go")
@click.option("--point-cloud", is_flag=True, help="also write a coloured .ply point cloud per frame")
@click.option("--every", type=int, default=1, show_default=True, help="a video or frame folder: every K-th frame")
@click.option("--fov", type=float, help="a video or frame folder without cam.txt: horizontal field of view, degrees")
@click.option("--device", default="auto", show_default=True, help="auto, cpu, cuda")
def predict(checkpoint, input_, output, point_cloud, every, fov, device) -> None:
    """Depth of every frame (.npy and a colour-mapped .png), the ego-motion trajectory of every
    sequence and, for annotated input, each object's 6-DoF motion between consecutive frames."""
    from insta_dm.predict import Predictor, read_input
    from insta_dm.predict import predict as run_prediction

    with user_errors():
        predictor = Predictor(checkpoint, device=device)
        sequences = read_input(input_, every=every, fov=fov)
        counts = run_prediction(predictor, sequences, output, point_cloud=point_cloud)
    written = ["depth/", "color/", "poses/"]
    written += ["objects/"] * any(seq.tracks is not None for seq in sequences) + ["points/"] * point_cloud
    click.echo(f"{sum(counts.values())} frame(s) of {len(counts)} sequence(s) -> {output} ({', '.join(written)})")


if __name__ == "__main__":
    main()

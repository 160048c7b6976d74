"""``vis-annotate``: the command line. It parses, resolves the configuration and calls the library.

Heavy imports (torch, the runner's stages) happen inside the commands, so ``--help`` is fast.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from vis_annotate.flow.config import flow_fields
from vis_annotate.models.config import segment_fields
from vis_annotate.track.config import tracker_fields

if TYPE_CHECKING:
    from vis_annotate.config import RunConfig

#: Every command's examples: the group's help lists them all, each command's help its own.
_EXAMPLES = [
    "vis-annotate demo",
    "vis-annotate synth data/synth --preset noisy",
    "vis-annotate run --dataset folder --input data/synth/input --output out \\\n"
    "      --detections data/synth/detections.json --flow dis --tau 0.5",
    "vis-annotate run --dataset kitti --input KITTI_RAW --output kitti_vis --tau 0.5",
    "vis-annotate run --dataset kitti --input KITTI_RAW --output kitti_vis --device cuda \\\n"
    "      --precision fp16 --batch-size 8",
    "vis-annotate run --dataset video --input dashcam.mp4 --output clip_vis --every 3 --fov 90",
    "vis-annotate evaluate --gt data/synth/gt --results out/mots",
    "vis-annotate status --output out",
    "vis-annotate merge --output out",
    "vis-annotate render out --seq seq0000 --flow --occlusion",
    "vis-annotate view out --serve",
    "vis-annotate fix out --edits out/edits/20261218-154500.json",
    "vis-annotate presets",
]


def _examples(command: str | None = None) -> str:
    """The help's epilog: the examples of ``command`` (every command's for None), unwrapped (``\\b``)."""
    chosen = [e for e in _EXAMPLES if command is None or e.split()[1] == command]
    return "\n\b\nExamples:\n" + "".join(f"  {e}\n" for e in chosen) if chosen else ""


class UserError(click.ClickException):
    """An error in the input or the options: printed as one line, exit code 2."""

    exit_code = 2


@contextmanager
def _user_errors() -> Iterator[None]:
    """Bad input, missing files or packages, an output that cannot be written: one line and exit
    code 2, not a traceback."""
    from vis_annotate.errors import error_line

    try:
        yield
    except (ValueError, OSError, ImportError) as e:
        raise UserError(error_line(e)) from None


def _tracker_options(f):
    """An option for each tracker setting the command line offers; name, type and help text come
    from :class:`~vis_annotate.track.config.TrackerConfig`, the bracket gives its default (a
    preset's ``[track]`` table may change it)."""
    for field in reversed(tracker_fields(cli_only=True)):
        flag = "--" + field.name.replace("_", "-")
        if isinstance(field.default, bool):
            names, kind = [f"{flag}/--no-{flag[2:]}", field.name], {"default": None}
            shown = "on" if field.default else "off"
        else:
            names, kind, shown = [flag, field.name], {"type": type(field.default)}, field.default
        f = click.option(*names, **kind, help=f"[preset: {shown}] {field.metadata['help']}")(f)
    return f


def _stage_options(fields: list[dataclasses.Field]) -> list:
    """An option for each setting of a stage's configuration (``SegmentConfig``, ``FlowConfig``)
    that the command line offers; flag, type, choices and help text come from the field, the
    bracket gives its default (a preset may change it)."""
    options = []
    for field in fields:
        meta = field.metadata
        if not meta["cli"]:
            continue
        if meta["choices"]:
            kind = click.Choice(list(meta["choices"]))
        elif meta["path"]:
            kind = click.Path(dir_okay=False)
        else:
            kind = type(field.default)
        if meta["each_preset"]:
            shown = f"[preset: {_by_preset(field.name, field.default)}] "
        else:
            shown = "" if field.default is None else f"[preset: {field.default}] "
        options.append(click.option("--" + field.name.replace("_", "-"), type=kind, help=shown + meta["help"]))
    return options


#: Where a preset file sets the run options whose help shows each preset's value.
_PRESET_KEYS = {
    "segmenter": ("segment", "method"), "flow": ("flow", "method"), "height": ("source", "height"),
    "width": ("source", "width"),
}  # fmt: skip


@functools.cache
def _by_preset(name: str, default: Any) -> str:
    """What the shipped presets set ``name`` to, for a help text: ``kitti, video maskrcnn; folder
    coco-json`` (None: the frames' own size). Read from the files themselves: importing
    vis_annotate.config here would triple the time ``--help`` takes."""
    import tomllib
    from importlib import resources

    section, key = _PRESET_KEYS[name]
    groups: dict[str, list[str]] = {}
    for entry in sorted(resources.files("vis_annotate.pipelines").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            value = tomllib.loads(entry.read_text()).get(section, {}).get(key, default)
            groups.setdefault("the frames' size" if value is None else str(value), []).append(entry.name[:-5])
    return "; ".join(f"{', '.join(presets)} {value}" for value, presets in groups.items())


def _run_options(f):
    """The options of ``run``: the dataset preset, where things are, and each stage's settings."""
    options = [
        click.option(
            "--dataset", default="folder", show_default=True, help="preset in pipelines/ (see `vis-annotate presets`)"
        ),
        click.option(
            "--input", "input_", required=True, type=click.Path(), help="input folder (video: also a video file)"
        ),
        click.option("--output", required=True, type=click.Path(file_okay=False), help="output dataset folder"),
        *_stage_options(segment_fields()),
        click.option(
            "--height",
            type=int,
            help=f"[preset: {_by_preset('height', None)}] resize frames to this height (with --width); "
            "intrinsics follow",
        ),
        click.option("--width", type=int, help=f"[preset: {_by_preset('width', None)}] resize frames to this width"),
        click.option(
            "--crop-bottom",
            type=float,
            help="[preset: 0; cityscapes 0.25] cut this fraction of the rows off the bottom (the car hood) first",
        ),
        click.option("--every", type=int, help="[preset: 1] keep every K-th frame (stems keep the original index)"),
        click.option(
            "--drop-static-frames/--keep-static-frames",
            default=None,
            help="[preset: kitti, cityscapes drop] drop frames where the camera does not move",
        ),
        click.option("--camera", type=click.Choice(["02", "03"]), help="KITTI raw: one colour camera [default: both]"),
        click.option("--fx", type=float, help="folder/video: focal length, pixels of the input frames"),
        click.option("--fy", type=float, help="folder/video: [default: fx]"),
        click.option("--cx", type=float, help="folder/video: principal point x, pixels [default: the centre]"),
        click.option("--cy", type=float, help="folder/video: principal point y, pixels [default: the centre]"),
        click.option("--fov", type=float, help="folder/video: horizontal field of view, degrees (instead of --fx)"),
        *_stage_options(flow_fields()),
        click.option(
            "--device",
            help="[preset: auto] where Mask R-CNN and RAFT run: auto (CUDA when there is one), cpu, cuda, cuda:N",
        ),
        click.option(
            "--precision",
            type=click.Choice(["fp32", "fp16"]),
            help="[preset: fp32] fp16: Mask R-CNN and RAFT under CUDA autocast (CUDA only)",
        ),
        click.option(
            "--batch-size",
            type=click.IntRange(min=1),
            help="[preset: 4] frames per Mask R-CNN / RAFT pass (RAFT: each frame's forward and backward flow)",
        ),
        click.option(
            "--occlusion", type=click.Choice(["instadm", "unflow"]), help="[preset: instadm] forward-backward rule"
        ),
        click.option("--val-fraction", type=float, help="[preset: 0.1] share of drives in val.txt"),
        click.option(
            "--exclude-eigen-test/--include-eigen-test",
            default=None,
            help="[preset: kitti on] keep the 28 Eigen test drives out of train.txt and val.txt",
        ),
        click.option(
            "--ytvis-classes",
            type=click.Choice(["coco", "2019", "2021"]),
            help="[preset: coco] youtube_vis.json's categories: COCO ids, or the YouTube-VIS 2019 / 2021 class list "
            "(tracks of classes it lacks left out of that file)",
        ),
    ]
    f = _tracker_options(f)  # decorators apply bottom-up: the tracker's options come last in --help
    for option in reversed(options):
        f = option(f)
    return f


def _output_option(f):
    """``--output OUT`` of ``status`` and ``merge``: they read the rest from the run recorded there."""
    return click.option(
        "--output",
        required=True,
        type=click.Path(file_okay=False),
        help="the output folder of a run (its options are read from OUT/.state/run.json)",
    )(f)


def _recorded_plan(output: str):
    from vis_annotate.run.plan import build_plan, recorded_config

    with _user_errors():
        return build_plan(recorded_config(output))


def _config(dataset, input_, output, **kw):
    from vis_annotate.config import resolve_config

    with _user_errors():
        return resolve_config(dataset, input_, output, **kw)


@click.group(epilog=_examples(), context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="vis-annotate")
@click.option("-v", "--verbose", is_flag=True, help="log every step")
def main(verbose: bool) -> None:
    """Turn videos into video instance segmentation datasets (KITTI-VIS / Cityscapes-VIS for
    Insta-DM, KITTI-MOTS, YouTube-VIS)."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )


def _dry_run(cfg: RunConfig, shard: tuple[int, int], force: bool, discard_edits: bool) -> None:
    """What `run` would do: the sequences it would annotate and skip, and the refusal it would
    stop with where it would annotate sequences corrected by `vis-annotate fix` again."""
    from vis_annotate.fix.record import EditsWouldBeLost, applied_edits, refuse_to_undo
    from vis_annotate.run.plan import build_plan

    plan = build_plan(cfg, shard, force=force)
    frames = ""
    if plan.frames:
        mine = sum(plan.frames[p.name] for p in plan.todo + plan.skipped)
        frames = f" ({mine} of {sum(plan.frames.values())} frames)"
    click.echo(f"shard {shard[0]}/{shard[1]}{frames}: {len(plan.todo)} to annotate, {len(plan.skipped)} already done")
    for planned in plan.todo:
        if applied_edits(cfg.output, planned.name) and not discard_edits:
            click.echo(f"  refuse   {planned.name} (corrected by `vis-annotate fix`)")
        else:
            click.echo(f"  annotate {planned.name}")
    for planned in plan.skipped:
        click.echo(f"  skip     {planned.name}")
    try:
        refuse_to_undo(cfg.output, [p.name for p in plan.todo], discard_edits)
    except EditsWouldBeLost as e:
        click.echo(f"the run would stop: {e}")


@main.command(epilog=_examples("run"))
@_run_options
@click.option("--jobs", type=int, default=1, show_default=True, help="sequences annotated in parallel")
@click.option(
    "--shard",
    help="K/N: this machine is shard K of N (0 <= K < N); sequences go to shards by frame count. "
    "Default: a SLURM job array's task, or a Kubernetes Indexed Job's JOB_COMPLETION_INDEX",
)
@click.option(
    "--shard-count",
    type=int,
    help="N of a Kubernetes Indexed Job (its completions), whose pods get K from JOB_COMPLETION_INDEX "
    "[default: $VIS_ANNOTATE_SHARD_COUNT]",
)
@click.option("--force", is_flag=True, help="redo sequences that are already done")
@click.option("--fail-fast", is_flag=True, help="stop at the first failing sequence")
@click.option("--dry-run", is_flag=True, help="print what would be done and exit")
@click.option(
    "--discard-edits", is_flag=True, help="annotate sequences corrected by `vis-annotate fix` again, dropping the edits"
)
def run(jobs, shard, shard_count, force, fail_fast, dry_run, discard_edits, **kw) -> None:
    """Annotate every sequence of INPUT into the dataset OUTPUT (resumable)."""
    from vis_annotate.run import runner

    cfg = _config(**kw)
    with _user_errors():
        shard_ = runner.parse_shard(shard, shard_count)
        if dry_run:
            _dry_run(cfg, shard_, force, discard_edits)
            return
        summary = runner.run(
            cfg,
            shard=shard_,
            jobs=jobs,
            force=force,
            fail_fast=fail_fast,
            progress=True,
            discard_edits=discard_edits,
        )
    if summary.merged:
        outcome = "dataset files written"
    elif summary.done or summary.skipped or summary.busy:
        outcome = "other sequences pending, dataset files not written yet"
    else:
        outcome = "no sequence done, dataset files not written"
    busy = f", {len(summary.busy)} left to another run writing them" if summary.busy else ""
    empty = f" ({len(summary.empty)} without any track: see the warnings)" if summary.empty else ""
    click.echo(
        f"{len(summary.done)} annotated{empty}, {len(summary.skipped)} already done, {len(summary.failed)} failed{busy}; "
        f"{outcome}"
    )
    for name in summary.failed:
        click.echo(f"  failed: {name} (see {Path(cfg.output) / runner.STATE / name / 'failed.json'})", err=True)
    for name in summary.busy:
        click.echo(f"  busy: {name} (see {Path(cfg.output) / runner.STATE / name / 'lock.json'})", err=True)
    if summary.failed or summary.busy:
        sys.exit(1)


@main.command(epilog=_examples("status"))
@_output_option
def status(output) -> None:
    """Done / failed / pending sequences of the run in OUTPUT, across all shards."""
    plan = _recorded_plan(output)
    with _user_errors():
        states = plan.states()
    for state, names in states.items():
        click.echo(
            f"{state}: {len(names)}"
            + (f"  ({', '.join(names[:10])}{' ...' if len(names) > 10 else ''})" if names else "")
        )


@main.command(epilog=_examples("merge"))
@_output_option
def merge(output) -> None:
    """Write youtube_vis.json, train.txt/val.txt and manifest.json of the run in OUTPUT once all
    shards are done."""
    from vis_annotate.run import runner

    plan = _recorded_plan(output)
    with _user_errors():
        merged = runner.merge(plan)
    if not merged:
        with _user_errors():
            states = plan.states()
        if states["pending"]:
            raise UserError(
                f"{len(states['pending'])} sequence(s) still pending: run `vis-annotate status --output {output}`"
            )
        raise UserError(f"no sequence of the run in {output} is done: nothing to merge")
    click.echo(f"dataset files written to {plan.cfg.output}")


@main.command(epilog=_examples("evaluate"))
@click.option(
    "--gt",
    "gt_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False),
    help="folder of <seq>.txt KITTI-MOTS ground truth",
)
@click.option(
    "--results",
    "results_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False),
    help="folder of <seq>.txt KITTI-MOTS results (OUT/mots)",
)
@click.option("--json", "as_json", is_flag=True, help="print the scores as JSON")
def evaluate(gt_dir, results_dir, as_json) -> None:
    """Score KITTI-MOTS tracks with TrackEval: HOTA, DetA, AssA, IDF1, IDSW, sMOTSA."""
    from vis_annotate.evaluate import evaluate_mots, format_scores

    with _user_errors():
        scores = evaluate_mots(gt_dir, results_dir)
    click.echo(json.dumps(scores, indent=2) if as_json else format_scores(scores))


@main.command(epilog=_examples("synth"))
@click.argument("out", type=click.Path(file_okay=False))
@click.option(
    "--preset",
    default="noisy",
    show_default=True,
    help="2D moving rectangles: clean, noisy, fast, crowded; 3D driving scenes with depth, poses and "
    "object motion: driving, driving-clean, driving-dense, driving-static",
)
@click.option("--sequences", type=int, default=3, show_default=True)
@click.option("--frames", type=int, default=40, show_default=True)
@click.option("--height", type=int, default=256, show_default=True)
@click.option("--width", type=int, default=832, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--overwrite", is_flag=True, help="replace a synthetic set already in OUT")
def synth(out, preset, sequences, frames, height, width, seed, overwrite) -> None:
    """Write synthetic videos with ground truth: OUT/input, OUT/detections.json, OUT/gt (the driving
    presets add OUT/gt/depth, OUT/gt/poses and OUT/gt/objects).

    \b
    vis-annotate synth data/drive --preset driving --sequences 4 --frames 60
    """
    from vis_annotate.synth import generate

    with _user_errors():
        generate(
            Path(out),
            preset=preset,
            sequences=sequences,
            frames=frames,
            height=height,
            width=width,
            seed=seed,
            overwrite=overwrite,
            progress=True,
        )
    click.echo(f"wrote {sequences} sequence(s) of {frames} frames to {out} ({preset})")


@main.command(epilog=_examples("demo"))
@click.option("--out", default="demo", show_default=True, type=click.Path(file_okay=False), help="working folder")
@click.option("--preset", default="noisy", show_default=True, help="synthetic scene preset")
@click.option("--sequences", type=int, default=3, show_default=True, help="synthetic sequences to make")
@click.option("--frames", type=int, default=40, show_default=True, help="frames per sequence")
@click.option("--jobs", type=int, default=1, show_default=True, help="sequences annotated in parallel processes")
@click.option(
    "--overwrite", is_flag=True, help="replace OUT/synth and OUT/dataset made by another command or other options"
)
def demo(out, preset, sequences, frames, jobs, overwrite) -> None:
    """Synthesise videos, annotate them, and score the tracks against the ground truth.

    OUT/synth and OUT/dataset are written; OUT/demo.json records the options, and a demo with
    other options (or a folder another command made) is refused without --overwrite, so data a
    training run in OUT points at is not silently replaced.
    """
    from vis_annotate.evaluate import evaluate_mots, format_scores
    from vis_annotate.run import runner
    from vis_annotate.synth import generate

    root = Path(out)
    options = {"preset": preset, "sequences": sequences, "frames": frames}
    with _user_errors():
        _check_demo_folder(root, options, overwrite)
    cfg = _config(
        "synthetic", root / "synth" / "input", root / "dataset", detections=str(root / "synth" / "detections.json")
    )
    with _user_errors():
        (root / DEMO_RECORD).unlink(missing_ok=True)
        generate(root / "synth", preset=preset, sequences=sequences, frames=frames, overwrite=True, progress=True)
        summary = runner.run(cfg, jobs=jobs, force=True, progress=True)
        if summary.failed:
            raise UserError(f"sequences failed: {summary.failed} (see {root / 'dataset' / runner.STATE})")
        (root / DEMO_RECORD).write_text(json.dumps(options, indent=2) + "\n")
        click.echo(f"dataset written to {root / 'dataset'}")
        click.echo(format_scores(evaluate_mots(root / "synth" / "gt", root / "dataset" / "mots")))


DEMO_RECORD = "demo.json"


def _check_demo_folder(root: Path, options: dict, overwrite: bool) -> None:
    """Refuse (without ``overwrite``) to replace OUT/synth or OUT/dataset unless an earlier demo
    with the same options made them (it would write the same files again), and to write into a
    dataset of `vis-annotate run`.

    Raises:
        FileExistsError: names what is there and who made it.
    """
    if overwrite:
        return
    if (root / ".state").is_dir():
        raise FileExistsError(
            f"{root} is a dataset `vis-annotate run` wrote: the demo would add its synth/ and dataset/ to it; "
            "choose another --out (or pass --overwrite to write them there anyway)"
        )
    present = [name for name in ("synth", "dataset") if (root / name).exists()]
    if not present:
        return
    try:
        recorded = json.loads((root / DEMO_RECORD).read_text())
    except (OSError, ValueError):
        recorded = None
    if recorded == options:
        return
    made_by = (
        "a demo with " + ", ".join(f"{k} {v}" for k, v in recorded.items())
        if isinstance(recorded, dict)
        else "another command"
    )
    raise FileExistsError(
        f"{root} already holds {' and '.join(present)} made by {made_by}: pass --overwrite to replace "
        f"{'them' if len(present) > 1 else 'it'}, or choose another --out"
    )


@main.command(epilog=_examples("render"))
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--seq", "names", multiple=True, help="a sequence to render (repeatable; default: all)")
@click.option("--mp4", is_flag=True, help="one MP4 per sequence (OUT/render/<seq>.mp4) instead of JPEG frames")
@click.option("--flow", is_flag=True, help="add a panel of the forward flow (Middlebury colour wheel)")
@click.option("--occlusion", is_flag=True, help="add a panel of the pixels hidden in the next frame")
@click.option("--fps", type=float, default=10.0, show_default=True, help="frame rate of the MP4")
@click.option("--dest", type=click.Path(file_okay=False), help="output folder  [default: OUT/render]")
@click.option("--jobs", type=int, default=1, show_default=True, help="sequences rendered in parallel")
def render(out, names, mp4, flow, occlusion, fps, dest, jobs) -> None:
    """Draw the tracks of a dataset over its frames: OUT/render/<seq>/<frame>.jpg or <seq>.mp4."""
    from vis_annotate.render import render_dataset

    with _user_errors():
        written = render_dataset(
            out,
            names,
            dest,
            mp4=mp4,
            flow=flow,
            occlusion=occlusion,
            fps=fps,
            jobs=jobs,
            progress=True,
        )
    for path in written:
        click.echo(f"wrote {path}")


@main.command(epilog=_examples("view"))
@click.argument("out", type=click.Path(file_okay=False))
@click.option(
    "--serve",
    "port",
    type=click.IntRange(0, 65535),
    is_flag=False,
    flag_value=8000,
    default=None,
    metavar="[PORT]",
    help="serve the viewer on http://127.0.0.1:PORT (PORT 8000 when left out; 0 picks a free one)",
)
@click.option(
    "--max-width", type=int, help="shrink wider frames to this width [default: as the viewer was written, else 832]"
)
@click.option("--jobs", type=int, default=1, show_default=True, help="sequences written in parallel")
def view(out, port, max_width, jobs) -> None:
    """Write the browser viewer of a dataset to OUT/viewer/ (open index.html, or --serve it)."""
    from vis_annotate.viewer import HOST, make_server, write_viewer

    with _user_errors():
        index = write_viewer(out, max_width=max_width, jobs=jobs, progress=True)
    if port is None:
        click.echo(f"viewer written: open {index.resolve().as_uri()}")
        return
    try:
        server = make_server(index.parent, port)
    except OSError as e:
        raise UserError(
            f"cannot serve on {HOST}:{port} ({e.strerror or e}); choose another port with --serve PORT"
        ) from None
    with server:
        click.echo(
            f"serving {index.parent} at http://{HOST}:{server.server_port}/ (Ctrl-C to stop); "
            f"edits saved in the page go to {Path(out) / 'edits'}/"
        )
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass


@main.command(epilog=_examples("fix"))
@click.argument("out", type=click.Path(file_okay=False))
@click.option(
    "--edits",
    "edits_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="the edit file (the viewer's export, or OUT/edits/<time>.json of its --serve save)",
)
@click.option("--check", is_flag=True, help="only check the edits against the dataset; write nothing")
def fix(out, edits_path, check) -> None:
    """Apply track edits to the dataset OUT and rewrite every file made from its tracks."""
    from vis_annotate.fix import fix as apply_fix

    with _user_errors():
        summary = apply_fix(out, edits_path, check=check)
    for name in summary.already:
        click.echo(f"{name}: {edits_path} was applied before; left as it is")
    for name, count in summary.fixed.items():
        if check:
            click.echo(f"{name}: {count} edit(s) check out")
            continue
        ids = summary.ids[name]
        changed = {old: new for old, new in ids.items() if old != new}
        renumbered = ", ".join(f"{old}->{new}" for old, new in changed.items()) or "none changed"
        click.echo(f"{name}: {count} edit(s) applied; {len(ids)} tracks, ids renumbered by size: {renumbered}")
    if summary.dataset_files:
        viewer = "; viewer updated" if summary.viewer else ""
        click.echo(f"manifest.json and youtube_vis.json written to {out}{viewer}")
    elif not check:
        click.echo("nothing to change")


@main.command(epilog=_examples("presets"))
def presets() -> None:
    """List the dataset presets of pipelines/."""
    from vis_annotate.config import describe_preset, preset_names

    for name in preset_names():
        click.echo(f"{name:12s} {describe_preset(name)}")


if __name__ == "__main__":
    main()

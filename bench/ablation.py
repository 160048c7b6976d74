"""The paper's ablation on synthetic driving scenes with true depth: does forward projection of
instances help depth on moving objects? Over several seeds, beside a constant depth map.

Three models trained on the same annotated scenes with the same steps, per seed:

(a) no instance knowledge (``--no-instances``: the whole image is background),
(b) instances, objects inverse-warped (``--object-warp inverse``),
(c) instances, objects forward-projected (the full method),

then evaluated on held-out scenes (other synth seeds) against their true depth: abs_rel, sq_rel,
rmse and delta<1.25 over all pixels, the background and the objects (the held-out scenes'
instances as vis-annotate annotated them), by the standard protocol (per-image median scaling,
depth capped at 80 m), as mean and standard deviation over the seeds. A constant depth map (every
pixel the same depth, then median-scaled) is scored beside them: a model above it has learnt nothing.

Side runs (``--side``, one seed) choose the defaults: (a) and (c) with both of the authors' masks
on (``masks``: ``--auto-mask --forward-mask``) or both off (``nomask``), with the authors'
balance of the terms (``authors``: ``--objective authors``), and with the paper's learned height
prior (``learned``: ``--object-height learned``) and without the stillness prior (``nostill``:
``--stillness-weight 0``, the paper's objective); these two matter to (b) and (c) only, so side
them with ``--side-variants b,c``. Runs go ``--jobs`` at a time, each with ``--threads``
torch threads; finished runs and their scores are kept under ``--out`` and reused. A larger
``--steps`` on the same ``--out`` continues each run from its last checkpoint (with the learning
rate its schedule has reached: halved at the end of each run's budget) and scores it again.

    python bench/ablation.py --steps 200              # CPU budget: 64x192, seeds 0,1,2, three runs at once
    python bench/ablation.py --size 256x832 --steps 20000 --device cuda --jobs 1 --threads 0
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BIN = Path(sys.executable).parent
VARIANTS = {
    "a": ("(a) no instances", ["--no-instances"]),
    "b": ("(b) instances, inverse warp", ["--object-warp", "inverse"]),
    "c": ("(c) instances, forward projection", []),
}
SIDE = {
    "masks": ("authors' masks on", ["--auto-mask", "--forward-mask"]),
    "nomask": ("authors' masks off", ["--no-auto-mask", "--no-forward-mask"]),
    "authors": ("authors' balance", ["--objective", "authors"]),
    "learned": ("learned p_h", ["--object-height", "learned"]),
    "nostill": ("no L_m", ["--stillness-weight", "0"]),
}
#: The paper's Table (KITTI Eigen, DispResNet, with geometric consistency): abs_rel all / bg / obj.
PAPER = {"a": (0.137, 0.124, 0.309), "b": (0.146, 0.131, 0.362), "c": (0.124, 0.119, 0.178)}
METRICS = ("abs_rel", "sq_rel", "rmse", "a1")
REGIONS = ("all", "background", "objects")


def _run(*args: str) -> str:
    result = subprocess.run([str(a) for a in args], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"failed: {' '.join(map(str, args))}\n{result.stderr[-2000:]}")
    return result.stdout


def _scenes(root: Path, preset: str, sequences: int, frames: int, size: tuple[int, int], seed: int) -> Path:
    """Synthesise and annotate (imported detections, DIS flow) one set of driving scenes."""
    if not (root / "vis" / "manifest.json").is_file():
        _run(BIN / "vis-annotate", "synth", root / "synth", "--preset", preset, "--sequences", sequences,
             "--frames", frames, "--height", size[0], "--width", size[1], "--seed", seed, "--overwrite")  # fmt: skip
        _run(BIN / "vis-annotate", "run", "--dataset", "folder", "--input", root / "synth" / "input",
             "--detections", root / "synth" / "detections.json", "--output", root / "vis")  # fmt: skip
    return root


def _scores(report: dict) -> dict[str, dict[str, float]]:
    regions = report["extra"]["regions"]
    out = {"all": {m: report[m] for m in METRICS}}
    out.update({r: {m: regions[r][m] for m in METRICS} for r in REGIONS[1:]})
    return out


def _constant_map(test_set: Path, out: Path) -> dict[str, dict[str, float]]:
    """Scores of a constant depth map (median scaling turns it into the image's median depth)."""
    scores = out / "constant.json"
    if not scores.is_file():
        pred = out / "constant"
        gt = test_set / "synth" / "gt" / "depth"
        for path in gt.rglob("*.npy"):
            target = pred / path.relative_to(gt)
            target.parent.mkdir(parents=True, exist_ok=True)
            np.save(target, np.full(np.load(path).shape, 10.0, np.float32))
        report = json.loads(
            _run(BIN / "insta-dm", "evaluate", "depth", "--pred", pred, "--gt", gt, "--masks", test_set / "vis", "--json")
        )
        scores.write_text(json.dumps(_scores(report)))
    return json.loads(scores.read_text())


def _train_command(args, run_dir: Path, train_set: Path, flags: list[str], seed: int) -> list[str]:
    height, width = args.height, args.width
    epochs = args.steps // args.epoch_size
    resume, decay_every = [], max(1, epochs)
    if (run_dir / "checkpoints").is_dir():
        # A continued run keeps its schedule (insta-dm train refuses another): its rate was halved
        # at the end of its first budget and stays so.
        resume = ["--resume"]
        decay_every = json.loads((run_dir / "config.json").read_text())["config"]["lr_decay_every"]
    return [str(a) for a in (
        BIN / "insta-dm", "train", "--data", train_set / "vis", "--output", run_dir,
        "--epochs", epochs, "--epoch-size", args.epoch_size,
        "--batch-size", args.batch_size, "--height", height, "--width", width, "--lr", args.lr,
        "--lr-decay-every", decay_every, "--seed", seed, "--threads", args.threads,
        "--device", args.device, "--log-every", 10, "--val-batches", 0, *resume, *args.base, *flags,
    )]  # fmt: skip


def _evaluate(args, run_dir: Path, test_set: Path) -> dict:
    checkpoint = run_dir / "checkpoints" / f"step_{args.steps:08d}.pt"
    return json.loads(_run(
        BIN / "insta-dm", "evaluate", "depth", "--checkpoint", checkpoint, "--images", test_set / "vis",
        "--gt", test_set / "synth" / "gt" / "depth", "--device", args.device, "--json",
    ))  # fmt: skip


def _runs(args) -> list[tuple[str, int, list[str]]]:
    """``(key, seed, flags)`` of every run: the variants on every seed (in ``--seeds`` order), then the
    side runs on ``--side-seed`` (default: the first seed)."""
    runs = [(v, s, VARIANTS[v][1]) for s in args.seeds for v in args.variants]
    seed = args.side_seed if args.side_seed is not None else args.seeds[0]
    return runs + [(f"{v}-{side}", seed, VARIANTS[v][1] + SIDE[side][1]) for side in args.side for v in args.side_variants]


def _execute(args, train_set: Path, test_set: Path) -> dict[tuple[str, int], dict]:
    """Train what is missing (``--jobs`` at a time), then score every run; results cached as JSON."""
    pending, results = [], {}
    for key, seed, flags in _runs(args):
        run_dir = args.out / "runs" / f"{key}_s{seed}"
        scores = run_dir / f"scores_{args.steps}.json"
        if scores.is_file():
            results[key, seed] = json.loads(scores.read_text())
        else:
            pending.append((key, seed, flags, run_dir))
    active: list[tuple[subprocess.Popen, tuple, float]] = []
    while pending or active:
        while pending and len(active) < args.jobs:
            key, seed, flags, run_dir = job = pending.pop(0)
            run_dir.mkdir(parents=True, exist_ok=True)
            log = (run_dir / "train.log").open("a")
            cmd = _train_command(args, run_dir, train_set, flags, seed)
            print(f"start {key} seed {seed}: {' '.join(cmd[1:])}", flush=True)
            final = run_dir / "checkpoints" / f"step_{args.steps:08d}.pt"
            cmd = ["true"] if final.is_file() else cmd
            active.append((subprocess.Popen(cmd, stdout=log, stderr=log), job, time.time()))
        time.sleep(5)
        for proc, job, t0 in list(active):
            if proc.poll() is None:
                continue
            active.remove((proc, job, t0))
            key, seed, _, run_dir = job
            if proc.returncode != 0:
                print(f"FAILED {key} seed {seed}: see {run_dir / 'train.log'}", flush=True)
                continue
            report = _evaluate(args, run_dir, test_set)
            result = {"scores": _scores(report), "count": report["count"], "seconds": time.time() - t0}
            (run_dir / f"scores_{args.steps}.json").write_text(json.dumps(result))
            results[key, seed] = result
            print(f"done {key} seed {seed} in {result['seconds']:.0f} s: abs_rel "
                  + " / ".join(f"{result['scores'][r]['abs_rel']:.3f}" for r in REGIONS), flush=True)  # fmt: skip
    return results


def _cell(values: list[float]) -> str:
    if not values:
        return "-"
    mean = statistics.fmean(values)
    return f"{mean:.3f} ± {statistics.stdev(values):.3f}" if len(values) > 1 else f"{mean:.3f}"


def _table(results: dict[tuple[str, int], dict], constant: dict, keys: list[tuple[str, str]]) -> str:
    head = "| run | seeds | " + " | ".join(f"{m} {r[:3]}" for m in METRICS for r in ("all", "bg", "obj")) + " |"
    lines = [head, "|" + "---|" * (2 + 3 * len(METRICS))]
    for key, name in keys:
        seeds = sorted(s for k, s in results if k == key)
        if not seeds:
            continue
        cells = [
            _cell([results[key, s]["scores"][r][m] for s in seeds]) for m in METRICS for r in REGIONS
        ]
        lines.append(f"| {name} | {','.join(map(str, seeds))} | " + " | ".join(cells) + " |")
    cells = [f"{constant[r][m]:.3f}" for m in METRICS for r in REGIONS]
    lines.append("| constant depth map | - | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("bench/_ablation"), help="work folder (kept for reruns)")
    parser.add_argument("--preset", default="driving", help="vis-annotate synth preset")
    parser.add_argument("--size", default="64x192", help="HxW of scenes and training")
    parser.add_argument("--train-sequences", type=int, default=8)
    parser.add_argument("--test-sequences", type=int, default=3)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--steps", type=int, default=200, help="training steps (batches) per model")
    parser.add_argument("--epoch-size", type=int, default=100)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--lr", type=float, default=2e-4)
    parser.add_argument("--seeds", default="0,1,2", help="training seeds (comma-separated)")
    parser.add_argument("--variants", default="a,b,c", help="of a, b, c")
    parser.add_argument("--side", default="masks,authors", help="side runs of SIDE ('' none)")
    parser.add_argument("--side-variants", default="a,c", help="the variants the side runs vary")
    parser.add_argument("--side-seed", type=int, help="seed of the side runs [the first of --seeds]")
    parser.add_argument("--base", default="", help="extra insta-dm train options for every run (one string)")
    parser.add_argument("--jobs", type=int, default=2, help="runs trained at once")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (insta-dm train --threads)")
    parser.add_argument("--device", default="auto")
    args = parser.parse_args()
    args.height, args.width = (int(x) for x in args.size.split("x"))
    args.seeds = [int(s) for s in args.seeds.split(",")]
    args.variants = [v for v in args.variants.split(",") if v]
    args.side = [s for s in args.side.split(",") if s]
    args.side_variants = [v for v in args.side_variants.split(",") if v]
    args.base = args.base.split()
    if args.steps % args.epoch_size:
        raise SystemExit("--steps must be a multiple of --epoch-size")

    t0 = time.time()
    size = (args.height, args.width)
    train_set = _scenes(args.out / "train", args.preset, args.train_sequences, args.frames, size, 1000)
    test_set = _scenes(args.out / "test", args.preset, args.test_sequences, args.frames, size, 2000)
    print(f"scenes ready in {time.time() - t0:.0f} s: {args.train_sequences} training and "
          f"{args.test_sequences} held-out sequences of {args.frames} frames at {args.size}", flush=True)  # fmt: skip
    constant = _constant_map(test_set, args.out)
    results = _execute(args, train_set, test_set)

    keys = [(v, VARIANTS[v][0]) for v in args.variants]
    keys += [(f"{v}-{s}", f"{VARIANTS[v][0][:3]} {SIDE[s][0]}") for s in args.side for v in args.side_variants]
    print(f"\n{args.steps} steps of batch {args.batch_size} at {args.size}, lr {args.lr}, from scratch; "
          f"mean ± standard deviation over seeds; total {time.time() - t0:.0f} s\n")  # fmt: skip
    print(_table(results, constant, keys))
    print("\npaper (KITTI Eigen) abs_rel all / bg / obj: "
          + "; ".join(f"{VARIANTS[v][0][:3]} {' / '.join(map(str, PAPER[v]))}" for v in args.variants))  # fmt: skip


if __name__ == "__main__":
    main()

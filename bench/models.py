"""Frames per second of the annotation models at 832x256, and of the whole annotation run.

Both modes time the pipeline's own code (:class:`vis_annotate.models.segment.MaskRCNNSegmenter`,
:class:`vis_annotate.flow.RaftFlow`): uint8 frames to the device, the network, the filtering and
the copy back to numpy. Weights are random and saved to a temporary folder (nothing is
downloaded); a RAFT frame is its forward and backward flow (two flow fields, what the pipeline
computes per frame).

**Models** (``--tables models``, the default): random 832x256 frames, each (model, precision, batch) timed ``--repeats``
times after one warm-up batch; the table gives the fastest run (the machine may be shared) and the
median. Speed does not depend on the weights' values except through Mask R-CNN's mask head, which
runs on every box kept: ``min_score`` 0 keeps the maximum of 100 boxes an image, the worst case
and the same work every run.

- ``maskrcnn_v1`` / ``maskrcnn_v2``: ResNet-50 FPN Mask R-CNN as the pipeline runs it, with
  torchvision's resize (shorter side to 800 px, longer side at most 1333 px: 832x256 runs at
  1333x410).
- ``maskrcnn_v2_native``: the same network at the frames' own size (``min_size=256``).
- ``raft_large`` / ``raft_small``: 12 refinements.

**Whole run** (``--tables run``): ``vis-annotate run`` with Mask R-CNN v2 and RAFT on synthetic
832x256 driving videos (Mask R-CNN's weights make a few confident boxes per frame, so the tracker
and the writers get work; the table gives how many), against each model alone on the same frames
in memory at the same batch and precision. On a GPU, RAFT alone is the run's floor: the run can be
no faster, and the closer it gets the better the other stages hide behind the models.

fp16 (CUDA autocast) is measured on CUDA only: the pipeline refuses it on the CPU.

    python bench/models.py                                      # CPU: every model, batch 1 4 8
    python bench/models.py --device cuda --repeats 5 --tables models run   # GPU: fp32 and fp16, both tables
    python bench/models.py --tables run --sequences 1 --frames 4 --raft-model raft_small   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from vis_annotate.flow import RaftFlow
from vis_annotate.models.inference import Runtime
from vis_annotate.models.segment import MaskRCNNSegmenter

HEIGHT, WIDTH = 256, 832
MODELS = ("maskrcnn_v1", "maskrcnn_v2", "maskrcnn_v2_native", "raft_large", "raft_small")
CAR_BIAS = -3.5  # with the car projection of save_maskrcnn: about 8 boxes of a driving frame score >= 0.5


def save_maskrcnn(path: Path, version: str, *, confident: bool = False) -> Path:
    """Random Mask R-CNN weights (seed 0); ``confident``: the box classifier scores car by a random
    projection of the box features (a few boxes an image above 0.5), every other class 0, and
    masks fill their box."""
    from torchvision.models import detection

    torch.manual_seed(0)
    builder = detection.maskrcnn_resnet50_fpn if version == "v1" else detection.maskrcnn_resnet50_fpn_v2
    net = builder(weights=None, weights_backbone=None, num_classes=91)
    if confident:
        with torch.no_grad():
            cls = net.roi_heads.box_predictor.cls_score
            cls.weight.zero_()
            cls.bias.zero_()
            cls.weight[3] = torch.randn(cls.weight.shape[1]) * 0.03
            cls.bias[3] = CAR_BIAS
            net.roi_heads.mask_predictor.mask_fcn_logits.weight.zero_()
            net.roi_heads.mask_predictor.mask_fcn_logits.bias.fill_(10.0)
    torch.save(net.state_dict(), path)
    return path


def save_raft(path: Path, model: str) -> Path:
    """Random RAFT weights (seed 0)."""
    from torchvision.models import optical_flow

    torch.manual_seed(0)
    torch.save(getattr(optical_flow, model)(weights=None).state_dict(), path)
    return path


def build(
    model: str,
    folder: Path,
    device: str,
    precision: str,
    *,
    size: tuple[int, int] = (HEIGHT, WIDTH),
    iters: int = 12,
    proposals: int | None = None,
) -> MaskRCNNSegmenter | RaftFlow:
    """The pipeline's wrapper of ``model`` on random weights (Mask R-CNN keeping every box; ``size``:
    the frames' (H, W), which ``*_native`` runs at, with ``proposals`` (:func:`native_size`);
    ``iters``: RAFT's refinements)."""
    if model.startswith("raft"):
        weights = save_raft(folder / f"{model}.pth", model)
        return RaftFlow(weights, model=model, iters=iters, device=device, precision=precision)
    version = model.split("_")[1]
    weights = folder / f"maskrcnn_{version}.pth"
    if not weights.is_file():
        save_maskrcnn(weights, version)
    seg = MaskRCNNSegmenter(weights, model=version, min_score=0.0, device=device, precision=precision)
    if model.endswith("native"):
        native_size(seg, size, proposals)
    return seg


def native_size(seg: MaskRCNNSegmenter, size: tuple[int, int], proposals: int | None = None) -> None:
    """Run ``seg``'s network at the frames' own (H, W) ``size`` instead of torchvision's resize;
    ``proposals``: keep at most that many region proposals and detections an image (a CPU check
    at tiny sizes: the box and mask heads run on each)."""
    seg.net.transform.min_size, seg.net.transform.max_size = (min(size),), max(size)
    if proposals is not None:
        seg.net.rpn._post_nms_top_n["testing"] = proposals
        seg.net.roi_heads.detections_per_img = proposals


def step(net: MaskRCNNSegmenter | RaftFlow, frames: list[np.ndarray]) -> Callable[[], None]:
    """One batch through the wrapper (its results reach numpy: the GPU is done when it returns)."""
    if isinstance(net, RaftFlow):
        return lambda: net.pairs(frames, frames[1:] + frames[:1])
    return lambda: net.predict(frames)


def time_models(args: argparse.Namespace, folder: Path) -> list[dict]:
    """Print the models table; return its rows (model, precision, batch, seconds of each timed run,
    best and median frames per second)."""
    rng = np.random.default_rng(0)
    height, width = getattr(args, "height", HEIGHT), getattr(args, "width", WIDTH)
    print(f"frames {width}x{height}; a RAFT frame is its forward and backward flow")
    print("| model | precision | batch | best fps | median fps | s / batch (best) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for model in args.models:
        for precision in args.precisions:
            net = build(
                model, folder, args.device, precision, size=(height, width), iters=getattr(args, "iters", 12),
                proposals=getattr(args, "proposals", None),
            )  # fmt: skip
            for batch in args.batches:
                frames = list(rng.integers(0, 256, (batch, height, width, 3), dtype=np.uint8))
                run = step(net, frames)
                if args.warmup:
                    run()  # allocations, cuDNN / oneDNN kernel choice
                seconds = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    run()
                    seconds.append(time.perf_counter() - t0)
                best, median = min(seconds), statistics.median(seconds)
                row = [model, precision, batch, f"{batch / best:.2f}", f"{batch / median:.2f}", f"{best:.3f}"]
                print("| " + " | ".join(map(str, row)) + " |", flush=True)
                rows.append(
                    {"model": model, "precision": precision, "batch": batch, "height": height, "width": width,
                     "seconds": seconds, "best_fps": batch / best, "median_fps": batch / median}
                )  # fmt: skip
            del net
    return rows


def models_alone(detect: MaskRCNNSegmenter, flow: RaftFlow, videos: list[list[np.ndarray]], batch: int) -> dict:
    """Seconds of Mask R-CNN on every frame and of RAFT on every pair (frames in memory), by batch,
    after one warm-up batch of each."""
    frames = [f for video in videos for f in video]
    pairs = [(a, b) for video in videos for a, b in zip(video, video[1:])]
    detect.predict(frames[:batch])
    flow.pairs(*map(list, zip(*pairs[:batch])))
    t0 = time.perf_counter()
    for s in range(0, len(frames), batch):
        detect.predict(frames[s : s + batch])
    t1 = time.perf_counter()
    for s in range(0, len(pairs), batch):
        flow.pairs(*map(list, zip(*pairs[s : s + batch])))
    return {"frames": len(frames), "pairs": len(pairs), "segment": t1 - t0, "flow": time.perf_counter() - t1}


def time_whole_run(args: argparse.Namespace, folder: Path) -> list[dict]:
    """Print the whole-run table; return its rows (seconds of the run and of each model alone)."""
    from vis_annotate import stages
    from vis_annotate.config import resolve_config
    from vis_annotate.run.runner import STATE, run
    from vis_annotate.sources import FolderSource
    from vis_annotate.synth import generate

    height, width = getattr(args, "height", HEIGHT), getattr(args, "width", WIDTH)
    iters, native = getattr(args, "iters", 12), getattr(args, "native_size", False)
    data = folder / "synth"
    generate(data, preset="driving", sequences=args.sequences, frames=args.frames, height=height, width=width, seed=3)
    source = FolderSource(data / "input")
    videos = [[seq.read(i) for i in range(len(seq))] for seq in map(source.sequence, source.names())]
    seg_w = save_maskrcnn(folder / "maskrcnn_v2_confident.pth", "v2", confident=True)
    raft_w = save_raft(folder / f"{args.raft_model}.pth", args.raft_model)
    print(
        f"{args.sequences} sequences x {args.frames} frames of {width}x{height}, Mask R-CNN v2 "
        f"({'at that size' if native else 'resized as torchvision does'}) + {args.raft_model} ({iters} refinements), "
        f"{args.jobs} job(s); RAFT alone: frame pairs per second"
    )
    header = ["precision", "batch", "Mask R-CNN alone fps", "RAFT alone fps", "whole run fps", "run / RAFT alone"]
    print("| " + " | ".join([*header, "detections / frame"]) + " |")
    print("|---" * (len(header) + 1) + "|")
    rows = []
    for precision in args.precisions:
        for batch in args.batches:
            options = dict(
                segmenter="maskrcnn", segmenter_weights=str(seg_w), flow="raft", raft_model=args.raft_model,
                raft_weights=str(raft_w), raft_iters=iters, device=args.device, precision=precision,
                batch_size=batch,
            )  # fmt: skip
            out = folder / f"out-{precision}-{batch}"
            cfg = resolve_config("folder", data / "input", out, **options)
            detect = stages.segmenter(cfg)  # the run's own models (one per process)
            if native:
                native_size(detect, (height, width), getattr(args, "proposals", None))
            alone = models_alone(detect, stages.flow_method(cfg), videos, batch)
            stages.describe(cfg)  # the weights hashed before the clock starts, as the models are built
            t0 = time.perf_counter()
            summary = run(cfg, jobs=args.jobs, force=True, progress=False)
            wall = time.perf_counter() - t0
            if summary.failed:
                raise RuntimeError(f"sequences failed: {summary.failed} (see {out / STATE})")
            done = [json.loads(p.read_text()) for p in (out / STATE).glob("*/done.json")]
            detections = sum(sum(d["detections_per_coco_category"].values()) for d in done) / alone["frames"]
            row = [
                precision, batch, f"{alone['frames'] / alone['segment']:.2f}", f"{alone['pairs'] / alone['flow']:.2f}",
                f"{alone['frames'] / wall:.2f}", f"{wall / alone['flow']:.2f}x", f"{detections:.1f}",
            ]  # fmt: skip
            print("| " + " | ".join(map(str, row)) + " |", flush=True)
            rows.append(
                {"precision": precision, "batch": batch, "frames": alone["frames"], "pairs": alone["pairs"],
                 "run_s": wall, "segment_alone_s": alone["segment"], "flow_alone_s": alone["flow"],
                 "run_over_flow": wall / alone["flow"], "detections_per_frame": detections}
            )  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--precisions", nargs="+", choices=["fp32", "fp16"], help="[default: fp32, and fp16 on CUDA]")
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 4, 8])
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per (model, precision, batch)")
    parser.add_argument("--no-warmup", dest="warmup", action="store_false", help="no warm-up batch before timing")
    parser.add_argument(
        "--tables",
        nargs="+",
        choices=["models", "run"],
        default=["models"],
        help="models: each model by batch and precision; run: the whole annotation run against each model alone",
    )
    parser.add_argument("--sequences", type=int, default=2, help="whole run: synthetic sequences")
    parser.add_argument("--frames", type=int, default=40, help="whole run: frames per sequence")
    parser.add_argument("--raft-model", default="raft_large", choices=["raft_large", "raft_small"])
    parser.add_argument("--jobs", type=int, default=1, help="whole run: sequences in parallel processes")
    args = parser.parse_args()

    runtime = Runtime.resolve(args.device)
    if args.precisions is None:
        args.precisions = ["fp32", "fp16"] if runtime.device.type == "cuda" else ["fp32"]
    if "fp16" in args.precisions and runtime.device.type != "cuda":
        parser.error("fp16 runs on CUDA only (the pipeline refuses it on the CPU)")
    record = runtime.describe()
    name = record.get("device_name") or _cpu_name()
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    print(f"device {runtime.device} ({name}), torch {torch.__version__}, {torch.get_num_threads()} threads{load}")
    with tempfile.TemporaryDirectory(prefix="bench-models-") as folder:
        for table in args.tables:
            print()
            (time_models if table == "models" else time_whole_run)(args, Path(folder))


def _cpu_name() -> str:
    """``N x <model name>`` from ``/proc/cpuinfo`` (Linux), else the number of CPUs."""
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return f"{os.cpu_count()} x {names[0]}" if names else f"{os.cpu_count()} CPUs"


if __name__ == "__main__":
    main()

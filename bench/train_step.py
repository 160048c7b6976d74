"""Training step time and peak memory: the instance-aware step against the same step with --no-instances.

Each configuration runs in a fresh process (so the peak resident memory is its own), on a synthetic
batch shaped like KITTI-VIS: B snippets at H x W, three instances per frame pair (a near car, a far
car, a pedestrian), DepthNet ResNet-18, both directions of both pairs. A step is forward, backward and
the Adam update; the first ``--warmup`` steps are not timed. Besides the wall-clock time the process's
CPU time per step is reported: on a shared machine it moves less with the other jobs' load.

    python bench/train_step.py                      # CPU, 128x416 and 256x832, batch 4
    python bench/train_step.py --device cuda        # on a GPU (peak = torch.cuda.max_memory_allocated)
    python bench/train_step.py --sizes 64x192 --threads 1,2 --rounds 2   # thread counts side by side

With ``--threads``, each configuration runs at each thread count (``torch.set_num_threads``), the
counts alternating within each of ``--rounds`` rounds, so that a change in the machine's load hits
both alike; what ``insta-dm train --threads`` should default to on this machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = ((128, 416), (256, 832))


def _batch(batch_size: int, height: int, width: int, device):
    import torch

    g = torch.Generator().manual_seed(0)
    masks = torch.zeros(batch_size, 2, 3, height, width)
    for box, k in (((0.45, 0.9, 0.1, 0.4), 0), ((0.45, 0.6, 0.6, 0.7), 1), ((0.4, 0.8, 0.8, 0.83), 2)):
        v0, v1, u0, u1 = (int(f * s) for f, s in zip(box, (height, height, width, width)))
        masks[:, :, k, v0:v1, u0:u1] = 1
    fx = 0.58 * width
    K = torch.tensor([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1]])
    batch = {
        "tgt": torch.rand(batch_size, 3, height, width, generator=g),
        "refs": torch.rand(batch_size, 2, 3, height, width, generator=g),
        "K": K.expand(batch_size, 3, 3).clone(),
        "tgt_masks": masks,
        "ref_masks": masks.roll(max(1, width // 100), -1),
    }
    return {k: v.to(device) for k, v in batch.items()}


def _one(args: argparse.Namespace) -> dict:
    """Time one configuration in this process."""
    import torch

    from insta_dm.model import ObjectiveConfig
    from insta_dm.train import TrainConfig, _optimizer, build_model

    if args.threads_one:
        torch.set_num_threads(args.threads_one)
    torch.manual_seed(0)
    device = torch.device(args.device)
    objective = ObjectiveConfig(instances=not args.no_instances)
    cfg = TrainConfig(
        data="-", output="-", height=args.height, width=args.width, batch_size=args.batch, objective=objective,
        pretrained="none",
    )  # fmt: skip
    model = build_model(cfg).to(device)
    optimizer = _optimizer(model, cfg)
    amp = device.type == "cuda" and not args.no_amp
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    batch = _batch(args.batch, args.height, args.width, device)
    times, cpu_times = [], []
    for i in range(args.warmup + args.steps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0, c0 = time.perf_counter(), time.process_time()
        out = model(batch, autocast=amp)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(out.loss).backward()
        scaler.step(optimizer)
        scaler.update()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i >= args.warmup:
            times.append(time.perf_counter() - t0)
            cpu_times.append(time.process_time() - c0)
    if device.type == "cuda":
        peak_mb = torch.cuda.max_memory_allocated() / 2**20
    else:
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    return {
        "seconds": statistics.median(times),
        "cpu_seconds": statistics.median(cpu_times),
        "peak_mb": peak_mb,
        "instances": float(out.terms["instances"]),
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--no-amp", action="store_true", help="fp32 on CUDA too")
    parser.add_argument("--sizes", default=",".join(f"{h}x{w}" for h, w in SIZES), help="HxW,HxW...")
    parser.add_argument("--threads", default="", help="torch thread counts to compare, e.g. 1,2 (default: torch's)")
    parser.add_argument("--rounds", type=int, default=1, help="with --threads: rounds of alternating counts")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--threads-one", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--height", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--width", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--no-instances", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(_one(args)))
        return

    import torch

    device = torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.processor() or "cpu"
    print(f"device: {args.device} ({device}), torch {torch.__version__}, threads {torch.get_num_threads()}")
    print(f"batch {args.batch}, median of {args.steps} steps after {args.warmup} warm-up")
    threads = [int(t) for t in args.threads.split(",") if t] or [0]
    print(f"{'size':>9} {'threads':>7} {'mode':>13} {'s/step':>8} {'peak MB':>8} {'ratio':>6} {'cpu s':>8} {'ratio':>6}")
    for size in args.sizes.split(","):
        height, width = (int(x) for x in size.split("x"))
        for round_ in range(args.rounds if args.threads else 1):
            for count in threads if round_ % 2 == 0 else threads[::-1]:
                results = {}
                for mode in ("no-instances", "instances"):
                    cmd = [sys.executable, __file__, "--one", f"--height={height}", f"--width={width}"]
                    cmd += [f"--device={args.device}", f"--batch={args.batch}", f"--steps={args.steps}"]
                    cmd += [f"--warmup={args.warmup}", f"--threads-one={count}"]
                    cmd += ["--no-instances"] if mode == "no-instances" else []
                    cmd += ["--no-amp"] if args.no_amp else []
                    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
                    results[mode] = json.loads(out.strip().splitlines()[-1])
                base = results["no-instances"]
                for mode, r in results.items():
                    wall, cpu = r["seconds"], r["cpu_seconds"]
                    print(
                        f"{size:>9} {r['threads']:>7} {mode:>13} {wall:8.3f} {r['peak_mb']:8.0f} {wall / base['seconds']:6.2f}"
                        f" {cpu:8.3f} {cpu / base['cpu_seconds']:6.2f}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()

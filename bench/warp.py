"""Benchmark: forward warp (upscale 1, 2, 3) and inverse warp, ours vs the official algorithm.

Each configuration runs in its own subprocess (so peak memory is per configuration) on a
synthetic KITTI-like batch: 832x256, batch 4, random image, smooth random depth in [3, 60] m,
a 0.8 m forward step with a small yaw. One iteration = forward + backward of
``warped.sum() + warped_depth.sum()`` with gradients to image, depth and the pose 6-vector.
Times are the fastest iteration (the machines this runs on are shared: the minimum is the
stable estimate of the cost; the medians are in the ``--json`` output).

"official" is the official code's algorithm: the same projection and sampling as ours, but the
z-buffer is done per image in a Python loop by sorting (index, then inverse depth) and keeping
the first entry of each index, as ``torch_sparse.coalesce(op="max")`` does.

    python bench/warp.py                    # CPU, all configurations, markdown table
    python bench/warp.py --device cuda      # GPU (peak = torch.cuda.max_memory_allocated)
    python bench/warp.py --only forward-2   # one configuration (both implementations)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insta_dm.geometry import (  # noqa: E402
    forward_warp,
    inverse_warp,
    inverse_warp_with_depth,
    invert_pose,
    pose_vec_to_mat,
    reproject,
    scale_intrinsics,
)

CONFIGS = ("forward-1", "forward-2", "forward-3", "inverse")
IMPLS = ("official", "ours")


# ---------------------------------------------------------------------------------------------
# Baseline: the official z-buffer (per-image loop, sort, keep first)
# ---------------------------------------------------------------------------------------------


def _splat_loop(uv: torch.Tensor, z: torch.Tensor, height: int, width: int, eps: float = 1e-3):
    """Per-image z-buffer by sorting (pixel index, then inverse depth descending), keep first."""
    B = uv.shape[0]
    n = height * width
    out = []
    for b in range(B):
        u, v = torch.floor(uv[b].reshape(2, -1) + 0.5).long()
        zb = z[b].reshape(-1)
        keep = (zb > eps) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
        index = torch.where(keep, v * width + u, n)  # dropped points to a dummy slot, as official
        inv_z = torch.where(keep, 1 / zb.clamp(min=eps), 0)
        # One int64 sort key: index, then inverse depth descending (positive floats' bit
        # patterns sort like the floats).
        bits = inv_z.detach().float().view(torch.int32).long()
        key = index * (1 << 31) + ((1 << 31) - 1 - bits)
        order = torch.sort(key).indices
        sorted_index = index[order]
        first = torch.ones_like(sorted_index, dtype=torch.bool)
        first[1:] = sorted_index[1:] != sorted_index[:-1]
        winners = order[first]
        dense = inv_z.new_zeros(n + 1).index_put((index[winners],), inv_z[winners])
        out.append(dense[:n])
    inv_depth = torch.stack(out).view(B, 1, height, width)
    valid = inv_depth > 0
    return torch.where(valid, 1 / torch.where(valid, inv_depth, 1), 0)


def official_forward_warp(image, depth, T_tgt_src, K, upscale):
    """Our projection and sampling around the official per-image sort z-buffer."""
    B, _, H, W = depth.shape
    depth_up = depth
    if upscale > 1:
        depth_up = depth[:, :, :, None, :, None].expand(B, 1, H, upscale, W, upscale)
        depth_up = depth_up.reshape(B, 1, H * upscale, W * upscale)
    uv, z = reproject(depth_up, T_tgt_src, scale_intrinsics(K, upscale), K)
    z = torch.where(depth_up > 0, z, 0)
    warped_depth = _splat_loop(uv, z, H, W)
    warped, valid, _ = inverse_warp_with_depth(image, warped_depth, invert_pose(T_tgt_src), K)
    return warped, warped_depth * valid, valid


# ---------------------------------------------------------------------------------------------
# One configuration (runs in a subprocess)
# ---------------------------------------------------------------------------------------------


def _inputs(batch: int, height: int, width: int, device: str):
    g = torch.Generator().manual_seed(0)
    image = torch.rand(batch, 3, height, width, generator=g)
    coarse = torch.rand(batch, 1, height // 16, width // 16, generator=g)
    smooth = torch.nn.functional.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
    depth = 3 + 57 * smooth
    K = torch.tensor([[0.58 * width, 0, 0.5 * width - 0.5], [0, 1.92 * height, 0.5 * height - 0.5], [0, 0, 1]])
    K = K.expand(batch, 3, 3).contiguous()
    pose = torch.tensor([0.02, 0.01, -0.8, 0.002, 0.01, 0.001]).expand(batch, 6).contiguous()
    tensors = [t.to(device) for t in (image, depth, K, pose)]
    for t in (tensors[0], tensors[1], tensors[3]):
        t.requires_grad_(True)
    return tensors


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def run_one(config: str, impl: str, device: str, batch: int, height: int, width: int, iters: int) -> dict:
    image, depth, K, pose = _inputs(batch, height, width, device)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)

    def step():
        T = pose_vec_to_mat(pose)
        if config == "inverse":
            warped, _ = inverse_warp(image, depth, T, K)
            loss = warped.sum()
        else:
            upscale = int(config.split("-")[1])
            fn = forward_warp if impl == "ours" else official_forward_warp
            warped, warped_depth, _ = fn(image, depth, T, K, upscale)
            loss = warped.sum() + warped_depth.sum()
        sync()
        t1 = time.perf_counter()
        loss.backward()
        sync()
        return t1

    rss_before = _rss_mib()
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
        mem_before = torch.cuda.memory_allocated()
    fwd, total = [], []
    for i in range(iters + 2):  # 2 warm-up iterations
        for t in (image, depth, pose):
            t.grad = None
        sync()
        t0 = time.perf_counter()
        t1 = step()
        t2 = time.perf_counter()
        if i >= 2:
            fwd.append(t1 - t0)
            total.append(t2 - t0)
    if device.startswith("cuda"):
        peak = (torch.cuda.max_memory_allocated() - mem_before) / 2**20
    else:  # ru_maxrss is KiB on Linux
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss_before
    return {
        "config": config,
        "impl": impl,
        "fwd_ms": 1e3 * min(fwd),
        "total_ms": 1e3 * min(total),
        "median_fwd_ms": 1e3 * statistics.median(fwd),
        "median_total_ms": 1e3 * statistics.median(total),
        "peak_mib": peak,
    }


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------


def _agreement(device: str) -> str:
    """Both implementations on a small batch: the share of pixels where their outputs agree."""
    image, depth, K, pose = _inputs(2, 64, 208, device)
    T = pose_vec_to_mat(pose)
    parts = []
    for upscale in (1, 2, 3):
        ours = forward_warp(image, depth, T, K, upscale)
        base = official_forward_warp(image, depth, T, K, upscale)
        same = (ours[2] == base[2]) & ((ours[1] - base[1]).abs() <= 1e-4 * base[1].abs().clamp(min=1))
        parts.append(f"upscale {upscale}: {100 * same.double().mean().item():.3f}%")
    return "pixels where ours and official agree (validity and depth): " + ", ".join(parts)


def _machine(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name()
    name = platform.processor() or platform.machine()
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name:"):
                name = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--height", type=int, default=256)
    parser.add_argument("--width", type=int, default=832)
    parser.add_argument("--iters", type=int, default=5, help="timed iterations (after 2 warm-up)")
    parser.add_argument("--rounds", type=int, default=3, help="subprocess rounds per configuration; best kept")
    parser.add_argument("--only", choices=CONFIGS, help="run one configuration")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--worker", nargs=2, metavar=("CONFIG", "IMPL"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    shape = dict(batch=args.batch, height=args.height, width=args.width)

    if args.worker:
        print(json.dumps(run_one(*args.worker, args.device, **shape, iters=args.iters)))
        return

    # Rounds alternate the implementations, so that load from other processes hits both alike;
    # each (configuration, implementation) keeps its fastest round.
    results = {}
    for _ in range(args.rounds):
        for config in [args.only] if args.only else CONFIGS:
            for impl in ("ours",) if config == "inverse" else IMPLS:
                cmd = [
                    sys.executable,
                    __file__,
                    "--worker",
                    config,
                    impl,
                    "--device",
                    args.device,
                    "--iters",
                    str(args.iters),
                ]
                cmd += [f"--{k}={v}" for k, v in shape.items()]
                out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
                r = json.loads(out.strip().splitlines()[-1])
                if (config, impl) not in results or r["total_ms"] < results[config, impl]["total_ms"]:
                    results[config, impl] = r
                print(f"# {config:10s} {impl:9s} {r['total_ms']:7.0f} ms", file=sys.stderr)

    print(_agreement(args.device) + "\n")
    print(
        f"Machine: {_machine(args.device)}; torch {torch.__version__}; device {args.device}; "
        f"batch {args.batch}, {args.width}x{args.height}; fastest of {args.iters} iterations (after 2 warm-up) "
        f"x {args.rounds} rounds\n"
    )
    print(
        "| warp | official fwd / fwd+bwd (ms) | ours fwd / fwd+bwd (ms) | speed-up fwd+bwd | peak MiB official / ours |"
    )
    print("|---|---|---|---|---|")
    for config in [args.only] if args.only else CONFIGS:
        ours = results[config, "ours"]
        base = results.get((config, "official"))
        name = "inverse" if config == "inverse" else f"forward, upscale {config[-1]}"
        times = f"{ours['fwd_ms']:.0f} / {ours['total_ms']:.0f}"
        if base is None:
            print(f"| {name} | (same as ours) | {times} | - | - / {ours['peak_mib']:.0f} |")
        else:
            speedup = base["total_ms"] / ours["total_ms"]
            print(
                f"| {name} | {base['fwd_ms']:.0f} / {base['total_ms']:.0f} | {times} | {speedup:.2f}x "
                f"| {base['peak_mib']:.0f} / {ours['peak_mib']:.0f} |"
            )
    if args.json:
        args.json.write_text(json.dumps([*results.values()], indent=2))


if __name__ == "__main__":
    main()

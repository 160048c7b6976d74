"""Throughput of `vis-annotate run` at 832x256 with imported detections and DIS flow.

Prints frames per second of each stage (from a serial run's per-stage timers), of the whole run
(serial and with --jobs), and of DIS flow alone (forward + backward on frames already in memory),
and the ratio of the whole run's time to flow alone, for each DIS preset asked for.

    python bench/annotate.py --sequences 4 --frames 40 --presets medium fast --jobs 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import cv2

from vis_annotate.config import resolve_config
from vis_annotate.flow import DISFlow
from vis_annotate.runner import STATE, run
from vis_annotate.sources import FolderSource
from vis_annotate.synth import generate


def flow_alone(input_dir: Path, preset: str) -> tuple[float, int]:
    """Seconds DIS takes for every frame pair of the input (frames decoded beforehand)."""
    dis = DISFlow(preset)
    source = FolderSource(input_dir)
    seconds, pairs = 0.0, 0
    for name in source.names():
        seq = source.sequence(name)
        frames = [seq.read(i) for i in range(len(seq))]
        t0 = time.perf_counter()
        for a, b in zip(frames, frames[1:]):
            dis.pair(a, b)
        seconds += time.perf_counter() - t0
        pairs += len(frames) - 1
    return seconds, pairs


def whole_run(data: Path, out: Path, preset: str, jobs: int) -> tuple[float, dict[str, float]]:
    shutil.rmtree(out, ignore_errors=True)
    cfg = resolve_config("folder", data / "input", out, detections=str(data / "detections.json"), dis_preset=preset)
    t0 = time.perf_counter()
    summary = run(cfg, jobs=jobs, progress=False)
    wall = time.perf_counter() - t0
    assert not summary.failed, summary.failed
    stages: dict[str, float] = {}
    for marker in (out / STATE).glob("*/done.json"):
        for stage, s in json.loads(marker.read_text())["seconds"].items():
            stages[stage] = stages.get(stage, 0.0) + s
    return wall, stages


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequences", type=int, default=4)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--presets", nargs="+", default=["medium", "fast"])
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    args = p.parse_args()

    work = args.work or Path(tempfile.mkdtemp(prefix="bench-annotate-"))
    data = work / "synth"
    if not (data / "synth.json").is_file():
        generate(data, preset="noisy", sequences=args.sequences, frames=args.frames, height=256, width=832, seed=5)
    frames = args.sequences * args.frames
    cpu = platform.processor() or platform.machine()
    print(
        f"{args.sequences} sequences x {args.frames} frames at 832x256, {os.cpu_count()} CPUs ({cpu}), "
        f"OpenCV threads {cv2.getNumThreads()}"
    )
    print()
    header = [
        "DIS preset",
        "flow alone fps",
        "run fps (1 job)",
        f"run fps ({args.jobs} jobs)",
        "run/flow (1 job)",
        f"run/flow ({args.jobs} jobs)",
    ]
    rows, stage_rows = [], []
    for preset in args.presets:
        flow_s, pairs = flow_alone(data / "input", preset)
        serial, stages = whole_run(data, work / f"out-{preset}-1", preset, 1)
        parallel, _ = whole_run(data, work / f"out-{preset}-{args.jobs}", preset, args.jobs)
        # Flow alone per frame pair; the run handles one more frame than pairs per sequence.
        flow_per_frame = flow_s / pairs
        rows.append(
            [
                preset,
                1 / flow_per_frame,
                frames / serial,
                frames / parallel,
                serial / (flow_per_frame * frames),
                parallel / (flow_per_frame * frames),
            ]
        )
        stage_rows.append(
            [preset]
            + [
                frames / stages[k] if stages.get(k) else float("inf")
                for k in ("read", "segment", "flow", "occlusion", "track", "write")
            ]
        )
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print(
            f"| {r[0]} | "
            + " | ".join(f"{v:.1f}" for v in r[1:4])
            + " | "
            + " | ".join(f"{v:.2f}x" for v in r[4:])
            + " |"
        )
    print()
    stage_header = ["DIS preset", "read", "segment (import)", "flow (fwd+bwd)", "occlusion", "track", "write"]
    print("Frames per second of each stage (serial run):")
    print("| " + " | ".join(stage_header) + " |")
    print("|" + "---|" * len(stage_header))
    for r in stage_rows:
        print(f"| {r[0]} | " + " | ".join(f"{v:.0f}" for v in r[1:]) + " |")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

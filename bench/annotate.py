"""Throughput of `vis-annotate run` at 832x256 with imported detections and DIS flow.

For each DIS preset asked for, one measurement times DIS flow alone (forward + backward on frames
already in memory, each of the ways in FLOOR_WAYS; the floor is the fastest), the whole run
serially and the whole run with --jobs, and reports frames per second, the ratio of the whole
run's time to the floor, the CPU milliseconds a frame of both runs (the --jobs run's worker
processes included, their start-up too: CPU time moves less than wall time with other users'
load), and each stage's frames per second (from the serial run's per-stage timers; stages on
other threads overlap).

With --baseline DIR (a checkout of another version, e.g. `git worktree add /tmp/base main`), the
same measurement runs on that version too, in a subprocess importing its code, alternating with
this checkout round by round, so both see the same machine load; the tables give each version's
median over the rounds.

    python bench/annotate.py --sequences 4 --frames 40 --presets medium fast --jobs 2
    python bench/annotate.py --presets medium --baseline /tmp/base --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve()
STAGES = ("read", "segment", "flow", "occlusion", "track", "write", "sync")
OTHERS = "others' cores"  # the CPUs other processes kept busy during a measurement, on average


#: The ways DIS alone is timed; the floor is the fastest on the machine at hand, whichever way the
#: run computes its flows, so that the ratio cannot be lowered by slowing the floor down.
FLOOR_WAYS = {
    "pool": "one DIS on OpenCV's thread pool, forward then backward",
    "one thread": "one DIS on one OpenCV thread, forward then backward",
    "fwd+bwd at once": "two DIS on one OpenCV thread each, forward and backward at once",
}


def _time_pairs(frames: list, preset: str, way: str) -> tuple[float, float]:
    """Wall and CPU seconds DIS takes for the pairs of ``frames`` (RGB, decoded beforehand) run
    ``way`` (a key of :data:`FLOOR_WAYS`), grey conversion included, as the run does it."""
    import cv2

    from vis_annotate.flow import DIS_PRESETS

    default = cv2.getNumThreads()
    cv2.setNumThreads(default if way == "pool" else 1)
    forward, backward = (cv2.DISOpticalFlow_create(DIS_PRESETS[preset]) for _ in range(2))
    pool = ThreadPoolExecutor(max_workers=1)
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        for a, b in zip(frames, frames[1:]):
            g1, g2 = (cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in (a, b))
            if way == "fwd+bwd at once":
                back = pool.submit(backward.calc, g2, g1, None)
                forward.calc(g1, g2, None)
                back.result()
            else:
                forward.calc(g1, g2, None)
                forward.calc(g2, g1, None)
        return time.perf_counter() - t0, time.process_time() - c0
    finally:
        pool.shutdown()
        cv2.setNumThreads(default)


def flow_alone(input_dir: Path, preset: str) -> tuple[dict[str, tuple[float, float]], int]:
    """Wall and CPU seconds DIS takes for every frame pair of the input (frames decoded
    beforehand), each way of :data:`FLOOR_WAYS`, and the number of pairs. Written with OpenCV
    directly, so that every version measured gets the same floor."""
    from vis_annotate.sources import FolderSource

    source = FolderSource(input_dir)
    seconds, pairs = dict.fromkeys(FLOOR_WAYS, (0.0, 0.0)), 0
    for name in source.names():
        seq = source.sequence(name)
        frames = [seq.read(i) for i in range(len(seq))]
        for way in FLOOR_WAYS:
            wall, cpu = _time_pairs(frames, preset, way)
            seconds[way] = (seconds[way][0] + wall, seconds[way][1] + cpu)
        pairs += len(frames) - 1
    return seconds, pairs


def _children_cpu() -> float:
    """CPU seconds of this process's children that have ended (the run's worker processes)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def whole_run(data: Path, out: Path, preset: str, jobs: int) -> tuple[float, float, dict[str, float]]:
    """Wall seconds of a fresh run, its CPU seconds (this process's and, with several jobs, its
    worker processes', start-up included: they are stopped after the run to be counted), and the
    seconds of each stage summed over its sequences."""
    from vis_annotate.config import resolve_config
    from vis_annotate.run.runner import STATE, run

    shutil.rmtree(out, ignore_errors=True)
    cfg = resolve_config("folder", data / "input", out, detections=str(data / "detections.json"), dis_preset=preset)
    t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu()
    summary = run(cfg, jobs=jobs, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if jobs > 1:
        from joblib.externals.loky import get_reusable_executor

        get_reusable_executor(reuse=True).shutdown(wait=True)  # joblib's workers, ended and reaped
    cpu += _children_cpu() - k0
    if summary.failed:
        raise RuntimeError(f"sequences failed: {summary.failed}")
    stages: dict[str, float] = {}
    for marker in (out / STATE).glob("*/done.json"):
        for stage, s in json.loads(marker.read_text())["seconds"].items():
            stages[stage] = stages.get(stage, 0.0) + s
    shutil.rmtree(out, ignore_errors=True)
    return wall, cpu, stages


def measure(data: Path, work: Path, preset: str, jobs: int) -> dict:
    """One measurement of the version on ``sys.path``: frames per second and ratios."""
    frames = sum(len(list(d.glob("*.png"))) for d in (data / "input").iterdir())
    ways, pairs = flow_alone(data / "input", preset)
    serial, serial_cpu, stages = whole_run(data, work / "out-1", preset, 1)
    parallel, parallel_cpu, _ = whole_run(data, work / f"out-{jobs}", preset, jobs)
    # Flow alone per frame pair, the fastest way; the run handles one more frame than pairs per sequence.
    best = min(ways, key=lambda way: ways[way][0])
    flow_per_frame = ways[best][0] / pairs
    return {
        "flow fps": 1 / flow_per_frame,
        **{f"flow fps ({way})": pairs / wall for way, (wall, _) in ways.items()},
        "run fps (1 job)": frames / serial,
        f"run fps ({jobs} jobs)": frames / parallel,
        "run/flow (1 job)": serial / (flow_per_frame * frames),
        f"run/flow ({jobs} jobs)": parallel / (flow_per_frame * frames),
        # CPU time moves less with other jobs' load than wall time: the run's against the floor's way.
        "flow CPU ms a pair": ways[best][1] / pairs * 1000,
        "run CPU ms a frame (1 job)": serial_cpu / frames * 1000,
        f"run CPU ms a frame ({jobs} jobs)": parallel_cpu / frames * 1000,
        "stages": {k: frames / stages[k] if stages.get(k) else float("inf") for k in STAGES},
    }


def _busy_seconds() -> float:
    """CPU seconds every process of the machine has spent so far (``/proc/stat``; NaN elsewhere)."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return float("nan")
    idle = fields[3] + fields[4]  # idle, iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def measure_version(root: Path | None, data: Path, work: Path, preset: str, jobs: int) -> dict:
    """:func:`measure` in a subprocess that imports the code under ``root`` (None: this checkout),
    with ``others' cores``: the cores other processes kept busy meanwhile, on average. With
    autogroup scheduling (on in many distributions' kernels, and on this VM) ``nice`` does not
    shield a benchmark from another session's jobs: each session gets an equal share of the CPUs."""
    env = dict(os.environ)
    if root is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")])
    else:
        env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent.parent), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, str(HERE), "--measure", str(data), "--work", str(work), "--presets", preset]
    cmd += ["--jobs", str(jobs)]
    t0, busy0, own0 = time.perf_counter(), _busy_seconds(), _children_cpu()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall, others = time.perf_counter() - t0, _busy_seconds() - busy0 - (_children_cpu() - own0)
    if done.returncode:
        raise RuntimeError(f"measuring {root or 'this checkout'} failed:\n{done.stderr[-2000:]}")
    return {**json.loads(done.stdout.strip().splitlines()[-1]), OTHERS: max(others, 0.0) / wall}


def _ratios(result: dict) -> list[str]:
    """One measurement's floor and its ratios, as cells of the table of rounds."""
    ratios = [f"{v:.2f}x" for k, v in result.items() if k.startswith("run/flow")]
    return [f"{result['flow fps']:.1f}", *ratios]


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequences", type=int, default=4)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--presets", nargs="+", default=["medium", "fast"], choices=["ultrafast", "fast", "medium"])
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--rounds", type=int, default=1, help="measurements per version, alternating versions")
    p.add_argument("--baseline", type=Path, action="append", default=[], help="checkout of another version")
    p.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    p.add_argument("--measure", type=Path, help=argparse.SUPPRESS)  # one measurement of data DIR, as JSON
    args = p.parse_args()

    if args.measure is not None:
        print(json.dumps(measure(args.measure, args.work, args.presets[0], args.jobs)))
        return

    import cv2

    from vis_annotate.synth import generate

    work = args.work or Path(tempfile.mkdtemp(prefix="bench-annotate-"))
    data = work / "synth"
    if not (data / "synth.json").is_file():
        generate(data, preset="noisy", sequences=args.sequences, frames=args.frames, height=256, width=832, seed=5)
    versions: list[Path | None] = [None, *args.baseline]
    names = ["this checkout"] + [str(b) for b in args.baseline]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"{args.sequences} sequences x {args.frames} frames at 832x256, {os.cpu_count()} CPUs "
        f"({platform.processor() or platform.machine()}), OpenCV threads {cv2.getNumThreads()}, "
        f"{args.rounds} round(s), load average {load:.1f} at the start"
    )
    for preset in args.presets:
        results: dict[int, list[dict]] = {i: [] for i in range(len(versions))}
        round_rows = []
        for k in range(args.rounds):
            for i, root in enumerate(versions):
                start = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
                results[i].append(measure_version(root, data, work / f"v{i}", preset, args.jobs))
                last = results[i][-1]
                round_rows.append([str(k + 1), names[i], f"{start:.1f}", f"{last[OTHERS]:.2f}", *_ratios(last)])
        keys = [k for k in results[0][0] if k != "stages"]
        rows, stage_rows = [], []
        for i, name in enumerate(names):
            median = {k: statistics.median(r[k] for r in results[i]) for k in keys}
            rows.append([name] + [f"{median[k]:.2f}x" if "/" in k else f"{median[k]:.1f}" for k in keys])
            stages = {k: statistics.median(r["stages"][k] for r in results[i]) for k in STAGES}
            stage_rows.append([name] + [f"{stages[k]:.0f}" for k in STAGES])
        print(f"\nDIS {preset}:")
        print(table(["version", *keys], rows))
        print(f"\nFrames per second of each stage (serial run, DIS {preset}):")
        print(table(["version", *STAGES], stage_rows))
        print(f"\nEach round (DIS {preset}; the load average as the version's measurement started):")
        header = ["round", "version", "load", OTHERS, "flow fps", "run/flow (1 job)", f"run/flow ({args.jobs} jobs)"]
        print(table(header, round_rows))
    print(f"\nload average at the end {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else "")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

"""Everything this project needs measured on a GPU, in one call, into one JSON file (and a table).

Run through ``bench/gpu_check.sh``, which installs the project first. Sections, each written to
the JSON file as soon as it is measured (a run stopped by its time limit keeps what it had):

- ``device``: the card's name, memory, driver and CUDA versions, torch / torchvision versions.
- ``models``: Mask R-CNN v2 (torchvision's resize, 832x256 runs at 1333x410) and RAFT large (a frame
  is its forward and backward flow, 12 refinements) at batch 1, 4 and 8, fp32 and fp16: frames per
  second, timed by ``bench/models.py`` (``time_models``).
- ``train_step``: the Insta-DM training step at 832x256, batch 4, with and without the instance
  terms, AMP on and off: seconds per step and peak memory, each in its own process, timed by
  ``bench/train_step.py`` (``--one``).
- ``whole_run``: ``vis-annotate run`` with Mask R-CNN v2 and RAFT large on synthetic driving
  videos against each model alone on the same frames (``bench/models.py``'s ``time_whole_run``).
  RAFT alone is the run's floor on a GPU: ``run_over_flow`` says how close the run gets.

Weights are random (speed does not depend on their values but through Mask R-CNN's boxes, which
the benchmark fixes; see bench/models.py). ``--dry-run`` runs every section on the CPU at tiny
sizes (fp32 only, AMP off only), so the tests keep the script working where there is no GPU.

    bench/gpu_check.sh --out gpu_check.json        # on the GPU machine (installs, then this)
    python bench/gpu_check.py --dry-run --out /tmp/check.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

import models as bench_models  # noqa: E402  (bench/models.py)

#: What each mode measures. The GPU sizes are the issue's; the dry run's are the smallest that
#: every network takes (RAFT: a multiple of 8 with four pyramid levels; DepthNet: of 32).
PLANS = {
    "gpu": {
        "device": "cuda",
        "height": 256,
        "width": 832,
        "batches": [1, 4, 8],
        "precisions": ["fp32", "fp16"],
        "models": ["maskrcnn_v2", "raft_large"],
        "repeats": 3,
        "warmup": True,
        "iters": 12,
        "native_size": False,
        "proposals": None,
        "sequences": 2,
        "frames": 40,
        "run_batches": [8],
        "train": {"height": 256, "width": 832, "batch": 4, "steps": 5, "warmup": 2, "amp": [True, False]},
    },
    "dry-run": {
        "device": "cpu",
        "height": 64,
        "width": 128,
        "batches": [1],
        "precisions": ["fp32"],
        "models": ["maskrcnn_v2_native", "raft_large"],
        "repeats": 1,
        "warmup": False,
        "iters": 2,
        "native_size": True,
        "proposals": 8,
        "sequences": 1,
        "frames": 2,
        "run_batches": [2],
        "train": {"height": 32, "width": 64, "batch": 1, "steps": 1, "warmup": 0, "amp": [False]},
    },
}


def device_record(device: str) -> dict:
    """The machine: GPU name, memory, driver, CUDA and library versions, CPU, load."""
    import torch
    import torchvision

    record = {
        "host": platform.node(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchvision": torchvision.__version__,
        "cuda": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
        "cpu": bench_models._cpu_name(),
        "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "commit": _commit(),
    }
    if device.startswith("cuda"):
        props = torch.cuda.get_device_properties(0)
        record |= {"device": "cuda", "name": props.name, "memory_gib": round(props.total_memory / 2**30, 1)}
        record["compute_capability"] = f"{props.major}.{props.minor}"
        if shutil.which("nvidia-smi"):
            query = ["nvidia-smi", "--query-gpu=driver_version,clocks.max.sm,power.limit", "--format=csv,noheader"]
            smi = subprocess.run(query, capture_output=True, text=True)
            record["nvidia_smi"] = smi.stdout.strip().splitlines()[0] if smi.returncode == 0 and smi.stdout else None
    else:
        record |= {"device": "cpu", "name": record["cpu"], "threads": torch.get_num_threads()}
    return record


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    except OSError:
        return None
    return out.stdout.strip() or None


def train_steps(device: str, plan: dict) -> list[dict]:
    """bench/train_step.py's one-configuration mode, in a fresh process each (its own peak memory)."""
    rows = []
    for amp in plan["amp"]:
        for instances in (False, True):
            cmd = [sys.executable, str(ROOT / "bench" / "train_step.py"), "--one", f"--device={device}"]
            cmd += [f"--height={plan['height']}", f"--width={plan['width']}", f"--batch={plan['batch']}"]
            cmd += [f"--steps={plan['steps']}", f"--warmup={plan['warmup']}"]
            cmd += ([] if instances else ["--no-instances"]) + ([] if amp else ["--no-amp"])
            done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
            result = json.loads(done.stdout.strip().splitlines()[-1])
            result["instance_loss"] = result.pop("instances", None)  # the term's value; "instances": on/off
            row = {"height": plan["height"], "width": plan["width"], "batch": plan["batch"], "amp": amp}
            rows.append(row | {"instances": instances} | result)
            print(
                f"train step {plan['width']}x{plan['height']} batch {plan['batch']} amp={amp} "
                f"instances={instances}: {result['seconds']:.3f} s, peak {result['peak_mb']:.0f} MB",
                flush=True,
            )
    return rows


def table(record: dict) -> str:
    """The JSON record as Markdown tables."""
    d = record.get("device", {})
    lines = [f"device: {d.get('name')} ({d.get('device')}), torch {d.get('torch')}, CUDA {d.get('cuda')}", ""]
    if rows := record.get("models"):
        lines += ["| model | precision | batch | best fps | median fps |", "|---|---|---|---|---|"]
        for r in rows:
            lines.append(
                f"| {r['model']} | {r['precision']} | {r['batch']} | {r['best_fps']:.2f} | {r['median_fps']:.2f} |"
            )
        lines.append("")
    if rows := record.get("train_step"):
        lines += ["| size | batch | AMP | instances | s / step | peak MB |", "|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(
                f"| {r['width']}x{r['height']} | {r['batch']} | {'on' if r['amp'] else 'off'} | "
                f"{'yes' if r['instances'] else 'no'} | {r['seconds']:.3f} | {r['peak_mb']:.0f} |"
            )
        lines.append("")
    if rows := record.get("whole_run"):
        lines += ["| precision | batch | frames | run s | RAFT alone s | run / RAFT alone |", "|---" * 6 + "|"]
        for r in rows:
            lines.append(
                f"| {r['precision']} | {r['batch']} | {r['frames']} | {r['run_s']:.2f} | {r['flow_alone_s']:.2f} | "
                f"{r['run_over_flow']:.2f}x |"
            )
        lines.append("")
    if record.get("errors"):
        lines += [f"error in {k}: {v.splitlines()[-1] if v else ''}" for k, v in record["errors"].items()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("gpu_check.json"), help="the JSON file written")
    parser.add_argument("--dry-run", action="store_true", help="the CPU at tiny sizes (what the tests run)")
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=["models", "train_step", "whole_run"],
        default=["models", "train_step", "whole_run"],
    )
    parser.add_argument("--table", type=Path, metavar="FILE", help="print the tables of a written FILE and exit")
    args = parser.parse_args()
    if args.table:
        print(table(json.loads(args.table.read_text())))
        return
    plan = PLANS["dry-run" if args.dry_run else "gpu"]

    import torch

    if plan["device"] == "cuda" and not torch.cuda.is_available():
        sys.exit("gpu_check: torch sees no CUDA device (use --dry-run to check the script on a CPU)")
    if args.dry_run:
        torch.set_num_threads(min(2, torch.get_num_threads()))
    record: dict = {"mode": "dry-run" if args.dry_run else "gpu", "plan": plan, "device": device_record(plan["device"])}
    record["errors"] = {}
    print(table({"device": record["device"]}), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)

    def save() -> None:
        tmp = args.out.with_name(f".{args.out.name}.tmp")
        tmp.write_text(json.dumps(record, indent=2) + "\n")
        tmp.replace(args.out)

    save()
    bench = argparse.Namespace(
        device=plan["device"], precisions=plan["precisions"], batches=plan["batches"], models=plan["models"],
        repeats=plan["repeats"], warmup=plan["warmup"], height=plan["height"], width=plan["width"], iters=plan["iters"],
        native_size=plan["native_size"], proposals=plan["proposals"], sequences=plan["sequences"],
        frames=plan["frames"],
        raft_model="raft_large", jobs=1,
    )  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="gpu-check-") as folder:
        for section in args.sections:
            t0 = time.perf_counter()
            print(f"\n== {section}", flush=True)
            try:
                if section == "models":
                    record["models"] = bench_models.time_models(bench, Path(folder))
                elif section == "train_step":
                    record["train_step"] = train_steps(plan["device"], plan["train"])
                else:
                    run_args = argparse.Namespace(**vars(bench) | {"batches": plan["run_batches"]})
                    (Path(folder) / "run").mkdir()
                    record["whole_run"] = bench_models.time_whole_run(run_args, Path(folder) / "run")
            except Exception as e:  # the other sections still run: GPU time is scarce
                import traceback

                record["errors"][section] = "".join(traceback.format_exception(e))[-4000:]
                print(f"{section} failed: {type(e).__name__}: {e}", flush=True)
            record.setdefault("seconds", {})[section] = round(time.perf_counter() - t0, 1)
            save()
            if plan["device"] == "cuda":
                torch.cuda.empty_cache()
    print("\n" + table(record))
    print(f"\nwritten: {args.out}")
    if record["errors"]:
        sys.exit(1)


if __name__ == "__main__":
    main()

"""bench/gpu_check.sh: its dry run on the CPU (what `make test` can check without a GPU), and the
GPU plan it carries (the measurements the issue asks for)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import REPO

ROOT = REPO
sys.path.insert(0, str(ROOT / "bench"))

import gpu_check  # noqa: E402  (bench/gpu_check.py)


def test_the_gpu_plan_measures_what_the_issue_asks():
    plan = gpu_check.PLANS["gpu"]
    assert plan["device"] == "cuda" and (plan["height"], plan["width"]) == (256, 832)
    assert plan["models"] == ["maskrcnn_v2", "raft_large"] and plan["iters"] == 12 and not plan["native_size"]
    assert plan["batches"] == [1, 4, 8] and plan["precisions"] == ["fp32", "fp16"]
    assert plan["train"] | {"steps": None, "warmup": None} == {
        "height": 256, "width": 832, "batch": 4, "amp": [True, False], "steps": None, "warmup": None,
    }  # fmt: skip


def test_the_dry_run_fills_every_section_and_prints_the_tables(tmp_path):
    out = tmp_path / "check.json"
    env = os.environ | {"PYTHON": sys.executable, "GPU_CHECK_LIMIT": "900"}
    done = subprocess.run(
        ["bash", str(ROOT / "bench" / "gpu_check.sh"), "--dry-run", "--out", str(out)],
        capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    record = json.loads(out.read_text())
    plan = gpu_check.PLANS["dry-run"]
    assert record["mode"] == "dry-run" and record["errors"] == {}
    assert record["device"]["device"] == "cpu" and record["device"]["name"] and record["device"]["torch"]
    cells = {(r["model"], r["precision"], r["batch"]) for r in record["models"]}
    assert cells == {(m, p, b) for m in plan["models"] for p in plan["precisions"] for b in plan["batches"]}
    assert all(r["best_fps"] >= r["median_fps"] > 0 for r in record["models"])
    steps = {(r["amp"], r["instances"]): r for r in record["train_step"]}
    assert set(steps) == {(False, False), (False, True)}
    assert all(r["seconds"] > 0 and r["peak_mb"] > 0 for r in steps.values())
    (run,) = record["whole_run"]
    assert run["frames"] == plan["sequences"] * plan["frames"] and run["pairs"] == run["frames"] - plan["sequences"]
    assert run["run_over_flow"] == run["run_s"] / run["flow_alone_s"] > 0
    for header in ("| model | precision | batch |", "| size | batch | AMP | instances |", "| run / RAFT alone |"):
        assert header in done.stdout
    printed = subprocess.run([sys.executable, str(ROOT / "bench" / "gpu_check.py"), "--table", str(out)],
                             capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert printed.strip() and printed.strip() in done.stdout

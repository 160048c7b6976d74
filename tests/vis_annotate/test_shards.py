"""Shards balanced by frame count: the bound of greedy list scheduling, the same assignment on every
machine, the frame counts taken from the input, the SLURM / Kubernetes indices, the job files."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REPO
from source_trees import box_detections, write_video

from vis_annotate.cli import main
from vis_annotate.config import resolve_config
from vis_annotate.run.plan import build_plan
from vis_annotate.run.runner import parse_shard, run
from vis_annotate.run.shards import assign, frame_weight, frame_weights
from vis_annotate.sources import FrameOptions
from vis_annotate.sources.sequence import ImageSequence
from vis_annotate.sources.video import VideoSequence

DOCS = REPO / "docs"


def loads(weights, shards, count):
    return [sum(w for w, k in zip(weights, shards) if k == j) for j in range(count)]


@pytest.mark.parametrize("count", [2, 3, 7, 16, 40])
@pytest.mark.parametrize("lengths", ["uniform", "heavy-tailed", "one long drive"])
def test_the_largest_shard_is_within_one_longest_sequence_of_the_mean(count, lengths):
    rng = np.random.default_rng(count)
    for _ in range(20):
        n = int(rng.integers(1, 200))
        if lengths == "uniform":
            weights = rng.integers(20, 120, n)
        elif lengths == "heavy-tailed":
            weights = np.ceil(rng.pareto(1.2, n) * 50).astype(int) + 2
        else:
            weights = rng.integers(20, 60, n)
            weights[rng.integers(n)] = 5000
        weights = [int(w) for w in weights]
        shards = assign(weights, count)
        assert all(0 <= k < count for k in shards) and len(shards) == n
        load = loads(weights, shards, count)
        assert sum(load) == sum(weights)  # every sequence in exactly one shard
        assert max(load) <= sum(weights) / count + max(weights), (load, weights)


def test_frame_balance_beats_the_split_by_name_and_ties_stay_round_robin():
    # Eight sequences, every other one four times as long: by name, shard 0 of 2 gets every long one.
    weights = [400, 100] * 4
    by_name = loads(weights, [i % 2 for i in range(8)], 2)
    balanced = loads(weights, assign(weights, 2), 2)
    assert by_name == [1600, 400] and balanced == [1000, 1000]
    # Equal lengths: sequence i goes to shard i mod N, as the split by name did.
    assert assign([30] * 7, 3) == [0, 1, 2, 0, 1, 2, 0]
    # Longest first, to the least loaded shard, the lower index on ties: worked by hand.
    # 9 -> 0; 7 -> 1; 7 -> 1 (7 < 9); 5 -> 0 (9 < 14); 2 -> 0 (14 = 14): loads 16 and 14.
    assert assign([5, 9, 2, 7, 7], 2) == [0, 0, 0, 1, 1]
    assert assign([], 4) == [] and assign([3, 1], 5) == [0, 1]
    with pytest.raises(ValueError, match="at least 1"):
        assign([1], 0)


def write_frames(root: Path, lengths: dict[str, int]) -> Path:
    rng = np.random.default_rng(0)
    for seq, n in lengths.items():
        (root / seq).mkdir(parents=True)
        for t in range(n):
            cv2.imwrite(str(root / seq / f"{t:04d}.png"), rng.integers(0, 255, (32, 48, 3), dtype=np.uint8))
    frames = {seq: [f"{t:04d}.png" for t in range(n)] for seq, n in lengths.items()}
    box_detections(root.parent / "detections.json", frames, 32, 48)
    return root


def test_frame_weights_come_from_the_input_without_reading_a_frame(tmp_path):
    files = [tmp_path / f"{t}.png" for t in range(10)]  # never written: counting must not read them
    seq = ImageSequence("s", files, options=FrameOptions(every=3), camera=lambda h, w: None)
    assert frame_weight(seq) == 4  # frames 0, 3, 6, 9
    frames = [np.full((16, 24, 3), 40 * t, np.uint8) for t in range(7)]
    write_video(tmp_path / "clip.avi", frames)
    video = VideoSequence(tmp_path / "clip.avi", options=FrameOptions(every=2))
    assert frame_weight(video) == 4 and frame_weight(None) == 0
    (tmp_path / "broken.avi").write_bytes(b"not a video")
    broken = VideoSequence(tmp_path / "broken.avi", options=FrameOptions())
    assert frame_weight(broken) is None
    assert frame_weights([seq, broken, video]) == [4, 4, 4]  # the unknown one counts as the mean
    assert frame_weights([broken]) == [1]


def test_every_shard_computes_the_same_assignment_whatever_the_others_did(tmp_path):
    lengths = {"a_long": 40, "b": 10, "c": 12, "d": 9, "e": 11, "f": 8}
    root = write_frames(tmp_path / "input", lengths)
    cfg = resolve_config("folder", root, tmp_path / "out", detections=str(tmp_path / "detections.json"), flow="dis")
    plans = [build_plan(cfg, (k, 3)) for k in range(3)]
    names = [sorted(p.name for p in plan.todo) for plan in plans]
    assert sorted(sum(names, [])) == sorted(lengths)  # each sequence in exactly one shard
    assert names[0] == ["a_long"]  # the long drive has a shard to itself
    frames = [sum(lengths[n] for n in shard) for shard in names]
    assert max(frames) <= sum(lengths.values()) / 3 + max(lengths.values())
    assert plans[0].frames == lengths
    # Shard 1 annotates its share; the others' plans, made now, assign as before.
    summary = run(cfg, shard=(1, 3), progress=False)
    assert sorted(summary.done) == names[1]
    again = [sorted(p.name for p in build_plan(cfg, (k, 3), force=True).todo) for k in range(3)]
    assert again == names
    assert sorted(p.name for p in build_plan(cfg, (1, 3)).skipped) == names[1]
    # A Kubernetes pod of index 0 sees its share, with the frames it holds.
    args = ["run", "--input", str(root), "--output", str(tmp_path / "out"), "--detections"]
    args += [str(tmp_path / "detections.json"), "--flow", "dis", "--shard-count", "3", "--dry-run"]
    result = CliRunner().invoke(main, args, env={"JOB_COMPLETION_INDEX": "0", "SLURM_ARRAY_TASK_ID": None})
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[:2] == ["shard 0/3 (40 of 90 frames): 1 to annotate, 0 already done", "  annotate a_long"]


def test_parse_shard_reads_a_kubernetes_indexed_job(monkeypatch):
    for var in ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "JOB_COMPLETION_INDEX", "VIS_ANNOTATE_SHARD_COUNT"):
        monkeypatch.delenv(var, raising=False)
    assert parse_shard(None) == (0, 1)
    monkeypatch.setenv("JOB_COMPLETION_INDEX", "2")
    with pytest.raises(ValueError, match="JOB_COMPLETION_INDEX=2 .* --shard-count N or set VIS_ANNOTATE_SHARD_COUNT"):
        parse_shard(None)
    monkeypatch.setenv("VIS_ANNOTATE_SHARD_COUNT", "4")
    assert parse_shard(None) == (2, 4)
    assert parse_shard(None, 3) == (2, 3)  # the option wins over the environment
    with pytest.raises(ValueError, match=r"JOB_COMPLETION_INDEX.*0 <= K < N, got '2/2'"):
        parse_shard(None, 2)
    monkeypatch.setenv("VIS_ANNOTATE_SHARD_COUNT", "four")
    with pytest.raises(ValueError, match="VIS_ANNOTATE_SHARD_COUNT.*must be integers, got '2/four'"):
        parse_shard(None)
    assert parse_shard("0/5") == (0, 5)  # --shard wins
    with pytest.raises(ValueError, match="--shard-count .* no --shard"):
        parse_shard("0/5", 5)
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "1")
    monkeypatch.setenv("SLURM_ARRAY_TASK_COUNT", "2")
    assert parse_shard(None) == (1, 2)  # SLURM first
    monkeypatch.delenv("JOB_COMPLETION_INDEX")
    with pytest.raises(ValueError, match="--shard-count .* needs JOB_COMPLETION_INDEX"):
        parse_shard(None, 2)


def run_lines(text: str) -> list[str]:
    """The `vis-annotate run ...` command of a job file, line continuations joined."""
    joined = re.sub(r"\\\n\s*", " ", text)
    return [line.strip().strip('"') for line in joined.splitlines() if "vis-annotate run" in line]


def test_the_job_files_match_their_scheduler_and_the_cli():
    options = {opt for p in main.commands["run"].params for opt in p.opts}
    slurm = (DOCS / "jobs" / "annotate.sbatch").read_text()
    kube = (DOCS / "jobs" / "annotate-indexed-job.yaml").read_text()
    array = re.search(r"^#SBATCH --array=0-(\d+)$", slurm, re.M)
    assert array, "the SLURM file starts its array at 0"
    completions = re.search(r"^\s+completions: (\d+)$", kube, re.M)
    parallelism = re.search(r"^\s+parallelism: (\d+)$", kube, re.M)
    count = re.search(r"name: VIS_ANNOTATE_SHARD_COUNT\n\s+value: \"(\d+)\"", kube)
    assert re.search(r"^\s+completionMode: Indexed$", kube, re.M)
    assert completions and count and completions[1] == count[1] and int(parallelism[1]) <= int(completions[1])
    for text in (slurm, kube):
        (line,) = run_lines(text)
        words = shlex.split(line)
        used = {w.split("=")[0] for w in words if w.startswith("--")}
        assert used <= options, used - options
        assert "--shard" not in used  # the scheduler's index is read from the environment

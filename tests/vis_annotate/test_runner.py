"""The whole job on small synthetic videos: the on-disk contract, resume, shards, failures, scores."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from fresh_python import python_stdout
from official_loader import associate_like_official, load_scene_like_official
from synth_runs import dataset_files
from synth_runs import synth_config as config

from vis_annotate.classes import DEFAULT_CLASS_MAP
from vis_annotate.cli import main
from vis_annotate.config import RunConfig, resolve_config
from vis_annotate.evaluate import evaluate_mots
from vis_annotate.run.plan import build_plan
from vis_annotate.run.runner import STATE, parse_shard, run
from vis_annotate.run.sequence import BackgroundWriter, StageTimer
from vis_annotate.synth import generate
from vis_annotate.writers.mots import read_mots

FRAMES, H, W = 10, 128, 416


SYNTH = dict(preset="clean", sequences=3, frames=FRAMES, height=H, width=W, seed=3)  # conftest.synth




@pytest.fixture(scope="module")
def dataset(synth, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("out")
    summary = run(config(synth, out), progress=False)
    assert summary.failed == [] and summary.merged
    return out


def test_writes_the_insta_dm_contract(synth, dataset):
    names = sorted(p.name for p in (synth / "input").iterdir())
    for name in names:
        stems = sorted(p.stem for p in (synth / "input" / name).glob("*.png"))
        jpgs = sorted((dataset / "image" / name).glob("*.jpg"))
        assert [p.stem for p in jpgs] == stems
        K = np.genfromtxt(dataset / "image" / name / "cam.txt").reshape(3, 3)
        np.testing.assert_allclose(K, np.loadtxt(synth / "input" / name / "cam.txt"), rtol=1e-6)
        for sub in ("flow_f", "flow_b"):
            flos = sorted((dataset / sub / name).glob("*.flo"))
            assert [p.stem for p in flos] == stems[:-1]
            flow = cv2.readOpticalFlow(str(flos[0]))
            assert flow.shape == (H, W, 2)
        for stem in stems:
            seg = np.load(dataset / "segmentation" / name / f"{stem}.npy")
            assert seg.dtype == np.uint8 and seg.shape[1:] == (H, W) and not seg[0].any()
            area = seg[1:].reshape(len(seg) - 1, -1).sum(1)
            assert list(area) == sorted(area, reverse=True)
            ids = cv2.imread(str(dataset / "instances" / name / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
            assert ids.dtype == np.uint16
            # The same masks in both files.
            assert (ids > 0).sum() == seg[1:].sum() and seg[1:].sum(0).max() <= 1
    for split in ("train.txt", "val.txt"):
        text = (dataset / split).read_text()
        assert text == "" or text.endswith("\n")
    listed = (dataset / "train.txt").read_text().split() + (dataset / "val.txt").read_text().split()
    assert sorted(listed) == names
    manifest = json.loads((dataset / "manifest.json").read_text())
    assert sorted(manifest["sequences"]) == names and manifest["config"]["tracker"]["tau"] == 0.5
    assert manifest["totals"]["frames"] == 3 * FRAMES


def test_the_official_loader_reads_every_train_sample_and_links_instances(dataset):
    linked = pairs = 0
    for split in ("train.txt", "val.txt"):
        for scene in load_scene_like_official(dataset, split):
            n = len(scene["images"])
            assert len(scene["segs"]) == n and len(scene["flow_f"]) == len(scene["flow_b"]) == n - 1
            np.testing.assert_allclose(scene["K"], np.loadtxt(dataset / "image" / scene["name"] / "cam.txt"))
            for t in range(n - 1):
                s0, s1 = scene["segs"][t], scene["segs"][t + 1]
                if len(s0) > 1 and len(s1) > 1:
                    pairs += 1
                    linked += associate_like_official(s0, s1, scene["flow_f"][t], scene["flow_b"][t]) > 0
    assert pairs > 0 and linked / pairs > 0.9


def test_mots_and_youtube_vis_agree_with_instance_maps(dataset):
    ytvis = json.loads((dataset / "youtube_vis.json").read_text())
    assert [v["id"] for v in ytvis["videos"]] == [1, 2, 3]
    for video in ytvis["videos"]:
        name = video["file_names"][0].split("/")[0]
        objects = read_mots(dataset / "mots" / f"{name}.txt")
        for obj in objects:
            stem = video["file_names"][obj.frame].split("/")[1].removesuffix(".jpg")
            ids = cv2.imread(str(dataset / "instances" / name / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(obj.mask(), ids == obj.object_id)
        tracks = {o.track_id for o in objects}
        assert len([a for a in ytvis["annotations"] if a["video_id"] == video["id"]]) == len(tracks)


def test_track_ids_are_ordered_by_size(dataset):
    for path in (dataset / "mots").glob("*.txt"):
        biggest: dict[int, int] = {}
        for o in read_mots(path):
            biggest[o.track_id] = max(biggest.get(o.track_id, 0), int(o.mask().sum()))
        ids = sorted(biggest)
        assert ids == list(range(1, len(ids) + 1))
        assert [biggest[i] for i in ids] == sorted(biggest.values(), reverse=True)


def test_clean_videos_score_high(synth, dataset):
    scores = evaluate_mots(synth / "gt", dataset / "mots")
    assert scores["missing"] == []
    assert scores["average"]["HOTA"] > 0.8 and scores["average"]["IDF1"] > 0.85


def test_resume_skips_done_and_reuses_flow_for_new_tau(synth, dataset, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(dataset, out)
    again = run(config(synth, out), progress=False)
    assert again.done == [] and len(again.skipped) == 3
    retuned = run(config(synth, out, tau=0.6), progress=False)
    assert len(retuned.done) == 3
    for name in retuned.done:
        stats = json.loads((out / STATE / name / "done.json").read_text())
        assert stats["flow_cached"]
    assert json.loads((out / "manifest.json").read_text())["config"]["tracker"]["tau"] == 0.6


def test_shards_merge_when_the_last_one_finishes(synth, dataset, tmp_path):
    out = tmp_path / "out"
    cfg = config(synth, out)
    first = run(cfg, shard=(0, 2), progress=False)
    assert len(first.done) == 2 and not first.merged
    assert not (out / "youtube_vis.json").exists()
    assert build_plan(cfg).states()["pending"] == ["seq0001"]
    second = run(cfg, shard=(1, 2), progress=False)
    assert second.done == ["seq0001"] and second.merged
    assert dataset_files(out) == dataset_files(dataset)


def test_a_run_killed_mid_sequence_resumes_to_the_same_files(synth, dataset, tmp_path, monkeypatch):
    import vis_annotate.run.sequence as annotate

    real, calls = annotate.write_instance_map, []

    def killed_halfway_through_seq0001(*args):
        calls.append(args[0])
        if len(calls) == FRAMES + FRAMES // 2:
            raise KeyboardInterrupt  # like a kill, it is no sequence failure: the run stops
        real(*args)

    out = tmp_path / "out"
    monkeypatch.setattr(annotate, "write_instance_map", killed_halfway_through_seq0001)
    with pytest.raises(KeyboardInterrupt):
        run(config(synth, out), progress=False)
    monkeypatch.undo()
    assert (out / STATE / "seq0000" / "done.json").is_file()
    assert not (out / STATE / "seq0001" / "done.json").exists() and (out / "instances" / "seq0001").is_dir()
    again = run(config(synth, out), progress=False)
    assert again.skipped[0] == "seq0000" and again.done[0] == "seq0001" and again.merged
    assert dataset_files(out) == dataset_files(dataset)


def test_parallel_jobs_write_the_same_files(synth, dataset, tmp_path):
    out = tmp_path / "out"
    run(config(synth, out), jobs=2, progress=False)
    assert dataset_files(out) == dataset_files(dataset)


def test_tracks_json_lists_what_the_files_hold(dataset):
    for path in sorted((dataset / "mots").glob("*.txt")):
        summary = json.loads((dataset / STATE / path.stem / "tracks.json").read_text())
        written: dict[int, set[int]] = {}
        for obj in read_mots(path):
            written.setdefault(obj.track_id, set()).add(obj.frame)
            track = summary["tracks"][obj.track_id - 1]
            assert track["id"] == obj.track_id and track["category"] == obj.class_id
            assert DEFAULT_CLASS_MAP[track["coco_category"]] == obj.class_id
        assert [t["id"] for t in summary["tracks"]] == sorted(written)
        for track in summary["tracks"]:
            assert not set(track["frames"]) & set(track["interpolated"])
            assert set(track["frames"]) | set(track["interpolated"]) == written[track["id"]]
            assert track["frames"] == sorted(track["frames"])


@pytest.mark.parametrize("damage", ["not a flow", "NaN", "another size"])
def test_an_unreadable_flow_cache_is_computed_again(synth, dataset, tmp_path, caplog, damage):
    from vis_annotate.writers.instadm import read_flow, write_flow

    out = tmp_path / "out"
    shutil.copytree(dataset, out)
    broken = out / "flow_f" / "seq0002" / "000003.flo"
    if damage == "not a flow":
        broken.write_bytes(b"PIEH not a flow")
    elif damage == "NaN":  # a NaN velocity failed the sequence on every run (the cache was trusted)
        flow = read_flow(broken)
        flow[5:9, 5:9] = np.nan
        write_flow(broken, flow)
    else:  # a flow of 32x48 frames was used beside frames of another size
        write_flow(broken, np.zeros((32, 48, 2), np.float32))
    with caplog.at_level(logging.WARNING, logger="vis_annotate"):
        summary = run(config(synth, out, tau=0.6), progress=False)
    assert len(summary.done) == 3 and summary.failed == []
    assert "seq0002: cached flow unreadable" in caplog.text and "000003.flo" in caplog.text
    stats = {n: json.loads((out / STATE / n / "done.json").read_text()) for n in summary.done}
    assert not stats["seq0002"]["flow_cached"] and stats["seq0000"]["flow_cached"]
    assert broken.read_bytes() == (dataset / "flow_f" / "seq0002" / "000003.flo").read_bytes()
    # The flows are cached again for the next run.
    assert run(config(synth, out, tau=0.5), progress=False).done == summary.done
    assert json.loads((out / STATE / "seq0002" / "done.json").read_text())["flow_cached"]


def test_a_failing_write_fails_its_sequence_and_the_run_goes_on(synth, tmp_path):
    out = tmp_path / "out"
    (out / "mots" / "seq0001.txt").mkdir(parents=True)  # the MOTS file cannot replace a folder
    summary = run(config(synth, out), progress=False)
    assert summary.failed == ["seq0001"] and summary.done == ["seq0000", "seq0002"]
    failure = json.loads((out / STATE / "seq0001" / "failed.json").read_text())
    assert "seq0001.txt" in failure["error"] and "Traceback" in failure["traceback"]
    assert not (out / STATE / "seq0001" / "done.json").exists()


def test_background_writer_raises_the_first_failure_and_stops():
    def disk_full(*_):
        raise OSError("disk full")

    timer, written = StageTimer(), []
    writer = BackgroundWriter(timer, max_pending=1)
    writer.submit(disk_full)
    with pytest.raises(OSError, match="disk full"):
        writer.submit(written.append, 1)  # the queue is full: waits for the failed write
    writer.close()  # the write queued behind it still runs, then the thread stops
    assert written == [1] and timer.seconds["write"] > 0
    with pytest.raises(RuntimeError):
        writer.submit(written.append, 2)

    last = BackgroundWriter(StageTimer())
    last.submit(written.append, 3)
    last.submit(disk_full)
    with pytest.raises(OSError, match="disk full"):
        last.close()
    assert written == [1, 3]


def test_a_broken_frame_fails_its_sequence_only(synth, tmp_path):
    broken = tmp_path / "input"
    shutil.copytree(synth / "input", broken)
    (broken / "seq0001" / "000004.png").write_bytes(b"garbage")
    out = tmp_path / "out"
    cfg = resolve_config("folder", broken, out, detections=str(synth / "detections.json"))
    summary = run(cfg, progress=False)
    assert summary.failed == ["seq0001"] and sorted(summary.done) == ["seq0000", "seq0002"]
    failure = json.loads((out / STATE / "seq0001" / "failed.json").read_text())
    assert "000004.png: cannot be read" in failure["error"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert list(manifest["failed"]) == ["seq0001"]
    listed = (out / "train.txt").read_text().split() + (out / "val.txt").read_text().split()
    assert "seq0001" not in listed
    # Fixing the frame and running again finishes only the failed sequence.
    shutil.copy(synth / "input" / "seq0001" / "000004.png", broken / "seq0001" / "000004.png")
    again = run(cfg, progress=False)
    assert again.done == ["seq0001"] and again.failed == []


def test_each_frame_is_decoded_once(synth, tmp_path, monkeypatch):
    """The intrinsics take the frames' size from the first frame read, not from a decode of their own."""
    import vis_annotate.sources.sequence as sequence_module

    decoded = []
    real = sequence_module.read_image
    monkeypatch.setattr(sequence_module, "read_image", lambda path: decoded.append(Path(path)) or real(path))
    cfg = resolve_config("folder", synth / "input", tmp_path / "out", detections=str(synth / "detections.json"))
    assert run(cfg, progress=False).failed == []
    frames = sorted((synth / "input").glob("*/*.png"))
    assert sorted(decoded) == frames
    for name in ("seq0000", "seq0001", "seq0002"):
        K = np.genfromtxt(tmp_path / "out" / "image" / name / "cam.txt").reshape(3, 3)
        np.testing.assert_allclose(K, np.loadtxt(synth / "input" / name / "cam.txt"), rtol=1e-6)


def test_parse_shard(monkeypatch):
    assert parse_shard("1/4") == (1, 4)
    for bad in ("4/4", "x/2", "1"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "3")  # sbatch --array=1-3: the last task
    monkeypatch.setenv("SLURM_ARRAY_TASK_MIN", "1")
    monkeypatch.setenv("SLURM_ARRAY_TASK_COUNT", "3")
    assert parse_shard(None) == (2, 3)
    monkeypatch.setenv("SLURM_ARRAY_TASK_STEP", "2")
    with pytest.raises(ValueError, match="step"):
        parse_shard(None)


def test_cli_run_evaluate_and_errors(synth, tmp_path):
    runner = CliRunner()
    out = tmp_path / "out"
    args = ["run", "--dataset", "folder", "--input", str(synth / "input"), "--output", str(out)]
    args += ["--detections", str(synth / "detections.json"), "--flow", "dis", "--tau", "0.5"]
    result = runner.invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "3 annotated" in result.output
    result = runner.invoke(main, ["evaluate", "--gt", str(synth / "gt"), "--results", str(out / "mots")])
    assert result.exit_code == 0 and "HOTA" in result.output
    result = runner.invoke(main, ["run", "--input", str(synth / "input"), "--output", str(out)])
    assert result.exit_code == 2 and "--detections" in result.output
    result = runner.invoke(main, args + ["--tau", "1.5"])
    assert result.exit_code == 2 and "tau must be in [0.0, 1.0), got 1.5" in result.output
    result = runner.invoke(main, args[:-4] + ["--dataset", "nope"])
    assert result.exit_code == 2 and "unknown dataset preset" in result.output
    result = runner.invoke(main, args + ["--dry-run"])
    assert result.exit_code == 0 and "skip" in result.output


def test_cli_status_and_merge_read_the_run_recorded_in_out(synth, dataset, tmp_path):
    runner = CliRunner()
    out = tmp_path / "out"
    result = runner.invoke(main, ["status", "--output", str(out)])
    assert result.exit_code == 2 and "holds no vis-annotate run" in result.output and "run.json" in result.output
    run(config(synth, out), shard=(0, 2), progress=False)
    result = runner.invoke(main, ["status", "--output", str(out)])
    assert result.exit_code == 0
    assert result.output.splitlines() == ["done: 2  (seq0000, seq0002)", "failed: 0", "pending: 1  (seq0001)"]
    result = runner.invoke(main, ["merge", "--output", str(out)])
    assert result.exit_code == 2 and "1 sequence(s) still pending" in result.output
    run(config(synth, out), shard=(1, 2), progress=False)
    for name in ("youtube_vis.json", "train.txt", "val.txt", "manifest.json"):
        (out / name).unlink()
    moved = tmp_path / "moved"  # a shared folder mounted elsewhere: OUT is where it is now
    out.rename(moved)
    result = runner.invoke(main, ["merge", "--output", str(moved)])
    assert result.exit_code == 0 and f"written to {moved}" in result.output
    assert dataset_files(moved) == dataset_files(dataset)
    assert json.loads((moved / "manifest.json").read_text())["totals"]["sequences"] == 3


def test_a_corrupt_marker_is_one_clear_error(synth, dataset, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(dataset, out)
    (out / STATE / "seq0001" / "done.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"seq0001/done.json: not valid JSON .*delete it"):
        run(config(synth, out), progress=False)
    result = CliRunner().invoke(main, ["status", "--output", str(out)])
    assert result.exit_code == 2 and "done.json: not valid JSON" in result.output


def test_cli_presets_lists_every_preset_with_its_description():
    result = CliRunner().invoke(main, ["presets"])
    assert result.exit_code == 0
    lines = {line.split()[0]: line for line in result.output.splitlines()}
    assert {"folder", "kitti", "cityscapes", "synthetic"} <= set(lines)
    assert "832x256" in lines["kitti"] and "vis-annotate synth" in lines["synthetic"]


def test_config_routes_tracker_settings_and_reads_back_from_json(synth, tmp_path):
    cfg = config(synth, tmp_path, tau=0.6, shape_gate=2.5, dis_preset="fast")
    assert (cfg.tracker.tau, cfg.tracker.shape_gate, cfg.tracker.max_lost, cfg.dis_preset) == (0.6, 2.5, 10, "fast")
    assert RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="unknown run configuration keys"):
        RunConfig.from_dict(cfg.to_dict() | {"speed": 1})
    with pytest.raises(ValueError, match="unknown tracker settings"):
        RunConfig.from_dict(cfg.to_dict() | {"tracker": {"tua": 0.5}})


def test_help_does_not_import_torch():
    code = "import sys; from vis_annotate.cli import main; import vis_annotate.run.runner; print('torch' in sys.modules)"
    assert python_stdout(code).strip() == "False"


def test_presets_load_from_the_package():
    from vis_annotate.config import load_preset, preset_names

    assert {"folder", "kitti", "cityscapes", "synthetic"} <= set(preset_names())
    assert load_preset("kitti")["height"] == 256 and load_preset("kitti")["segmenter"] == "maskrcnn"


def test_noisy_videos_meet_the_tracking_bar(tmp_path):
    """Regression guard on a noisy set (not the sets the defaults were chosen on)."""
    data = tmp_path / "noisy"
    generate(data, preset="noisy", sequences=2, frames=30, height=H, width=W, seed=11)
    out = tmp_path / "out"
    run(resolve_config("folder", data / "input", out, detections=str(data / "detections.json")), progress=False)
    avg = evaluate_mots(data / "gt", out / "mots")["average"]
    assert avg["AssA"] > 0.7 and avg["IDF1"] > 0.75, avg


def test_rerun_after_a_frame_is_removed_matches_a_fresh_run(synth, tmp_path):
    data = tmp_path / "input"
    shutil.copytree(synth / "input", data)
    cfg = resolve_config("folder", data, tmp_path / "out", detections=str(synth / "detections.json"))
    run(cfg, progress=False)
    (data / "seq0000" / "000004.png").unlink()  # a middle frame: the flows around it change
    again = run(cfg, progress=False)
    assert again.done == ["seq0000"]
    fresh = tmp_path / "fresh"
    run(resolve_config("folder", data, fresh, detections=str(synth / "detections.json")), progress=False)
    for sub in ("image", "segmentation", "flow_f", "flow_b", "instances"):
        names = sorted(p.name for p in (fresh / sub / "seq0000").iterdir())
        assert sorted(p.name for p in (tmp_path / "out" / sub / "seq0000").iterdir()) == names, sub
        if sub in ("flow_f", "flow_b", "segmentation"):
            for name in names:
                a = (tmp_path / "out" / sub / "seq0000" / name).read_bytes()
                assert a == (fresh / sub / "seq0000" / name).read_bytes(), f"{sub}/{name}"


def test_force_recomputes_flows_and_other_files_stay(synth, dataset, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(dataset, out)
    depth = out / "image" / "seq0000" / "000000.npy"  # ground-truth depth as KITTI val scenes keep it
    np.save(depth, np.ones((2, 2)))
    summary = run(config(synth, out), force=True, progress=False)
    assert len(summary.done) == 3 and depth.is_file()
    assert not json.loads((out / STATE / "seq0000" / "done.json").read_text())["flow_cached"]


def test_setup_errors_stop_before_any_sequence(synth, tmp_path):
    wrong = tmp_path / "d.json"
    data = json.loads((synth / "detections.json").read_text())
    for img in data["images"]:
        img["file_name"] = img["file_name"].replace("/", "_")  # not <seq>/<frame file>
    wrong.write_text(json.dumps(data))
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="no image entry matches.*seq0000/000000.png"):
        run(resolve_config("folder", synth / "input", out, detections=str(wrong)), progress=False)
    assert not (out / "train.txt").exists()
    result = CliRunner().invoke(
        main, ["run", "--input", str(synth / "input"), "--output", str(out), "--detections", str(tmp_path / "no.json")]
    )
    assert result.exit_code == 2 and "does not exist" in result.output


def test_demo_runs_twice_in_the_same_folder(tmp_path):
    runner = CliRunner()
    args = ["demo", "--out", str(tmp_path / "demo"), "--sequences", "1", "--frames", "8"]
    for _ in range(2):
        result = runner.invoke(main, args)
        assert result.exit_code == 0, result.output
        assert "HOTA" in result.output and "dataset written" in result.output


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["noisy", "fast"])
def test_full_size_synthetic_sets_meet_the_bar(tmp_path, preset):
    """The command line's defaults on 832x256 sets of a seed not used to choose them."""
    data = tmp_path / preset
    generate(data, preset=preset, sequences=3, frames=40, seed=7)
    out = tmp_path / "out"
    run(resolve_config("folder", data / "input", out, detections=str(data / "detections.json")), progress=False)
    avg = evaluate_mots(data / "gt", out / "mots")["average"]
    assert avg["AssA"] > 0.78 and avg["IDF1"] > 0.86, avg


@pytest.mark.slow
def test_run_with_maskrcnn_and_raft_from_local_weights(tmp_path):
    """The model path end to end (random weights made here: no download; the masks mean nothing)."""
    import torch
    from torchvision.models.detection import maskrcnn_resnet50_fpn
    from torchvision.models.optical_flow import raft_small

    torch.manual_seed(0)
    seg_w, raft_w = tmp_path / "maskrcnn.pth", tmp_path / "raft.pth"
    torch.save(maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91).state_dict(), seg_w)
    torch.save(raft_small(weights=None).state_dict(), raft_w)
    data = tmp_path / "synth"
    generate(data, preset="clean", sequences=1, frames=3, height=128, width=320, seed=1)
    out = tmp_path / "out"
    result = CliRunner().invoke(
        main,
        ["run", "--dataset", "kitti", "--input", str(data / "input"), "--output", str(out),
         "--height", "128", "--width", "320", "--segmenter-model", "v1", "--segmenter-weights", str(seg_w),
         "--raft-model", "raft_small", "--raft-weights", str(raft_w), "--raft-iters", "2"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert len(list((out / "flow_f" / "seq0000").glob("*.flo"))) == 2
    manifest = json.loads((out / "manifest.json").read_text())
    assert {"torch", "torchvision"} <= set(manifest["versions"])


def test_a_run_refused_at_setup_records_nothing(synth, tmp_path, monkeypatch):
    # RAFT's weights are missing: the run stops before it starts, and `status` does not report a
    # run of pending sequences that never began.
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    out = tmp_path / "out"
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        run(config(synth, out, flow="raft"), progress=False)
    assert not (out / STATE / "run.json").exists() and not list((out / STATE).glob("run-*-of-*.json"))
    result = CliRunner().invoke(main, ["status", "--output", str(out)])
    assert result.exit_code == 2 and "holds no vis-annotate run" in result.output

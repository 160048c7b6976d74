"""``insta-dm predict`` and ``insta-dm evaluate depth --checkpoint`` with a model trained here."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import SMALL
from source_trees import write_video

from insta_dm.cli import main
from insta_dm.odometry import read_poses
from insta_dm.predict import Predictor, read_input, write_ply
from insta_dm.visualize import colorize_disparity


@pytest.fixture(scope="module")
def predictor(small_checkpoint) -> Predictor:
    return Predictor(small_checkpoint, device="cpu")


@pytest.mark.parametrize("scale", [0.5, 2.0], ids=["enlarged", "shrunk"])
def test_the_network_sees_frames_resized_as_in_training(predictor, scale):
    # Frames smaller than the network were enlarged with area interpolation (blocky), where the
    # training loader enlarges linearly: the network saw other images than it was trained on.
    from insta_dm.data import SnippetTransform

    h, w = round(predictor.height * scale), round(predictor.width * scale)
    rgb = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    seen = predictor._tensor(rgb)[0].permute(1, 2, 0).mul(255).round().byte().cpu().numpy()
    np.testing.assert_array_equal(seen, SnippetTransform.resize(predictor.height, predictor.width).image(rgb))


def test_predict_on_an_annotated_dataset(small_checkpoint, small_vis_dataset, tmp_path):
    out = tmp_path / "pred"
    args = ["predict", "--checkpoint", str(small_checkpoint), "--input", str(small_vis_dataset), "--output", str(out)]
    result = CliRunner().invoke(main, [*args, "--point-cloud", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert result.output.strip().endswith("(depth/, color/, poses/, objects/, points/)"), result.output
    sequences = sorted(p.name for p in (small_vis_dataset / "image").iterdir())
    for seq in sequences:
        stems = sorted(p.stem for p in (small_vis_dataset / "image" / seq).glob("*.jpg"))
        depths = sorted((out / "depth" / seq).glob("*.npy"))
        assert [p.stem for p in depths] == stems
        depth = np.load(depths[0])
        assert depth.shape == SMALL and depth.dtype == np.float32 and (depth > 0).all()
        color = cv2.imread(str(out / "color" / seq / f"{stems[0]}.png"))
        assert color.shape == (*SMALL, 3)
        header = (out / "points" / seq / f"{stems[0]}.ply").read_bytes().split(b"end_header\n")[0].decode()
        assert f"element vertex {SMALL[0] * SMALL[1]}" in header
        poses = read_poses(out / "poses" / f"{seq}.txt")
        assert poses.shape == (len(stems), 4, 4)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)  # frame 0 is the world
        np.testing.assert_allclose(
            poses[:, :3, :3] @ poses[:, :3, :3].transpose(0, 2, 1), np.eye(3)[None].repeat(len(stems), 0), atol=1e-5
        )
        objects = json.loads((out / "objects" / f"{seq}.json").read_text())
        assert objects["sequence"] == seq and "T_d_fw" in objects["convention"]
        for track in objects["tracks"]:
            for motion in track["motions"]:
                assert motion["T_d_fw"] is None or np.asarray(motion["T_d_fw"]).shape == (4, 4)
    assert any(
        t["motions"] for seq in sequences for t in json.loads((out / "objects" / f"{seq}.json").read_text())["tracks"]
    )


def test_predict_on_a_frame_folder_without_instances(small_checkpoint, small_vis_dataset, tmp_path):
    frames = tmp_path / "clip"
    shutil.copytree(small_vis_dataset / "image" / "seq0000", frames)
    (frames / "cam.txt").unlink()  # unknown camera: guessed
    out = tmp_path / "pred"
    run_dir = small_checkpoint.parent.parent  # a run folder stands for its newest checkpoint
    args = ["predict", "--checkpoint", str(run_dir), "--input", str(frames), "--output", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert len(list((out / "depth" / "clip").glob("*.npy"))) == 8
    assert not (out / "objects").exists() and result.output.strip().endswith("(depth/, color/, poses/)")
    assert read_poses(out / "poses" / "clip.txt").shape == (8, 4, 4)


def test_predict_on_a_video_file(small_checkpoint, small_vis_dataset, tmp_path):
    frames = [cv2.imread(str(p)) for p in sorted((small_vis_dataset / "image" / "seq0001").glob("*.jpg"))]
    video = tmp_path / "clip.avi"
    write_video(video, frames)
    out = tmp_path / "pred"
    args = ["predict", "--checkpoint", str(small_checkpoint), "--input", str(video), "--output", str(out)]
    result = CliRunner().invoke(main, [*args, "--every", "2", "--fov", "90", "--point-cloud"])
    assert result.exit_code == 0, result.output
    stems = sorted(p.stem for p in (out / "depth" / "clip").glob("*.npy"))
    assert stems == ["000000", "000002", "000004", "000006"]  # the video's own frame indices
    assert read_poses(out / "poses" / "clip.txt").shape == (4, 4, 4)
    assert np.load(out / "depth" / "clip" / "000002.npy").shape == SMALL


def test_evaluate_with_a_checkpoint_against_ground_truth(predictor, small_checkpoint, small_vis_dataset, tmp_path):
    # Ground truth = 2.5 times the model's own depth: per-image median scaling makes it exact.
    gt = tmp_path / "gt"
    for seq in read_input(small_vis_dataset):
        for t, stem in enumerate(seq.stems[:3]):
            (gt / seq.name).mkdir(parents=True, exist_ok=True)
            np.save(gt / seq.name / f"{stem}.npy", 2.5 * predictor.depth(seq.read(t)))
    args = ["evaluate", "depth", "--checkpoint", str(small_checkpoint), "--images", str(small_vis_dataset)]
    result = CliRunner().invoke(main, [*args, "--gt", str(gt), "--json", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)  # progress lines go to stderr
    assert report["count"] == 9
    assert report["abs_rel"] < 1e-5 and report["a1"] == 1.0
    assert "object" in json.dumps(report["extra"])  # the dataset's instances split the metrics


def test_evaluate_with_a_checkpoint_needs_its_frames(small_checkpoint, tmp_path):
    args = ["evaluate", "depth", "--checkpoint", str(small_checkpoint), "--gt", str(tmp_path)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "--images" in result.output


def test_colour_map_and_point_cloud(tmp_path):
    depth = np.array([[1.0, 2.0], [4.0, 0.0]], dtype=np.float32)
    colours = colorize_disparity(depth)
    assert colours.shape == (2, 2, 3) and colours.dtype == np.uint8
    rgb = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
    K = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]])
    write_ply(tmp_path / "p.ply", depth, rgb, K)
    head, body = (tmp_path / "p.ply").read_bytes().split(b"end_header\n")
    assert b"element vertex 3" in head  # the pixel without depth is left out
    vertices = np.frombuffer(
        body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    )
    # Pixel (u, v) = (1, 0) at depth 2: x = (1 - 0.5) / 2 * 2 = 0.5, y = (0 - 0.5) / 2 * 2 = -0.5.
    np.testing.assert_allclose([vertices["x"][1], vertices["y"][1], vertices["z"][1]], [0.5, -0.5, 2.0])
    assert tuple(vertices[1])[3:] == (3, 4, 5)


def test_a_missing_input_is_one_clear_error(small_checkpoint, tmp_path):
    args = [
        "predict",
        "--checkpoint",
        str(small_checkpoint),
        "--input",
        str(tmp_path / "nope"),
        "--output",
        str(tmp_path),
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "no such input" in result.output


def test_a_broken_checkpoint_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    result = CliRunner().invoke(
        main, ["predict", "--checkpoint", str(bad), "--input", str(tmp_path), "--output", str(tmp_path)]
    )
    assert result.exit_code == 2 and "bad.pt" in result.output and "Traceback" not in result.output

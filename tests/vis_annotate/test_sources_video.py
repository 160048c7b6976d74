"""Video files as sequences: frames in order, --every, intrinsics, caching, unreadable and damaged files."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from click.testing import CliRunner
from source_trees import box_detections, panning_frames, write_video

from vis_annotate.cli import main
from vis_annotate.run.runner import STATE
from vis_annotate.sources import VideoSequence, VideoSource, build_source
from vis_annotate.sources.camera import intrinsics_from_fov

H, W = 96, 160


def frames(n: int) -> list[np.ndarray]:
    """Frames whose top-left pixel encodes the frame index (MJPG keeps flat areas almost exact)."""
    out = panning_frames(H, W, [3 * t for t in range(n)])
    for t, frame in enumerate(out):
        frame[:16, :16] = (10 * t) % 256
    return out


@pytest.fixture
def clip(tmp_path):
    path = tmp_path / "clip.avi"
    write_video(path, frames(10))
    return path


def index_of(rgb: np.ndarray) -> int:
    return round(float(rgb[4:12, 4:12].mean()) / 10)


def test_a_video_file_is_one_sequence_read_in_order(clip):
    src = build_source("video", clip)
    assert src.names() == ["clip"]
    seq = src.sequence("clip")
    assert len(seq) == 10 and seq.stems == [f"{t:06d}" for t in range(10)]
    assert seq.frame_names[3] == "000003.jpg" and seq.describe(3) == f"{clip} frame 3"
    assert [index_of(seq.read(t)) for t in range(10)] == list(range(10))
    # Reading backwards reopens the file: still the right frames.
    assert [index_of(seq.read(t)) for t in (7, 2)] == [7, 2]
    assert seq.read(0).shape == (H, W, 3)


def test_every_keeps_the_original_frame_index(clip):
    seq = build_source("video", clip, every=3).sequence("clip")
    assert seq.stems == ["000000", "000003", "000006", "000009"]
    assert [index_of(seq.read(t)) for t in range(4)] == [0, 3, 6, 9]


def test_intrinsics_from_fov_or_given_or_guessed(clip):
    K, guessed = build_source("video", clip, fov=90.0, height=48, width=80).sequence("clip").intrinsics()
    assert not guessed
    np.testing.assert_allclose(K, [[40, 0, 39.5], [0, 40, 23.5], [0, 0, 1]])  # half of the 160x96 camera
    np.testing.assert_allclose(intrinsics_from_fov(90.0, H, W), [[80, 0, 79.5], [0, 80, 47.5], [0, 0, 1]])
    K, guessed = build_source("video", clip, fx=100.0, fy=90.0, cx=70.0, cy=40.0).sequence("clip").intrinsics()
    np.testing.assert_allclose(K, [[100, 0, 70], [0, 90, 40], [0, 0, 1]])
    K, guessed = build_source("video", clip).sequence("clip").intrinsics()
    assert guessed and K[0, 0] == W


def test_a_folder_of_videos_and_its_errors(tmp_path):
    write_video(tmp_path / "b.avi", frames(3))
    write_video(tmp_path / "a.AVI", frames(4))
    (tmp_path / "notes.txt").write_text("not a video")
    src = build_source("video", tmp_path)
    assert src.names() == ["a", "b"] and len(src.sequence("a")) == 4
    with pytest.raises(ValueError, match="no video 'c'"):
        src.sequence("c")
    write_video(tmp_path / "b.mp4", frames(3), fourcc="mp4v")
    with pytest.raises(ValueError, match=r"b\.avi and .*b\.mp4 would both be sequence 'b'"):
        src.names()


def test_no_video_files_and_missing_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="no video files"):
        VideoSource(tmp_path).names()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        VideoSource(tmp_path / "nope.mp4")


def test_an_unreadable_video_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video" * 100)
    seq = build_source("video", bad).sequence("bad")
    with pytest.raises(ValueError, match=f"{bad}: OpenCV cannot open it as a video"):
        len(seq)
    with pytest.raises(ValueError, match=f"{bad}: OpenCV cannot open it as a video"):
        seq.intrinsics()


def test_a_truncated_video_names_the_frame_where_it_breaks(tmp_path):
    whole = tmp_path / "whole.avi"
    write_video(whole, frames(30))
    cut = tmp_path / "cut.avi"
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=rf"{cut}: frame 1\d cannot be decoded, though the file announces 30 frames"):
        _ = build_source("video", cut).sequence("cut").stems


@pytest.mark.parametrize("repeats", [[7], list(range(24, 96, 25))])  # one repeat; a 24 -> 25 fps conversion
def test_frames_repeated_whole_are_kept_and_counted(tmp_path, caplog, repeats):
    shown = frames(96)
    for t in reversed(repeats):
        shown.insert(t + 1, shown[t])
    path = tmp_path / "repeats.avi"
    write_video(path, shown)
    seq = build_source("video", path).sequence("repeats")
    assert len(seq) == len(shown)
    at = [t + 1 + k for k, t in enumerate(repeats)]  # where each repeat is in the video
    assert all(np.array_equal(seq.read(t), seq.read(t - 1)) for t in at)
    assert f"{path}: {len(repeats)} frame(s) repeat their predecessor whole" in caplog.text


class _VariableRateCapture:
    """A decoder of ``n`` frames at the given times (ms) whose container announces ``announced``
    frames at ``fps``: OpenCV's estimate for an MKV / WebM without a stored count."""

    def __init__(self, times: list[float], announced: int, fps: float) -> None:
        self.times, self.announced, self.fps, self.read_so_far = times, announced, fps, 0

    def isOpened(self) -> bool:
        return True

    def get(self, prop: int) -> float:
        import cv2

        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.times[self.read_so_far - 1] if self.read_so_far else 0.0
        return {cv2.CAP_PROP_FRAME_COUNT: self.announced, cv2.CAP_PROP_FPS: self.fps}.get(prop, 0.0)

    def read(self):
        if self.read_so_far == len(self.times):
            return False, None
        self.read_so_far += 1
        return True, frames(len(self.times))[self.read_so_far - 1][..., ::-1].copy()

    def release(self) -> None:
        pass


@pytest.mark.parametrize(
    ("times", "complete"),
    [
        ([1000 * t / 30 for t in range(10)] + [1000 + 1000 * t / 30 for t in range(10, 20)], True),  # a 1 s pause
        ([1000 * t / 30 for t in range(20)], False),  # ends 29 frames before the announced end: cut short
    ],
)
def test_a_count_estimated_from_the_duration_is_checked_against_the_last_frames_time(
    tmp_path, monkeypatch, times, complete
):
    import vis_annotate.sources.video as video

    path = tmp_path / "vfr.mkv"
    path.write_bytes(b"")
    monkeypatch.setattr(video.VideoSequence, "_open", lambda self: _VariableRateCapture(times, 49, 30.0))
    seq = build_source("video", path).sequence("vfr")
    if complete:
        assert len(seq) == 20
    else:
        with pytest.raises(ValueError, match="frame 20 cannot be decoded, though the file announces 49 frames"):
            len(seq)


def test_a_sequence_whose_frames_were_read_goes_to_a_worker_process(clip, tmp_path):
    # The static-frame selection decodes frames in the planning process, leaving a decoder open;
    # --jobs sends the sequence to a worker by pickling it (that raised on the open cv2.VideoCapture).
    import pickle

    seq = build_source("video", clip, drop_static_frames=True, cache_dir=tmp_path / "state").sequence("clip")
    assert seq.frame_names and seq.read(len(seq) - 1) is not None  # a decoder is open now
    copy = pickle.loads(pickle.dumps(seq))
    assert copy.stems == seq.stems
    assert [index_of(copy.read(t)) for t in (2, 0)] == [index_of(seq.read(t)) for t in (2, 0)]


def test_the_frame_list_is_cached_by_file_and_options(clip, tmp_path, monkeypatch):
    cache = tmp_path / "state"
    seq = build_source("video", clip, every=2, cache_dir=cache).sequence("clip")
    assert len(seq) == 5
    record = json.loads((cache / "clip" / "source-frames.json").read_text())
    assert record["count"] == 10 and record["kept"] == [0, 2, 4, 6, 8]

    def no_decoding(self):
        raise AssertionError("the video was decoded again")

    monkeypatch.setattr(VideoSequence, "_count", no_decoding)
    assert build_source("video", clip, every=2, cache_dir=cache).sequence("clip").stems == seq.stems
    for changed in (
        build_source("video", clip, every=3, cache_dir=cache),  # other options
        build_source("video", clip, every=2, cache_dir=cache, crop_bottom=0.5),
    ):
        with pytest.raises(AssertionError, match="decoded again"):
            _ = changed.sequence("clip").stems
    os.utime(clip, ns=(1, 1))  # the file changed
    with pytest.raises(AssertionError, match="decoded again"):
        _ = build_source("video", clip, every=2, cache_dir=cache).sequence("clip").stems
    monkeypatch.undo()
    _ = build_source("video", clip, every=2, cache_dir=cache).sequence("clip").stems  # cached again
    monkeypatch.setattr(VideoSequence, "_count", no_decoding)
    monkeypatch.setattr("vis_annotate.sources.sequence.CODE_VERSION", 1000)  # another rule of choosing frames
    with pytest.raises(AssertionError, match="decoded again"):
        _ = build_source("video", clip, every=2, cache_dir=cache).sequence("clip").stems


def test_end_to_end_on_a_video_file(clip, tmp_path):
    seq = build_source("video", clip, every=2).sequence("clip")
    detections = tmp_path / "det.json"
    box_detections(detections, {"clip": seq.frame_names}, H, W)
    out = tmp_path / "out"
    args = ["run", "--dataset", "video", "--input", str(clip), "--output", str(out), "--every", "2", "--fov", "90"]
    result = CliRunner().invoke(
        main, [*args, "--segmenter", "coco-json", "--detections", str(detections), "--flow", "dis"]
    )
    assert result.exit_code == 0, result.output
    assert sorted(p.stem for p in (out / "image" / "clip").glob("*.jpg")) == [
        "000000",
        "000002",
        "000004",
        "000006",
        "000008",
    ]
    np.testing.assert_allclose(np.loadtxt(out / "image" / "clip" / "cam.txt"), intrinsics_from_fov(90.0, H, W))
    done = json.loads((out / STATE / "clip" / "done.json").read_text())
    assert done["frames"] == 5 and not done["intrinsics_guessed"] and done["tracks"] >= 1

"""VISDataset on hand-made datasets (known frames, masks and K) and on one vis-annotate writes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from insta_dm.data import SnippetTransform, VISDataset
from vis_annotate.config import resolve_config
from vis_annotate.run.runner import run
from vis_annotate.synth import generate

K0 = np.array([[40.0, 0.0, 31.5], [0.0, 42.0, 23.5], [0.0, 0.0, 1.0]])


def write_sequence(root: Path, name: str, frames: list[np.ndarray], id_maps: list[np.ndarray], K=K0) -> None:
    """Frames ``[H, W, 3]`` uint8 RGB (or ``[H, W]`` grey) and uint16 id maps as ``000000.jpg``/``.png``..."""
    (root / "image" / name).mkdir(parents=True, exist_ok=True)
    (root / "instances" / name).mkdir(parents=True, exist_ok=True)
    for i, (rgb, ids) in enumerate(zip(frames, id_maps)):
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
        cv2.imwrite(str(root / "image" / name / f"{i:06d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 100])
        cv2.imwrite(str(root / "instances" / name / f"{i:06d}.png"), ids)
    np.savetxt(root / "image" / name / "cam.txt", K)


def grey_sequence(root: Path, name: str, n: int, size=(48, 64)) -> None:
    """``n`` frames of constant grey ``10 + 20 i`` (frame ``i`` is recognisable), no instances."""
    frames = [np.full((*size, 3), 10 + 20 * i, np.uint8) for i in range(n)]
    write_sequence(root, name, frames, [np.zeros(size, np.uint16)] * n)


def write_splits(root: Path, train: list[str], val: list[str]) -> None:
    (root / "train.txt").write_text("".join(f"{n}\n" for n in train))
    (root / "val.txt").write_text("".join(f"{n}\n" for n in val))


def frame_index(image: torch.Tensor) -> int:
    return round((image.mean().item() * 255 - 10) / 20)


def boxes(size, placed: dict[int, tuple[int, int, int, int]]) -> np.ndarray:
    """An id map with object id ``k`` in rows ``r0:r1``, columns ``c0:c1`` for each ``k: (r0, r1, c0, c1)``."""
    ids = np.zeros(size, np.uint16)
    for obj, (r0, r1, c0, c1) in placed.items():
        ids[r0:r1, c0:c1] = obj
    return ids


def mask(size, r0, r1, c0, c1) -> np.ndarray:
    m = np.zeros(size, np.float32)
    m[r0:r1, c0:c1] = 1
    return m


class TestSnippets:
    def test_every_frame_with_both_neighbours_is_a_target(self, tmp_path):
        grey_sequence(tmp_path, "a", 5)
        grey_sequence(tmp_path, "b", 3)
        grey_sequence(tmp_path, "c", 2)
        with pytest.warns(UserWarning, match="sequence c has 2 frame"):
            ds = VISDataset(tmp_path, None, height=48, width=64, augment=False)
        assert len(ds) == 4
        got = [(s["sequence"], s["frame"], frame_index(s["tgt"]), [frame_index(r) for r in s["refs"]]) for s in ds]
        assert got == [
            ("a", "000001", 1, [0, 2]),
            ("a", "000002", 2, [1, 3]),
            ("a", "000003", 3, [2, 4]),
            ("b", "000001", 1, [0, 2]),
        ]
        item = ds[0]
        assert item["tgt"].shape == (3, 48, 64) and item["tgt"].dtype == torch.float32
        assert item["refs"].shape == (2, 3, 48, 64)
        assert item["tgt_masks"].shape == item["ref_masks"].shape == (2, 3, 48, 64)
        assert item["num_instances"].tolist() == [0, 0] and item["num_instances"].dtype == torch.int64
        assert item["track_ids"].shape == (2, 3) and not item["track_ids"].any()
        torch.testing.assert_close(item["K"], torch.tensor(K0, dtype=torch.float32))
        with pytest.raises(IndexError):
            ds[4]

    def test_split_files_pick_the_sequences(self, tmp_path):
        for name, n in (("a", 4), ("b", 3), ("c", 5)):
            grey_sequence(tmp_path, name, n)
        write_splits(tmp_path, ["c", "a"], ["b"])
        train = VISDataset(tmp_path, "train", height=48, width=64)
        val = VISDataset(tmp_path, "val", height=48, width=64)
        assert [s.name for s in train.sequences] == ["c", "a"] and len(train) == 3 + 2
        assert [s.name for s in val.sequences] == ["b"] and len(val) == 1
        assert len(VISDataset(tmp_path, None, height=48, width=64)) == 6


class TestInstances:
    SIZE = (24, 32)

    @pytest.fixture
    def root(self, tmp_path) -> Path:
        # Object ids: track 1 is class 2 (2001), track 2 is class 1 (1002): by object id track 2
        # would come first, by track id (= size order) track 1 does.
        size = self.SIZE
        prev = boxes(size, {1004: (0, 4, 0, 8), 1002: (6, 10, 0, 8), 2003: (12, 16, 0, 8)})
        tgt = boxes(size, {2001: (0, 4, 10, 18), 1002: (6, 10, 10, 18), 2003: (12, 16, 10, 18), 1004: (18, 22, 10, 18)})
        nxt = boxes(size, {1004: (0, 4, 20, 28), 2001: (6, 10, 20, 28), 1005: (12, 16, 20, 28)})
        frames = [np.full((*size, 3), 128, np.uint8)] * 3
        write_sequence(tmp_path, "s", frames, [prev, tgt, nxt])
        return tmp_path

    @pytest.mark.parametrize("max_instances", [2, 3, 5])
    def test_tracks_in_both_frames_by_track_id_up_to_max_instances(self, root, max_instances):
        item = VISDataset(root, None, height=24, width=32, max_instances=max_instances, augment=False)[0]
        # Pair 0 (target, previous): tracks 2, 3, 4; pair 1 (target, next): tracks 1, 4.
        expected = [[2, 3, 4][:max_instances], [1, 4][:max_instances]]
        tgt_rows = {1: (0, 4), 2: (6, 10), 3: (12, 16), 4: (18, 22)}
        ref_rows = [{4: (0, 4), 2: (6, 10), 3: (12, 16)}, {4: (0, 4), 1: (6, 10)}]
        ref_cols = [(0, 8), (20, 28)]
        N = max_instances
        assert item["tgt_masks"].shape == item["ref_masks"].shape == (2, N, *self.SIZE)
        for j in range(2):
            ids = expected[j]
            assert item["track_ids"][j].tolist() == ids + [0] * (N - len(ids))
            assert item["num_instances"][j] == len(ids)
            for k, track in enumerate(ids):
                np.testing.assert_array_equal(item["tgt_masks"][j, k], mask(self.SIZE, *tgt_rows[track], 10, 18))
                np.testing.assert_array_equal(
                    item["ref_masks"][j, k], mask(self.SIZE, *ref_rows[j][track], *ref_cols[j])
                )
            assert not item["tgt_masks"][j, len(ids) :].any() and not item["ref_masks"][j, len(ids) :].any()

    def test_instance_emptied_by_the_resize_is_dropped_and_the_next_takes_its_slot(self, tmp_path):
        size = (40, 60)
        tgt = boxes(size, {1001: (0, 1, 0, 1), 1002: (10, 20, 10, 20), 1003: (20, 30, 30, 40)})
        ref = boxes(size, {1001: (0, 10, 0, 10), 1002: (10, 20, 10, 20), 1003: (20, 30, 30, 40)})
        write_sequence(tmp_path, "s", [np.zeros((*size, 3), np.uint8)] * 3, [ref, tgt, ref])
        full = VISDataset(tmp_path, None, height=40, width=60, max_instances=2, augment=False)[0]
        assert full["track_ids"].tolist() == [[1, 2], [1, 2]]
        # Halving samples source pixels 1, 3, 5...: the one-pixel track 1 at (0, 0) disappears.
        half = VISDataset(tmp_path, None, height=20, width=30, max_instances=2, augment=False)[0]
        assert half["track_ids"].tolist() == [[2, 3], [2, 3]]
        np.testing.assert_array_equal(half["tgt_masks"][0, 0], mask((20, 30), 5, 10, 5, 10))

    def test_instance_cropped_out_of_one_frame_is_dropped(self, tmp_path, monkeypatch):
        size = (40, 60)
        tgt = boxes(size, {1001: (20, 30, 20, 30), 1002: (10, 20, 10, 20), 1003: (20, 30, 30, 40)})
        ref = boxes(size, {1001: (0, 3, 0, 4), 1002: (10, 20, 10, 20), 1003: (20, 30, 30, 40)})
        write_sequence(tmp_path, "s", [np.zeros((*size, 3), np.uint8)] * 3, [ref, tgt, ref])
        crop = SnippetTransform(resized=(46, 69), top=6, left=9, size=size, flip=True)
        monkeypatch.setattr(SnippetTransform, "random", classmethod(lambda cls, rng, h, w: crop))
        item = VISDataset(tmp_path, None, height=40, width=60, max_instances=2)[0]
        assert item["track_ids"].tolist() == [[2, 3], [2, 3]]
        # Track 2 after the same resize, crop and flip in both frames.
        expected = crop.labels(tgt) == 1002
        assert expected.any()
        np.testing.assert_array_equal(item["tgt_masks"][0, 0].numpy().astype(bool), expected)
        np.testing.assert_array_equal(item["ref_masks"][1, 0].numpy().astype(bool), crop.labels(ref) == 1002)

    def test_masks_resize_with_nearest_pixel_centres(self, tmp_path):
        size = (40, 60)
        ids = boxes(size, {2001: (8, 12, 12, 16)})
        write_sequence(tmp_path, "s", [np.zeros((*size, 3), np.uint8)] * 3, [ids] * 3)
        item = VISDataset(tmp_path, None, height=20, width=30, augment=False)[0]
        # Output pixel r samples source 2r + 1: rows 8..11 -> 4, 5; columns 12..15 -> 6, 7.
        np.testing.assert_array_equal(item["tgt_masks"][0, 0], mask((20, 30), 4, 6, 6, 8))
        expected_K = [[20.0, 0.0, 0.5 * 32 - 0.5], [0.0, 21.0, 0.5 * 24 - 0.5], [0.0, 0.0, 1.0]]
        torch.testing.assert_close(item["K"], torch.tensor(expected_K))


def project(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``[N, 3]`` points -> ``[N, 2]`` pixels."""
    p = X @ K.T
    return p[:, :2] / p[:, 2:]


def centroid(weights: np.ndarray) -> np.ndarray:
    """``(u, v)`` centre of mass of an ``[H, W]`` weight map."""
    rows, cols = np.mgrid[: weights.shape[0], : weights.shape[1]]
    return np.array([(weights * cols).sum(), (weights * rows).sum()]) / weights.sum()


class TestIntrinsics:
    POINTS = np.array([[0.3, -0.2, 1.0], [-1.5, 0.7, 4.0], [2.0, 1.0, 9.0]])

    @pytest.mark.parametrize(
        "transform",
        [
            SnippetTransform((24, 32), 0, 0, (24, 32), False),  # downsize by 2
            SnippetTransform((96, 128), 0, 0, (96, 128), False),  # upsize by 2
            SnippetTransform((55, 70), 5, 3, (48, 64), False),  # scale and crop
            SnippetTransform((52, 73), 1, 7, (48, 64), True),  # scale, crop and flip
            SnippetTransform((48, 64), 0, 0, (48, 64), True),  # flip only
        ],
    )
    @pytest.mark.parametrize("skew", [0.0, 1.5])
    def test_new_K_projects_where_the_pixels_went(self, transform, skew):
        K = K0.copy()
        K[0, 1] = skew
        stored = (48, 64)
        uv = project(K, self.POINTS)  # at the stored size
        (h0, w0), (h, w) = stored, transform.resized
        u = (uv[:, 0] + 0.5) * w / w0 - 0.5 - transform.left
        v = (uv[:, 1] + 0.5) * h / h0 - 0.5 - transform.top
        X = self.POINTS.copy()
        if transform.flip:
            u = transform.size[1] - 1 - u
            X[:, 0] *= -1  # the flipped image shows the mirrored scene
        np.testing.assert_allclose(project(transform.intrinsics(K, stored), X), np.stack([u, v], 1), atol=1e-9)

    def test_random_transforms_stay_in_range(self):
        rng = np.random.default_rng(0)
        draws = [SnippetTransform.random(rng, 48, 64) for _ in range(400)]
        for t in draws:
            assert 48 <= t.resized[0] <= round(48 * 1.15) and 64 <= t.resized[1] <= round(64 * 1.15)
            assert 0 <= t.top <= t.resized[0] - 48 and 0 <= t.left <= t.resized[1] - 64 and t.size == (48, 64)
        assert 0.4 < np.mean([t.flip for t in draws]) < 0.6
        assert len({t.resized for t in draws}) > 20  # x and y scales drawn independently
        again = np.random.default_rng(0)
        assert [SnippetTransform.random(again, 48, 64) for _ in range(400)] == draws

    def test_augmented_frames_and_masks_move_as_K_says(self, tmp_path):
        size = (48, 64)
        X = np.array([0.23, -0.115, 1.0])
        (u0, v0) = project(K0, X[None])[0]
        rows, cols = np.mgrid[: size[0], : size[1]]
        blob = 250 * np.exp(-((cols - u0) ** 2 + (rows - v0) ** 2) / (2 * 2.5**2))
        frame = np.repeat(blob[..., None], 3, axis=2).round().astype(np.uint8)
        disc = (cols - u0) ** 2 + (rows - v0) ** 2 <= 36
        write_sequence(tmp_path, "s", [frame] * 3, [disc.astype(np.uint16) * 1001] * 3)
        # The pixelated disc's centre is a little off (u0, v0): the 3D point at its centre.
        X_disc = np.linalg.solve(K0, [*centroid(disc), 1.0])

        torch.manual_seed(0)
        ds = VISDataset(tmp_path, None, height=48, width=64, max_instances=1)
        flips = set()
        for _ in range(16):
            item = ds[0]
            K = item["K"].double().numpy()
            flipped = bool(item["tgt"][0].sum(0).argmax() < size[1] / 2)  # the blob, right of centre, went left
            flips.add(flipped)
            mirror = np.array([-1.0 if flipped else 1.0, 1.0, 1.0])  # the flipped frame shows the mirrored scene
            for image in (item["tgt"], *item["refs"]):
                weights = image[0].double().numpy()
                np.testing.assert_allclose(
                    centroid(weights * (weights > 0.02)), project(K, (mirror * X)[None])[0], atol=0.1
                )
            # Nearest-neighbour resampling moves a small mask's centre by up to ~0.4 px (a 1 px error would show).
            for m in (item["tgt_masks"][0, 0], item["ref_masks"][0, 0], item["ref_masks"][1, 0]):
                np.testing.assert_allclose(centroid(m.numpy()), project(K, (mirror * X_disc)[None])[0], atol=0.45)
        assert flips == {True, False}


class TestRandomness:
    @staticmethod
    def intrinsics(ds, seed) -> list[list[float]]:
        torch.manual_seed(seed)
        loader = torch.utils.data.DataLoader(ds, batch_size=1, num_workers=2)
        return [batch["K"][0].flatten().tolist() for batch in loader]

    def test_workers_differ_and_a_seed_repeats_the_run(self, tmp_path):
        grey_sequence(tmp_path, "a", 6, size=(24, 32))
        ds = VISDataset(tmp_path, None, height=24, width=32)
        ds[0]  # the parent's generator must not be copied into the workers
        first = self.intrinsics(ds, 0)
        assert len(first) == 4 and len({tuple(k) for k in first}) == 4
        assert self.intrinsics(ds, 0) == first
        assert self.intrinsics(ds, 1) != first


class TestErrors:
    @pytest.fixture
    def root(self, tmp_path) -> Path:
        grey_sequence(tmp_path, "a", 3)
        grey_sequence(tmp_path, "b", 4)
        write_splits(tmp_path, ["a", "b"], [])
        return tmp_path

    @pytest.mark.parametrize(
        ("breakage", "error", "message"),
        [
            (lambda r: (r / "image").rename(r / "frames"), FileNotFoundError, "it has no image/ folder"),
            (lambda r: (r / "instances").rename(r / "masks"), FileNotFoundError, "it has no instances/ folder"),
            (lambda r: (r / "train.txt").unlink(), FileNotFoundError, r"it has no train\.txt"),
            (lambda r: (r / "train.txt").write_text("a\nzz\n"), ValueError, "image/zz/ is missing"),
            (lambda r: (r / "instances" / "b").rename(r / "b"), ValueError, "instances/b/ is missing"),
            (lambda r: (r / "image" / "b" / "cam.txt").unlink(), ValueError, r"image/b/cam\.txt is missing"),
            (
                lambda r: (r / "instances" / "b" / "000002.png").unlink(),
                ValueError,
                r"instances/b/ lacks the id maps of 1 frame\(s\) \(000002\)",
            ),
            (
                lambda r: (r / "instances" / "a" / "000001.png").rename(r / "instances" / "a" / "000009.png"),
                ValueError,
                r"instances/a/ lacks the id maps of 1 frame\(s\) \(000001\); "
                r"instances/a/ has 1 id map\(s\) of no frame in image/a/ \(000009\)",
            ),
            (
                lambda r: (r / "image" / "a" / "cam.txt").write_text("1 0 0\n0 1 0\n0 0\n"),
                ValueError,
                r"image/a/cam\.txt: expected 9 finite numbers \(3x3 intrinsics\), got 8 values",
            ),
            (
                lambda r: (r / "image" / "a" / "cam.txt").write_text("1 0 0 0 1 0 0 0 x"),
                ValueError,
                r"cam\.txt: expected 9 numbers",
            ),
            (
                lambda r: (r / "image" / "a" / "cam.txt").write_text("1 0 0 0 1 0 0 1 1"),
                ValueError,
                "not pinhole intrinsics",
            ),
        ],
    )
    def test_a_folder_that_is_not_a_dataset_gets_one_error(self, root, breakage, error, message):
        breakage(root)
        with pytest.raises(error, match=message) as info:
            VISDataset(root, "train", height=48, width=64)
        assert str(info.value).startswith(f"{root}")

    def test_every_problem_in_one_error(self, root):
        (root / "image" / "a" / "cam.txt").unlink()
        (root / "instances" / "b" / "000000.png").unlink()
        with pytest.raises(ValueError, match=r"image/a/cam\.txt is missing; instances/b/ lacks"):
            VISDataset(root, "train", height=48, width=64)

    def test_missing_root_and_bad_options(self, root):
        with pytest.raises(FileNotFoundError, match="no such dataset folder"):
            VISDataset(root / "nope", height=48, width=64)
        with pytest.raises(ValueError, match=r"split: expected one of \('train', 'val'\) or None, got 'test'"):
            VISDataset(root, "test", height=48, width=64)
        with pytest.raises(ValueError, match="height: expected an integer >= 1, got 0"):
            VISDataset(root, height=0, width=64)
        with pytest.raises(ValueError, match="max_instances: expected an integer >= 0, got -1"):
            VISDataset(root, height=48, width=64, max_instances=-1)

    def test_bad_files_of_a_snippet_are_named(self, root):
        ds = VISDataset(root, "train", height=48, width=64)
        png = root / "instances" / "a" / "000001.png"
        cv2.imwrite(str(png), np.zeros((48, 64), np.uint8))
        with pytest.raises(ValueError, match=rf"{png}: expected a single-channel 16-bit PNG id map, got uint8"):
            ds[0]
        cv2.imwrite(str(png), np.zeros((40, 64), np.uint16))
        with pytest.raises(ValueError, match=rf"{png}: frames and id maps of one snippet must share a size"):
            ds[0]
        cv2.imwrite(str(png), boxes((48, 64), {1003: (0, 2, 0, 2), 2003: (4, 6, 4, 6)}))
        with pytest.raises(ValueError, match=rf"{png}: one track id under two class ids"):
            ds[0]
        jpg = root / "image" / "a" / "000000.jpg"
        jpg.write_bytes(b"not a jpeg")
        with pytest.raises(ValueError, match=rf"{jpg}: cannot read the frame"):
            ds[0]


def test_reads_a_dataset_written_by_vis_annotate(tmp_path):
    generate(tmp_path / "synth", preset="clean", sequences=2, frames=6, height=64, width=192, seed=3)
    config = resolve_config(
        "folder", tmp_path / "synth" / "input", tmp_path / "out", detections=str(tmp_path / "synth" / "detections.json")
    )
    assert run(config, progress=False).failed == []
    root = tmp_path / "out"

    pairs_with_instances = 0
    for split in ("train", "val"):
        ds = VISDataset(root, split, height=64, width=192, max_instances=2, augment=False)
        assert len(ds) == 4  # one sequence of 6 frames in each split
        for item in ds:
            seq, stems = item["sequence"], sorted(p.stem for p in (root / "image" / item["sequence"]).glob("*.jpg"))
            t = stems.index(item["frame"])
            tracks = [
                cv2.imread(str(root / "instances" / seq / f"{stems[i]}.png"), cv2.IMREAD_UNCHANGED) % 1000
                for i in (t, t - 1, t + 1)
            ]
            for j in range(2):
                common = sorted((set(np.unique(tracks[0])) & set(np.unique(tracks[j + 1]))) - {0})[:2]
                n = int(item["num_instances"][j])
                assert item["track_ids"][j, :n].tolist() == common and not item["track_ids"][j, n:].any()
                for k, track in enumerate(common):
                    np.testing.assert_array_equal(item["tgt_masks"][j, k].numpy(), tracks[0] == track)
                    np.testing.assert_array_equal(item["ref_masks"][j, k].numpy(), tracks[j + 1] == track)
                pairs_with_instances += n > 0
    assert pairs_with_instances > 0

    ds = VISDataset(root, "train", height=64, width=160)  # augmented, resized
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    assert batch["tgt"].shape == (2, 3, 64, 160) and batch["refs"].shape == (2, 2, 3, 64, 160)
    assert batch["tgt_masks"].shape == (2, 2, 3, 64, 160) and set(batch["tgt_masks"].unique().tolist()) <= {0.0, 1.0}
    assert batch["K"].shape == (2, 3, 3) and len(batch["sequence"]) == 2

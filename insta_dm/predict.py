"""``insta-dm predict``: depth, ego-motion and object motion of a trained model on new frames.

Input: a vis-annotate dataset (its ``image/`` sequences, ``cam.txt`` and ``instances/``), a folder of
frames or of sequence folders, or a video file. Output::

    OUT/depth/<seq>/<stem>.npy     float32 [H, W] depth at the frame's own size (the network's unit)
    OUT/color/<seq>/<stem>.png     disparity, colour-mapped (magma), as the papers show it
    OUT/points/<seq>/<stem>.ply    coloured point cloud (with ``point_cloud``)
    OUT/poses/<seq>.txt            the ego-motion trajectory, KITTI odometry format (T_w_c, frame 0 = world)
    OUT/objects/<seq>.json         per-object 6-DoF motion between consecutive frames (annotated input)

Monocular depth and motion are known up to one scale: the network's unit. ``insta-dm evaluate depth``
median-scales per image, ``evaluate pose`` aligns the trajectory's scale.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from insta_dm.checkpoint import load_checkpoint, resolve_checkpoint
from insta_dm.config import TrainConfig, build_model
from insta_dm.data import SnippetTransform, matched_masks, read_track_map
from insta_dm.geometry import pose_vec_to_mat, scale_intrinsics
from insta_dm.model import InstaDM
from insta_dm.odometry import write_poses
from insta_dm.synthesis import background_mask, forward_project
from insta_dm.visualize import colorize_disparity, with_depth_bar
from vis_annotate.errors import UserError
from vis_annotate.models.weights import state_dict_differences
from vis_annotate.writers.atomic import output_errors

__all__ = ["Predictor", "Frames", "read_input", "predict", "depth_samples", "write_ply"]

log = logging.getLogger(__name__)


class Predictor:
    """A trained Insta-DM model from a checkpoint, run at its training resolution.

    Args:
        checkpoint: a ``RUN/checkpoints/*.pt`` file of ``insta-dm train``, or the run folder ``RUN``
            (its newest checkpoint).
        device: ``"auto"``, ``"cpu"``, ``"cuda"``...
    """

    def __init__(self, checkpoint: str | Path, *, device: str = "auto") -> None:
        self.checkpoint = resolve_checkpoint(checkpoint)
        state = load_checkpoint(self.checkpoint)
        cfg = _checkpoint_config(self.checkpoint, state)
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        self.model: InstaDM = build_model(cfg)
        _check_weights_fit(self.checkpoint, cfg, self.model.state_dict(), state["model"])
        self.model.load_state_dict(state["model"])
        self.model.to(self.device).eval()
        self.height, self.width = cfg.height, cfg.width
        self.max_instances = cfg.max_instances
        self.upscale = cfg.objective.upscale
        self.step = int(state.get("step", 0))

    def _tensor(self, rgb: np.ndarray) -> torch.Tensor:
        """``[H, W, 3]`` uint8 -> ``[1, 3, h, w]`` in [0, 1] at the network's size, resized as the
        training loader resizes (area to shrink, linear to enlarge: area enlarges blockily)."""
        small = SnippetTransform.resize(self.height, self.width).image(rgb)
        return torch.from_numpy(small).to(self.device).permute(2, 0, 1)[None].float().div_(255)

    def _masks(self, masks: np.ndarray) -> torch.Tensor:
        """``[N, H, W]`` bool -> ``[1, N, h, w]`` float at the network's size (nearest, pixel centres)."""
        if masks.shape[0] == 0:
            return torch.zeros(1, 0, self.height, self.width, device=self.device)
        small = [
            cv2.resize(m.astype(np.uint8), (self.width, self.height), interpolation=cv2.INTER_NEAREST_EXACT)
            for m in masks
        ]
        return torch.from_numpy(np.stack(small)).to(self.device)[None].float()

    def network_intrinsics(self, K: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
        """``[1, 3, 3]`` intrinsics of the network's input for frames of ``size = (H, W)`` with ``K``."""
        K_t = torch.as_tensor(K, dtype=torch.float32, device=self.device)[None]
        return scale_intrinsics(K_t, self.width / size[1], self.height / size[0])

    @torch.no_grad()
    def depth(self, rgb: np.ndarray) -> np.ndarray:
        """``[H, W]`` float32 depth of an ``[H, W, 3]`` uint8 RGB frame, at the frame's size (bilinear)."""
        depth = self.model.depth_net.depth(self._tensor(rgb))[0, 0].float().cpu().numpy()
        return cv2.resize(depth, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)

    @torch.no_grad()
    def ego_motion(
        self, first: np.ndarray, second: np.ndarray, masks: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """``[4, 4]`` ``T_second_first`` from two RGB frames; with masks ``([N, H, W], [N, H, W])`` the
        instances of both are masked out first (the background Ego-PoseNet was trained on)."""
        a, b = self._tensor(first), self._tensor(second)
        if masks is not None:
            bg = background_mask(self._masks(masks[0]), self._masks(masks[1]))
            a, b = a * bg, b * bg
        return pose_vec_to_mat(self.model.ego_pose_net(a, b).float())[0].cpu().numpy()

    @torch.no_grad()
    def object_motion(
        self, first: np.ndarray, second: np.ndarray, masks: tuple[np.ndarray, np.ndarray], K: np.ndarray
    ) -> np.ndarray:
        """``[N, 4, 4]`` each instance's motion ``T_d_fw`` from frame ``first`` to ``second``.

        ``T_d_fw`` maps the instance's points, after ego-motion (first camera's points moved into the
        second camera), to where they are in the second frame: identity for a static object. Rows of
        instances that leave the forward projection are NaN.
        """
        a, b = self._tensor(first), self._tensor(second)
        ma, mb = self._masks(masks[0]), self._masks(masks[1])
        K_t = self.network_intrinsics(K, first.shape[:2])
        bg = background_mask(ma, mb)
        T_b_a = pose_vec_to_mat(self.model.ego_pose_net(a * bg, b * bg).float())
        depth = self.model.depth_net.depth(a).float()
        fw = forward_project(a, ma, depth, T_b_a, K_t, upscale=self.upscale)
        out = np.full((ma.shape[1], 4, 4), np.nan, dtype=np.float32)
        for k in range(ma.shape[1]):
            if fw.masks[0, k].any() and mb[0, k].any():
                moved, target = fw.image * fw.masks[:, k : k + 1], b * mb[:, k : k + 1]
                out[k] = pose_vec_to_mat(self.model.obj_pose_net(moved, target).float())[0].cpu().numpy()
        return out


def _checkpoint_config(path: Path, state: dict) -> TrainConfig:
    """The training configuration a checkpoint records (what model its weights are for).

    Raises:
        UserError: there is none, or not one this version reads (names the checkpoint).
    """
    if not isinstance(state.get("config"), dict):
        raise UserError(f"{path}: the checkpoint records no training configuration (not one insta-dm train wrote)")
    try:
        return dataclasses.replace(TrainConfig.from_dict(state["config"]), pretrained=None)
    except (TypeError, ValueError) as e:  # fields of another version, or values out of range
        raise UserError(f"{path}: its training configuration does not fit this insta-dm ({e})") from None


def _check_weights_fit(path: Path, cfg: TrainConfig, expected: dict, found) -> None:
    """UserError naming the checkpoint and what does not fit when its weights are not those of the
    model its configuration describes (another architecture, a missing key, a layer of another shape)."""
    if not isinstance(found, dict):
        raise UserError(f"{path}: the checkpoint's model is a {type(found).__name__}, not a state_dict")
    missing, unexpected, other = state_dict_differences(expected, found)
    shapes = [
        f"{k} is {list(getattr(found[k], 'shape', [type(found[k]).__name__]))} in the checkpoint, "
        f"{list(expected[k].shape)} in the model"
        for k in other
    ]
    problems = []
    if missing:
        problems.append(f"{len(missing)} weight(s) missing ({_first(missing)})")
    if unexpected:
        problems.append(f"{len(unexpected)} unknown weight(s) ({_first(unexpected)})")
    if shapes:
        problems.append(f"{len(shapes)} of another shape ({_first(shapes)})")
    if problems:
        raise UserError(
            f"{path}: the weights do not fit the {cfg.arch} model its configuration describes: {'; '.join(problems)}"
        )


def _first(items: list[str], n: int = 2) -> str:
    return ", ".join(items[:n]) + (", ..." if len(items) > n else "")


@dataclass(frozen=True)
class Frames:
    """One input sequence: how to read its frames, their intrinsics and (annotated input) instances.

    Attributes:
        name: the sequence's name (output sub-folder).
        stems: output stem of each frame.
        read: ``read(t) -> [H, W, 3]`` uint8 RGB.
        K: ``[3, 3]`` intrinsics of the frames; guessed (focal length = width) when unknown.
        tracks: per frame the path of its instance id map, or None (no instances).
    """

    name: str
    stems: list[str]
    read: object
    K: np.ndarray
    tracks: list[Path] | None = None


def read_input(path: str | Path, *, every: int = 1, fov: float | None = None) -> list[Frames]:
    """The sequences of ``path``: a vis-annotate dataset, a folder of frames or of sequence folders,
    or a video file (read with the vis-annotate sources, so frames and intrinsics follow their rules).

    Args:
        path: the input.
        every: keep every ``every``-th frame of a video or frame folder.
        fov: horizontal field of view in degrees of a video or frame folder without ``cam.txt``
            (else the intrinsics are guessed: focal length = width).

    Raises:
        FileNotFoundError, ValueError: ``path`` is none of these (names it).
    """
    from vis_annotate.sources import build_source

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such input")
    try:
        return _read_input(build_source, path, every, fov)
    except ValueError as e:  # vis-annotate's sources name the file and the cause
        raise UserError(str(e)) from None


def _read_input(build_source, path: Path, every: int, fov: float | None) -> list[Frames]:
    if (path / "image").is_dir():  # a vis-annotate dataset
        source = build_source("folder", path / "image")
        tracks = path / "instances"
        sequences = []
        for name in source.names():
            seq = source.sequence(name)
            maps = [tracks / name / f"{stem}.png" for stem in seq.stems] if (tracks / name).is_dir() else None
            sequences.append(Frames(name, seq.stems, _user_reads(seq.read), seq.intrinsics()[0], maps))
        return sequences
    if path.is_file():
        source, names = build_source("video", path, every=every, fov=fov), None
    else:
        frames_here = any(p.suffix.lower() in (".png", ".jpg", ".jpeg") for p in path.iterdir())
        source = build_source("folder", path.parent if frames_here else path, every=every, fov=fov)
        names = [path.name] if frames_here else None
    sequences = []
    for name in names or source.names():
        seq = source.sequence(name)
        sequences.append(Frames(name, seq.stems, _user_reads(seq.read), _camera(seq, path)))
    return sequences


def _user_reads(read):
    """``read`` whose ValueError on a bad frame (vis-annotate's sources name the file) is a :class:`UserError`."""

    def read_frame(t: int) -> np.ndarray:
        try:
            return read(t)
        except UserError:
            raise
        except ValueError as e:
            raise UserError(str(e)) from None

    return read_frame


def _camera(seq, path: Path) -> np.ndarray:
    """``[3, 3]`` intrinsics of a video's or frame folder's sequence, said when they are guessed
    (depth and motion depend on them: a user should know, as vis-annotate tells)."""
    K, guessed = seq.intrinsics()
    if guessed:
        log.warning(
            "%s: no cam.txt and no --fov: intrinsics guessed (fx = fy = %.0f px, the frame width, about 53 degrees "
            "of horizontal field of view; principal point at the centre): pass --fov DEGREES for your camera",
            path if path.is_file() else path / seq.name,
            K[0, 0],
        )
    return K


def write_ply(path: Path, depth: np.ndarray, rgb: np.ndarray, K: np.ndarray) -> None:
    """A binary little-endian PLY of every pixel with depth, back-projected with ``K`` and coloured."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W]
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    keep = depth.ravel() > 0
    xyz = (rays * depth.ravel())[:, keep].T.astype("<f4")
    vertices = np.empty(
        len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    )
    vertices["x"], vertices["y"], vertices["z"] = xyz.T
    colours = rgb.reshape(-1, 3)[keep]
    vertices["r"], vertices["g"], vertices["b"] = colours.T
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        f.write(header.encode("ascii"))
        f.write(vertices.tobytes())


def _write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not be written")


def _instances(frames: Frames, t: int, n: int) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None:
    """Track ids and masks ``[N, H, W]`` of the tracks in both frames t and t + 1 (at most ``n``)."""
    if frames.tracks is None:
        return None
    ids, first, second = matched_masks(read_track_map(frames.tracks[t]), read_track_map(frames.tracks[t + 1]), n)
    return ids, (first, second)


def predict(
    predictor: Predictor,
    sequences: list[Frames],
    output: str | Path,
    *,
    point_cloud: bool = False,
    progress: bool = True,
) -> dict[str, int]:
    """Depth of every frame, the trajectory and (annotated input) object motions of every sequence.

    Returns:
        The number of frames written per sequence.
    """
    output = Path(output)
    with output_errors(output):
        output.mkdir(parents=True, exist_ok=True)
        return _predict(predictor, sequences, output, point_cloud, progress)


def _predict(
    predictor: Predictor, sequences: list[Frames], output: Path, point_cloud: bool, progress: bool
) -> dict[str, int]:
    counts = {}
    for seq in sequences:
        n = len(seq.stems)
        poses = [np.eye(4)]
        motions: dict[int, list[dict]] = {}
        previous = None
        for t in _bar(range(n), seq.name, progress):
            rgb = seq.read(t)
            depth = predictor.depth(rgb)
            stem = seq.stems[t]
            dst = output / "depth" / seq.name / f"{stem}.npy"
            dst.parent.mkdir(parents=True, exist_ok=True)
            np.save(dst, depth.astype(np.float32))
            _write_png(output / "color" / seq.name / f"{stem}.png", with_depth_bar(colorize_disparity(depth), depth))
            if point_cloud:
                write_ply(output / "points" / seq.name / f"{stem}.ply", depth, rgb, seq.K)
            if previous is not None:
                found = _instances(seq, t - 1, 2**31 - 1)
                T_b_a = predictor.ego_motion(previous, rgb, found[1] if found else None)
                poses.append(poses[-1] @ np.linalg.inv(T_b_a))  # T_w_c(t) = T_w_c(t-1) T_{t-1,t}
                if found is not None and len(found[0]):
                    for tid, T in zip(found[0].tolist(), predictor.object_motion(previous, rgb, found[1], seq.K)):
                        motions.setdefault(tid, []).append(
                            {"from": seq.stems[t - 1], "to": stem, "T_d_fw": None if np.isnan(T).any() else T.tolist()}
                        )
            previous = rgb
        (output / "poses").mkdir(parents=True, exist_ok=True)
        write_poses(output / "poses" / f"{seq.name}.txt", np.stack(poses))
        if seq.tracks is not None:
            path = output / "objects" / f"{seq.name}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_objects_json(seq.name, motions), indent=1) + "\n")
        counts[seq.name] = n
    return counts


def _objects_json(name: str, motions: dict[int, list[dict]]) -> dict:
    return {
        "sequence": name,
        "convention": (
            "T_d_fw: 4x4, maps an object's points after ego-motion (the earlier frame's points moved into the "
            "later camera) to where they are in the later frame, in the later camera's coordinates; identity "
            "for a static object; null where the object left the forward projection"
        ),
        "tracks": [{"id": tid, "motions": rows} for tid, rows in sorted(motions.items())],
    }


def _bar(items, name: str, enabled: bool) -> Iterator:
    from vis_annotate.progress import progress

    return iter(progress(items, name, "frame", enabled=enabled))


def depth_samples(predictor: Predictor, sequences: list[Frames]) -> Iterator[tuple[str, np.ndarray]]:
    """``(<seq>/<stem>, depth)`` of every frame, for ``insta-dm evaluate depth --checkpoint``."""
    for seq in sequences:
        for t, stem in enumerate(seq.stems):
            yield f"{seq.name}/{stem}", predictor.depth(seq.read(t))

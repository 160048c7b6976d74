"""Annotating one sequence: every stage on its frames, then its files and its completion marker.

Frames are read, segmented, paired with the flows from the previous frame (computed, or read back
from an earlier run of the same frames and flow settings), checked for occlusion and linked; the
tracker's offline finish then gives the tracked sequence, whose files are written. Files an
earlier run wrote for frames that are gone are removed. ``OUT/.state/<seq>/done.json`` is written
last; it carries the sequence's stats, including seconds per stage (:class:`StageTimer`), what
produced each stage's output (``stages``: models, weights hashes, device) and the review list
(:mod:`vis_annotate.track.review`).

The stages overlap on threads (OpenCV, numpy's large operations, file I/O and torch release the
GIL): frames are read, segmented and their flows computed ahead of the tracker, ``batch_size``
frames at a time where a model runs, files are written behind it
(:mod:`vis_annotate.run.threads`), and :func:`annotate_sequences` writes one sequence's final
files while it links the next.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from vis_annotate.classes import MOTS_CLASS_NAMES
from vis_annotate.config import RunConfig
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.instances import Detections, TrackedSequence
from vis_annotate.progress import Progress
from vis_annotate.run.plan import PlannedSequence, state_dir
from vis_annotate.run.stages import describe, flow_method, segmenter
from vis_annotate.run.weights import weights_hashes
from vis_annotate.run.threads import BackgroundWriter, Lookahead, PairFlows, StageTimer
from vis_annotate.track.tracker import MaskTracker
from vis_annotate.writers.atomic import sync_to_disk, write_json
from vis_annotate.writers.instadm import read_flow, write_cam, write_flow, write_image, write_segmentation
from vis_annotate.writers.instance_map import write_instance_map
from vis_annotate.writers.mots import write_mots
from vis_annotate.writers.tracks import write_tracks
from vis_annotate.writers.ytvis import ytvis_sequence

__all__ = ["annotate_sequence", "annotate_sequences"]

log = logging.getLogger(__name__)


def _remove_stale(folder: Path, suffix: str, keep: set[str]) -> None:
    """Delete ``*suffix`` files of an earlier run that this one did not write (the loader reads
    every one); files of other kinds (ground-truth depth next to the frames, say) stay."""
    for path in folder.glob(f"*{suffix}"):
        if path.is_file() and path.name not in keep:
            log.warning("removing %s: not a frame of the sequence any more", path)
            path.unlink()


class _FlowCache:
    """The flows an earlier run wrote from the same frames with the same flow settings, while they
    read back (``OUT/.state/<seq>/flow.json`` holds the key they were made with).

    Args:
        marker: the ``flow.json`` file.
        key: the flow settings' digest and the frames' fingerprint.
        force: never reuse.
    """

    def __init__(self, marker: Path, key: dict, force: bool) -> None:
        self.marker, self.key = marker, key
        self.usable = False
        with contextlib.suppress(OSError, ValueError):  # an unreadable marker: the flows are made again
            self.usable = not force and json.loads(marker.read_text()) == key
        self.complete = self.usable  # every flow of the sequence came from the cache
        if not self.usable:
            marker.unlink(missing_ok=True)  # the flows on disk are about to change

    def read(self, f_path: Path, b_path: Path, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
        """The cached forward and backward flow of frames of ``shape`` ``(H, W)``, or None (from
        the first file that is unreadable, of another size or not finite on)."""
        if not self.usable:
            return None
        try:
            flows = read_flow(f_path), read_flow(b_path)
            for path, flow in zip((f_path, b_path), flows):
                if flow.shape[:2] != tuple(shape):
                    raise ValueError(f"{path}: {flow.shape[1]}x{flow.shape[0]}, the frames {shape[1]}x{shape[0]}")
                if not np.isfinite(flow).all():
                    raise ValueError(f"{path}: holds NaN or inf")
            return flows
        except ValueError as e:
            log.warning("%s: cached flow unreadable (%s): computing the flows again", f_path.parent.name, e)
            self.marker.unlink(missing_ok=True)
            self.usable = self.complete = False
            return None

    def close(self) -> None:
        """Record the key once the flows on disk are the ones it describes."""
        if not self.complete:
            write_json(self.marker, self.key)


def track_stats(tracked: TrackedSequence, class_map: Mapping[int, int]) -> dict[str, Any]:
    """Number of tracks (in all and per class) and their mean length in frames, as ``done.json`` has them."""
    classes = Counter(MOTS_CLASS_NAMES.get(class_map[t.category_id], str(t.category_id)) for t in tracked.tracks)
    lengths = [len(t.observed) + len(t.interpolated) for t in tracked.tracks]
    return {
        "tracks": len(tracked.tracks),
        "tracks_per_class": dict(sorted(classes.items())),
        "mean_track_length": float(np.mean(lengths)) if lengths else 0.0,
    }


class _Annotation:
    """One sequence being annotated: :meth:`link` runs the stages frame by frame (writing the
    frames, intrinsics and flows as it goes), :meth:`finish` writes what needs the whole sequence
    (the tracked masks, MOTS, YouTube-VIS part, tracks.json) and then the completion marker.

    Raises:
        ValueError: the sequence cannot be listed.
    """

    def __init__(
        self, cfg: RunConfig, planned: PlannedSequence, force: bool, stages: dict | None, progress: str = "off"
    ) -> None:
        self.cfg, self.planned, self.name = cfg, planned, planned.name
        self.progress = progress
        self.stages = stages if stages is not None else describe(cfg)
        self.out = Path(cfg.output)
        self.state = state_dir(self.out, self.name)
        self.state.mkdir(parents=True, exist_ok=True)
        (self.state / "done.json").unlink(missing_ok=True)
        self.seq = planned.get()
        self.stems = self.seq.stems
        flow_key = {"flow": cfg.flow_digest(), "frames": planned.frames_digest}
        if weights := weights_hashes(cfg, "flow"):  # RAFT's file: rewritten in place, the flows are new
            flow_key["weights"] = weights
        self.cache = _FlowCache(self.state / "flow.json", flow_key, force)
        self.tracker = MaskTracker(cfg.tracker, cfg.class_map)
        self.timed = StageTimer()
        self.shape: tuple[int, ...] | None = None  # the first frame's, which every frame must have
        self.guessed = False
        self.occluded: list[float] = []
        self.detections: Counter[str] = Counter()
        self.writes = BackgroundWriter(self.timed)

    def _read(self, t: int) -> np.ndarray:
        rgb = self.timed("read", self.seq.read, t)
        if self.shape is None:
            self.shape = rgb.shape
        if rgb.shape != self.shape:
            raise ValueError(
                f"{self.seq.describe(t)}: frame size {rgb.shape[:2]} differs from the sequence's {self.shape[:2]}"
            )
        return rgb

    def _segment(self, ts: list[int], rgbs: list[np.ndarray]) -> list[Detections]:
        return self.timed("segment", segmenter(self.cfg).batch, self.seq, ts, rgbs)

    def _pairs(self, ts: list[int], firsts: list[np.ndarray], seconds: list[np.ndarray]) -> list[PairFlows]:
        """The flows of the pairs (t - 1, t) for each t of ``ts``: read back from the cache, the rest
        computed in one batch."""
        read = self.cache.read
        cached = [self.timed("flow", read, *self._flow_paths(t - 1), first.shape[:2]) for t, first in zip(ts, firsts)]
        todo = [i for i, flows in enumerate(cached) if flows is None]
        computed = {}
        if todo:
            pairs = flow_method(self.cfg).pairs
            computed = dict(zip(todo, self.timed("flow", pairs, [firsts[i] for i in todo], [seconds[i] for i in todo])))
        return [
            PairFlows(*computed[i], computed=True) if i in computed else PairFlows(*flows, computed=False)
            for i, flows in enumerate(cached)
        ]

    def _flow_paths(self, t: int) -> tuple[Path, Path]:
        """The ``.flo`` files of the pair (t, t+1)."""
        return (
            self.out / "flow_f" / self.name / f"{self.stems[t]}.flo",
            self.out / "flow_b" / self.name / f"{self.stems[t]}.flo",
        )

    def link(self) -> None:
        """Every frame through segment, flow, occlusion and the online tracker."""
        cfg, timed, writes, stems = self.cfg, self.timed, self.writes, self.stems
        image_dir = self.out / "image" / self.name
        # DIS and imported detections take a frame at a time: a batch would only keep the tracker waiting.
        batch = cfg.batch_size if cfg.runs_models else 1
        ahead = Lookahead(len(stems), batch, self._read, self._segment, self._pairs)
        shown = self._progress("segment, flow, track")
        try:
            for t, (rgb, dets, flows) in enumerate(ahead):
                if t == 0:  # the intrinsics need the frames' size: known once the first is read, not decoded again
                    K, self.guessed = self.seq.intrinsics()
                    if self.guessed:
                        log.warning(
                            "%s: no intrinsics given (cam.txt, --fx or --fov): guessed, focal length = image width",
                            self.name,
                        )
                    writes.submit(write_cam, image_dir / "cam.txt", K)
                writes.submit(write_image, image_dir / f"{stems[t]}.jpg", rgb, cfg.jpeg_quality)
                self.detections.update(str(int(c)) for c in dets.category_ids)
                if flows is None:
                    timed("track", self.tracker.update, dets, None, None, None, rgb)
                else:
                    if flows.computed:
                        for path, flow in zip(self._flow_paths(t - 1), (flows.forward, flows.backward)):
                            writes.submit(write_flow, path, flow)
                    valid = timed("occlusion", non_occluded, flows.backward, flows.forward, cfg.occlusion)
                    self.occluded.append(1.0 - float(valid.mean()))
                    timed("track", self.tracker.update, dets, flows.forward, flows.backward, valid, rgb)
                shown.set_postfix_str(_stage_times(timed.seconds, t + 1))
                shown.update()
        except BaseException:
            with contextlib.suppress(Exception):  # the first error is the one to report
                writes.close()
            raise
        finally:
            shown.close()
            ahead.close()

    def _progress(self, stage: str) -> Progress:
        """The frames of this sequence through ``stage``, shown as ``<seq> [stage]``."""
        return Progress(
            len(self.stems), f"{self.name} [{stage}]", "frame", mode=self.progress, leave=False, start_line=True
        )

    def finish(self) -> dict:
        """The tracker's offline finish, the files made from it, and ``done.json`` last; returns
        the sequence's stats (what ``done.json`` holds)."""
        cfg, out, name, stems, timed = self.cfg, self.out, self.name, self.stems, self.timed
        try:
            tracked = timed("track", self.tracker.finish)
            with self._progress("write masks") as shown:
                for stem, frame in zip(stems, tracked):
                    self.writes.submit(write_segmentation, out / "segmentation" / name / f"{stem}.npy", frame)
                    self.writes.submit(
                        write_instance_map, out / "instances" / name / f"{stem}.png", frame, cfg.class_map
                    )
                    shown.update()
            self.writes.submit(write_mots, out / "mots" / f"{name}.txt", tracked, cfg.class_map)
            self.writes.submit(write_tracks, self.state / "tracks.json", tracked, cfg.class_map)
        finally:
            self.writes.close()
        _remove_stale(out / "image" / name, ".jpg", {f"{s}.jpg" for s in stems})
        _remove_stale(out / "segmentation" / name, ".npy", {f"{s}.npy" for s in stems})
        _remove_stale(out / "instances" / name, ".png", {f"{s}.png" for s in stems})
        for folder in (out / "flow_f" / name, out / "flow_b" / name):
            _remove_stale(folder, ".flo", {f"{s}.flo" for s in stems[:-1]})
        self.cache.close()
        h, w = self.shape[:2]
        write_json(self.state / "ytvis.json", timed("write", ytvis_sequence, name, stems, h, w, tracked))
        timed("sync", sync_to_disk, self.state)  # the files on the disk before the marker that vouches for them
        stats = {
            "config": cfg.sequence_digest(),
            "inputs": self.planned.inputs_digest,
            "frames": len(stems),
            "height": h,
            "width": w,
            "intrinsics_guessed": self.guessed,
            "detections_per_coco_category": dict(sorted(self.detections.items())),
            **track_stats(tracked, cfg.class_map),
            "occluded_fraction": float(np.mean(self.occluded)) if self.occluded else 0.0,
            "flow_cached": self.cache.complete,
            "stages": self.stages,
            "seconds": {k: round(v, 3) for k, v in sorted(timed.seconds.items())},
            "review": self.tracker.review(),
        }
        write_json(self.state / "done.json", stats)  # last: marks the sequence complete
        return stats


def annotate_sequence(
    cfg: RunConfig,
    planned: PlannedSequence,
    *,
    force: bool = False,
    stages: dict | None = None,
    progress: str = "off",
) -> dict:
    """Run every stage on one sequence and write its files; returns its stats (also in done.json).

    Flows are read back from an earlier run of the same frames and flow settings unless ``force``.
    ``stages`` is what produces each stage's output (:func:`vis_annotate.run.stages.describe`, made
    here when None), recorded in done.json. ``progress`` shows the frames done per stage:
    ``"off"``, ``"lines"`` (plain lines, for worker processes and logs) or ``"auto"`` (a bar on a
    terminal, lines otherwise: :mod:`vis_annotate.progress`).

    Raises:
        ValueError: the sequence cannot be listed, a frame cannot be read, or frames differ in size.
    """
    annotation = _Annotation(cfg, planned, force, stages, progress)
    annotation.link()
    return annotation.finish()


def annotate_sequences(
    cfg: RunConfig,
    sequences: Iterable[PlannedSequence],
    *,
    force: bool = False,
    stages: dict | None = None,
    progress: str = "off",
    finished: Callable[[PlannedSequence], None] | None = None,
) -> Iterator[tuple[PlannedSequence, dict | Exception]]:
    """:func:`annotate_sequence` on each sequence in turn, the finish of one (its tracked masks
    written on a thread) overlapping the linking of the next. ``finished`` is called on that
    thread with each sequence whose ``done.json`` is written, before the next one is yielded.

    Yields:
        Each sequence, in order, with its stats or the exception that failed it (a
        ``BaseException`` such as ``KeyboardInterrupt`` is raised, once the sequence being
        finished is complete).
    """
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vis-annotate-finish") as finisher:
        previous: tuple[PlannedSequence, Future | Exception] | None = None
        for planned in sequences:
            try:
                annotation = _Annotation(cfg, planned, force, stages, progress)
                annotation.link()
                current: tuple[PlannedSequence, Future | Exception] = (
                    planned,
                    finisher.submit(_finish, annotation, planned, finished),
                )
            except Exception as e:
                current = (planned, e)
            if previous is not None:
                yield previous[0], _outcome(previous[1])
            previous = current
        if previous is not None:
            yield previous[0], _outcome(previous[1])


def _finish(annotation: _Annotation, planned: PlannedSequence, finished: Callable | None) -> dict:
    stats = annotation.finish()
    if finished is not None:
        finished(planned)
    return stats


def _stage_times(seconds: Counter[str], frames: int) -> str:
    """The two slowest stages so far, seconds per frame: ``"segment 24.5 s/frame, flow 0.31 s/frame"``."""
    slowest = sorted(seconds.items(), key=lambda kv: -kv[1])[:2]
    return ", ".join(f"{stage} {total / frames:.3g} s/frame" for stage, total in slowest)


def _outcome(result: Future | Exception) -> dict | Exception:
    if isinstance(result, Exception):
        return result
    try:
        return result.result()
    except Exception as e:
        return e

"""Where the tracker loses against the relabelling oracle, counted against the ground truth.

The oracle of `bench/sweep_tracker.py` writes every detection with its true id and fills no missed
frame. The tracker passes it on AssA / IDF1 only by making fewer id changes than the detections
force and by writing right masks where the detector missed the object. For each ground-truth
object and frame this script asks, on the sweep's cached sets (`bench/tracker_variants.py`
loads them): was the object detected, does a tracked mask cover it (IoU >= 0.5), was that mask an
observation or a filled one, and if the object was missed and not covered, why not:

- ``head`` / ``tail``: before the object's first detection or after its last (nothing to fill from);
- ``gap, ids differ``: between two detections of the object whose tracks are not one track (the
  track was not re-linked over the gap, split by its run length);
- ``gap, same id``: the same track on both sides, and in the frame either no mask of it (its fill
  was not written: mostly hidden, ``fill_min_visible``, or lost to another mask where they
  overlap), a filled mask that misses (IoU < 0.5), or an observed one that does (the track took a
  detection there that covers the object at IoU < 0.5: a view cut by a neighbour or eroded, which
  the oracle writes as well);
- ``gap, a side untracked``: a side's detection is in no written track.

It also counts the id changes along each object's covered frames by the frames between them (as
docs/BENCHMARKS.md counts them), and the filled masks that cover no object (false positives).

    python bench/track_losses.py --work W --presets driving-dense --seeds 1 2
    python bench/track_losses.py --work W --seeds 1 2 --config '{"max_lost": 15}'
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools
import json
from pathlib import Path

from tracker_variants import load_set, track  # bench/ is on the path when run as a script
from vis_annotate.masks import BoxedMask, iou_matrix
from vis_annotate.track.config import TrackerConfig
from vis_annotate.writers.mots import read_mots

MATCH = 0.5  # IoU at which a mask is its object (TrackEval's middle alpha)


def _gt_frames(path: Path, frames: int) -> list[dict[int, BoxedMask]]:
    """Per frame, ground-truth object id -> mask (ignore regions left out)."""
    out: list[dict[int, BoxedMask]] = [{} for _ in range(frames)]
    for obj in read_mots(path):
        if obj.class_id in (1, 2):
            out[obj.frame][obj.object_id] = BoxedMask.of(obj.mask())
    return out


def _assign(gt: dict[int, BoxedMask], masks: list[BoxedMask]) -> dict[int, int]:
    """Ground-truth id -> index of the mask that covers it at IoU >= MATCH (one-to-one: above 0.5 it is)."""
    if not gt or not masks:
        return {}
    ids = list(gt)
    iou = iou_matrix([gt[k] for k in ids], masks)
    return {ids[i]: int(j) for i, j in enumerate(iou.argmax(axis=1)) if iou[i, j] >= MATCH}


def _run_bin(n: int) -> str:
    return "1" if n == 1 else "2-3" if n <= 3 else "4-10" if n <= 10 else "11+"


def count(sequences: list, data: Path, config: TrackerConfig, class_map: dict[int, int]) -> collections.Counter:
    """The counts (module docstring) over a set's sequences."""
    c: collections.Counter = collections.Counter()
    for name, frames in sequences:
        tracked = track(config, class_map, frames)
        gt = _gt_frames(data / "gt" / f"{name}.txt", len(frames))
        filled = {(info.track_id, t) for info in tracked.tracks for t in info.interpolated}
        det_of, out_of = [], []  # per frame: gt id -> (index) of the detection / the tracked mask covering it
        out_ids = []  # per frame: the ids of its tracked masks
        for t, ((dets, _, _), inst) in enumerate(zip(frames, tracked)):
            det_of.append(_assign(gt[t], [BoxedMask.of(m) for m in dets.masks]))
            boxed = list(inst.boxed())
            covered = _assign(gt[t], boxed)
            out_of.append({k: int(inst.track_ids[j]) for k, j in covered.items()})
            out_ids.append(inst.track_ids)
            hit = set(covered.values())
            for j, tid in enumerate(inst.track_ids):
                if j not in hit:
                    c["false masks, filled" if (int(tid), t) in filled else "false masks, observed"] += 1
        objects = sorted({k for frame in gt for k in frame})
        for k in objects:
            present = [t for t in range(len(frames)) if k in gt[t]]
            detected = [t for t in present if k in det_of[t]]
            c["gt frames"] += len(present)
            c["detected"] += len(detected)
            for t in present:
                tid = out_of[t].get(k)
                if tid is not None:
                    c["covered, filled" if (tid, t) in filled else "covered, observed"] += 1
                    if t not in detected:
                        c["missed, covered (gain)"] += 1
                    continue
                if t in detected:
                    c["detected, not covered"] += 1
                    continue
                area = gt[t][k].area
                c["missed, not covered"] += 1
                c[f"  ... area < 25 px: {area < 25}"] += 1
                before = [s for s in detected if s < t]
                after = [s for s in detected if s > t]
                if not before:
                    c["  head"] += 1
                elif not after:
                    c["  tail"] += 1
                else:
                    a, b = out_of[before[-1]].get(k), out_of[after[0]].get(k)
                    run = after[0] - before[-1] - 1
                    if a is None or b is None:
                        c["  gap, a side untracked"] += 1
                    elif a == b:
                        written = a in out_ids[t]
                        kind = "not written" if not written else "filled" if (a, t) in filled else "observed"
                        c[f"  gap, same id, {kind}"] += 1
                    else:
                        c[f"  gap, ids differ, run {_run_bin(run)}"] += 1
            # id changes along the covered frames
            seq = [(t, out_of[t][k]) for t in present if k in out_of[t]]
            for (t0, a), (t1, b) in zip(seq, seq[1:]):
                if a != b:
                    gap = t1 - t0 - 1
                    c[f"id changes, {'0' if gap == 0 else '1-10' if gap <= 10 else '11+'} frames between"] += 1
    return c


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="the sweep's --work folder")
    p.add_argument("--presets", nargs="+", default=["driving", "driving-dense"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--config", default="{}", help="JSON: TrackerConfig fields over the preset's")
    args = p.parse_args()
    overrides = json.loads(args.config)
    for preset, seed in itertools.product(args.presets, args.seeds):
        cfg, data, sequences = load_set(args.work, preset, seed)
        counts = count(sequences, data, dataclasses.replace(cfg.tracker, **overrides), cfg.class_map)
        print(f"## {preset} seed {seed}")
        for key in sorted(counts, key=str.strip):
            print(f"{key:45s} {counts[key]:6d}")
        print(flush=True)


if __name__ == "__main__":
    main()

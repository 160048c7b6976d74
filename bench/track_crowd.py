"""Seconds per frame of the online tracker with hundreds of detections a frame (issue 9.3).

A crowd of ``--objects`` small rectangles (cars and pedestrians, 8-24 px, on a jittered grid so
neighbours nearly touch) drifts at 0.5-3 px a frame over an 832x256 frame for ``--frames``
frames, with exact flows. Each frame's ``MaskTracker.update`` is timed, in wall and in CPU seconds
(the CPU time of this process varies less on a shared machine); the medians and the whole run's
digest (every frame's ids and masks) are printed, so that two versions can be compared on speed
and shown to give the same tracks:

    python bench/track_crowd.py --objects 300 --frames 8
    PYTHONPATH=/tmp/base python bench/track_crowd.py --objects 300 --frames 8   # another checkout
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import time

import numpy as np

from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.instances import Detections
from vis_annotate.track import MaskTracker

H, W = 256, 832
PERSON, CAR = 1, 3


def crowd(objects: int, frames: int, seed: int) -> tuple[list[Detections], list[tuple[np.ndarray, np.ndarray]]]:
    """Per frame the detections, per frame pair the (forward, backward) flows."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(objects * W / H)))
    rows = int(np.ceil(objects / cols))
    cell_w, cell_h = W / cols, H / rows
    k = np.arange(objects)
    x0 = (k % cols) * cell_w + rng.uniform(0, 0.3 * cell_w, objects)
    y0 = (k // cols) * cell_h + rng.uniform(0, 0.3 * cell_h, objects)
    person = rng.random(objects) < 0.4
    w = np.where(person, rng.integers(4, 8, objects), rng.integers(10, 24, objects)).clip(max=int(cell_w))
    h = np.where(person, rng.integers(12, 24, objects), rng.integers(8, 16, objects)).clip(max=int(cell_h))
    v = rng.uniform(0.5, 3.0, (objects, 2)) * rng.choice([-1, 1], (objects, 2)) * [1.0, 0.3]
    categories = np.where(person, PERSON, CAR)

    def frame(t: int) -> tuple[Detections, np.ndarray]:
        masks = np.zeros((objects, H, W), bool)
        motion = np.zeros((H, W, 2), np.float32)
        for i in range(objects):
            x, y = int(round(x0[i] + v[i, 0] * t)), int(round(y0[i] + v[i, 1] * t))
            masks[i, max(y, 0) : max(y + h[i], 0), max(x, 0) : max(x + w[i], 0)] = True
            motion[masks[i]] = v[i]
        return Detections(masks, categories, np.full(objects, 0.9, np.float32)), motion

    made = [frame(t) for t in range(frames)]
    flows = [(made[t][1], -made[t + 1][1]) for t in range(frames - 1)]
    return [d for d, _ in made], flows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", type=int, default=300)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    detections, flows = crowd(args.objects, args.frames, args.seed)
    tracker = MaskTracker()
    wall, cpu = [], []
    for t, dets in enumerate(detections):
        inputs = (dets,) if t == 0 else (dets, *flows[t - 1], non_occluded(flows[t - 1][1], flows[t - 1][0]))
        t0, c0 = time.perf_counter(), time.process_time()
        tracker.update(*inputs)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    tracked = tracker.finish()
    digest = hashlib.sha256()
    for frame in tracked:
        digest.update(frame.track_ids.tobytes() + frame.category_ids.tobytes() + np.packbits(frame.masks).tobytes())
    print(
        f"{args.objects} detections a frame, {args.frames} frames at {W}x{H}: "
        f"{statistics.median(wall[1:]):.3f} s a frame, {statistics.median(cpu[1:]):.3f} s of CPU "
        "(medians of frames 1..), "
        f"{len(tracked.tracks)} tracks, digest {digest.hexdigest()[:16]}"
    )


if __name__ == "__main__":
    main()

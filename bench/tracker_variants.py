"""Tracker settings on the sweep's cached sets, the tracker alone: AssA / IDF1 / HOTA and its CPU time.

`bench/sweep_tracker.py` runs the whole pipeline for each variant; once it has made a set and its
flows (under --work), this script feeds the tracker exactly what the pipeline's track stage gets
(the imported detections, the cached DIS flows, the instadm occlusion mask, the frames) for each
variant, writes the KITTI-MOTS files and scores them with TrackEval: the same numbers as the
sweep's for the same settings, in a fraction of the time. A variant is a JSON object of
TrackerConfig fields; the last column is the tracker's CPU seconds (``time.process_time`` of
``MaskTracker`` over every sequence of the variant).

    python bench/sweep_tracker.py --work W --presets driving driving-dense --frames 60 --seeds 1 2 --variants defaults
    python bench/tracker_variants.py --work W --seeds 1 2 \
        --variants '{"defaults": {}, "no colours": {"colour_weight": 0}}'
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

from vis_annotate.config import RunConfig, resolve_config
from vis_annotate.evaluate import evaluate_mots
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.instances import TrackedSequence
from vis_annotate.run.plan import build_plan
from vis_annotate.run.stages import segmenter
from vis_annotate.track.config import TrackerConfig
from vis_annotate.track.tracker import MaskTracker
from vis_annotate.writers.instadm import read_flow
from vis_annotate.writers.mots import write_mots


def load_set(work: Path, preset: str, seed: int) -> tuple[RunConfig, Path, list[tuple[str, list]]]:
    """The run config, the set's folder and per sequence ``(name, frames)``, each frame
    ``(detections, (flow, flow_back, valid) or None, rgb)``, from the sweep's folders under ``work``."""
    data, run = work / f"{preset}-{seed}", work / f"{preset}-{seed}-out" / "run"
    if not (run / "flow_f").is_dir():
        raise SystemExit(
            f"{run}: no flows of the {preset} set of seed {seed}: run bench/sweep_tracker.py --work {work} "
            f"--presets {preset} --seeds {seed} --variants defaults first (the oracle variants compute none)"
        )
    cfg = resolve_config("synthetic", data / "input", run, detections=str(data / "detections.json"))
    segment = segmenter(cfg)
    sequences = []
    for planned in build_plan(cfg, force=True).todo:
        seq, frames = planned.get(), []
        for t, stem in enumerate(seq.stems):
            rgb = seq.read(t)
            flows = None
            if t > 0:
                prev = seq.stems[t - 1]
                f = read_flow(run / "flow_f" / planned.name / f"{prev}.flo")
                b = read_flow(run / "flow_b" / planned.name / f"{prev}.flo")
                flows = (f, b, non_occluded(b, f, cfg.occlusion))
            frames.append((segment(seq, t, rgb), flows, rgb))
        sequences.append((planned.name, frames))
    return cfg, data, sequences


def track(config: TrackerConfig, class_map: dict[int, int], frames: list) -> TrackedSequence:
    """One sequence through :class:`MaskTracker` as the pipeline runs it."""
    tracker = MaskTracker(config, class_map)
    for dets, flows, rgb in frames:
        tracker.update(dets, *(flows or (None, None, None)), rgb)
    return tracker.finish()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="the sweep's --work folder")
    p.add_argument("--presets", nargs="+", default=["driving", "driving-dense"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--variants", required=True, help='JSON: {"name": {TrackerConfig field: value}}')
    args = p.parse_args()
    variants = json.loads(args.variants)

    sets = {key: load_set(args.work, *key) for key in itertools.product(args.presets, args.seeds)}
    header = ["variant"] + [f"{p} {k}" for p in args.presets for k in ("AssA", "IDF1", "HOTA")] + ["tracker CPU s"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header), flush=True)
    for name, overrides in variants.items():
        row, cpu, per_seed = [], 0.0, {}
        for preset in args.presets:
            scores = []
            for seed in args.seeds:
                cfg, data, sequences = sets[(preset, seed)]
                config = dataclasses.replace(cfg.tracker, **overrides)
                out = args.work / f"{preset}-{seed}-variant"
                out.mkdir(exist_ok=True)
                for seq_name, frames in sequences:
                    c0 = time.process_time()
                    tracked = track(config, cfg.class_map, frames)
                    cpu += time.process_time() - c0
                    write_mots(out / f"{seq_name}.txt", tracked, cfg.class_map)
                lengths = {seq_name: len(frames) for seq_name, frames in sequences}
                avg = evaluate_mots(data / "gt", out, lengths=lengths)["average"]
                scores.append(avg)
                per_seed[f"{preset} {seed}"] = f"{avg['AssA']:.3f} / {avg['IDF1']:.3f}"
            row += [sum(s[key] for s in scores) / len(scores) for key in ("AssA", "IDF1", "HOTA")]
        cells = [name] + [f"{v:.3f}" for v in row] + [f"{cpu:.1f}"]
        print("| " + " | ".join(cells) + " |", flush=True)
        print(f"# {name}: AssA / IDF1 per seed {per_seed}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()

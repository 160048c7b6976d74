"""Tracker settings on synthetic sets: AssA / IDF1 / HOTA per preset for a grid of options.

Generates (once, cached under --work) synthetic sets of several presets and seeds, annotates them
with `vis-annotate run` defaults plus each variant, and scores the MOTS output with TrackEval.
This is how the defaults in pipelines/*.toml were chosen (docs/BENCHMARKS.md). The presets are
the 2D videos (``noisy``, ``fast``, ...) and the 3D driving scenes with perspective (``driving``,
``driving-dense``: cars that grow and shrink many times over within their tracks).

The variant ``oracle`` is not a tracker: it labels the detections the tracker is given (the
preset's ``min_score`` and classes) with the ground-truth track behind each (``detection_tracks``
of the renderer), drops the false ones, keeps the best-scored detection of a track in a frame and
writes them as they are: a perfect linker that fills no missed frame. ``oracle-filled`` is an
upper bound for a tracker that links detections and fills the frames between them: the oracle,
and each ground-truth track's visible mask written in every frame between its first and last
detected frame where the oracle has none (and ``--oracle-extend`` frames past each end, as the
tracker's ``extend_frames``), below the detections where they overlap. Each variant's sets run into
one output folder, so their flows are computed once (the pipeline reuses them when only tracker
settings change; it reuses the tracks too when the settings are those of the last run, so after a
change to the tracker's code run another variant first).

    python bench/sweep_tracker.py --work /tmp/sweep --seeds 1 2 --presets noisy fast
    python bench/sweep_tracker.py --presets driving driving-dense --frames 60 --variants defaults oracle
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from vis_annotate.config import RunConfig, resolve_config
from vis_annotate.evaluate import evaluate_mots
from vis_annotate.instances import TrackedSequence
from vis_annotate.masks import BoxedMask, remove_overlaps
from vis_annotate.run.runner import run
from vis_annotate.synth import DRIVING_PRESETS, generate, render_drive, render_sequence
from vis_annotate.writers.mots import write_mots

ORACLE = "oracle"
ORACLE_FILLED = "oracle-filled"
VARIANTS: dict[str, dict] = {
    "defaults": {},
    ORACLE: {},
    ORACLE_FILLED: {},
    "paper (flow warp only, no lost tracks)": {
        "motion": False,
        "max_lost": 0,
        "min_hits": 1,
        "tau_leftover": 0.5,
        "merge_iou": 1.0,
    },
    "no motion cues": {"motion": False},
    "max_lost 0": {"max_lost": 0},
    "align 0": {"align_radius": 0},
    "max_lost 5": {"max_lost": 5},
    "max_lost 15": {"max_lost": 15},
    "min_hits 1": {"min_hits": 1},
    "min_hits 3": {"min_hits": 3},
    "tau 0.3": {"tau": 0.3},
    "dis fast": {"dis_preset": "fast"},
    "occlusion unflow": {"occlusion": "unflow"},
    "boundary 0": {"boundary_px": 0},
    "boundary all sizes": {"boundary_max_side": 1_000_000},
    "leftover off": {"tau_leftover": 0.5},
    "leftover 0.3": {"tau_leftover": 0.3},
    "leftover 0.4": {"tau_leftover": 0.4},
    "leftover 0.1": {"tau_leftover": 0.1},
    "merge off": {"merge_iou": 1.0},
    "colours off": {"colour_weight": 0.0},
}


def synthetic_set(work: Path, preset: str, seed: int, sequences: int, frames: int) -> Path:
    """The set's folder under ``work``, generated unless it holds exactly this set."""
    data = work / f"{preset}-{seed}"
    marker = data / "synth.json"
    if marker.is_file():
        info = json.loads(marker.read_text())
        if (info["preset"], info["seed"], info["sequences"], info["frames"]) == (preset, seed, sequences, frames):
            return data
    generate(data, preset=preset, sequences=sequences, frames=frames, seed=seed, overwrite=True)
    return data


def write_oracle(data: Path, cfg: RunConfig, out: Path, *, fill: bool = False, extend: int = 0) -> None:
    """The oracle's KITTI-MOTS files in ``out`` for the set in ``data`` (see the module docstring);
    ``fill``: ``oracle-filled``'s, each track's missed frames between its detections (and
    ``extend`` frames past them) given its true mask."""
    info = json.loads((data / "synth.json").read_text())
    render = render_drive if info["preset"] in DRIVING_PRESETS else render_sequence
    out.mkdir(parents=True, exist_ok=True)
    for index, name in enumerate(info["names"]):
        seq = render(
            info["preset"], frames=info["frames"], height=info["height"], width=info["width"], seed=info["seed"],
            index=index,
        )  # fmt: skip
        frames = [_oracle_frame(dets, tracks, cfg) for dets, tracks in zip(seq.detections, seq.detection_tracks)]
        if fill:
            frames = _filled(frames, seq.gt, extend)
        write_mots(out / f"{name}.txt", TrackedSequence(frames, info["height"], info["width"]), cfg.class_map)


def _oracle_frame(dets, tracks: np.ndarray, cfg: RunConfig) -> list[tuple[BoxedMask, int, int, float]]:
    """One frame of the oracle: the best-scored kept detection of each true track, made disjoint,
    as ``(mask, track, category, score)``."""
    keep = (tracks > 0) & (dets.scores >= cfg.min_score) & np.isin(dets.category_ids, list(cfg.class_map))
    best: dict[int, int] = {}
    for j in np.flatnonzero(keep)[np.argsort(-dets.scores[keep], kind="stable")]:
        best.setdefault(int(tracks[j]), int(j))
    chosen = sorted(best.values())
    masks = remove_overlaps([BoxedMask.of(dets.masks[j]) for j in chosen], dets.scores[chosen])
    return [
        (m, int(tracks[j]), int(dets.category_ids[j]), float(dets.scores[j]))
        for m, j in zip(masks, chosen)
        if m.box is not None
    ]


def _filled(frames: list[list[tuple]], gt: list, extend: int) -> list[list[tuple]]:
    """``frames`` (the oracle's) with each track's true visible mask added in the frames from
    ``extend`` before its first detected frame to ``extend`` after its last where it has no
    mask, at score 0: below every detection where they overlap."""
    seen: dict[int, list[int]] = {}
    category: dict[int, int] = {}
    for t, frame in enumerate(frames):
        for _, track, cat, _ in frame:
            seen.setdefault(track, []).append(t)
            category[track] = cat
    out = []
    for t, (frame, truth) in enumerate(zip(frames, gt)):
        present = {track for _, track, _, _ in frame}
        truth_masks = truth.boxed()
        added = [
            (truth_masks[i], track, category[track], 0.0)
            for i, track in enumerate(truth.track_ids.tolist())
            if track in seen and track not in present and min(seen[track]) - extend <= t <= max(seen[track]) + extend
        ]
        entries = frame + added
        masks = remove_overlaps([m for m, *_ in entries], np.array([s for *_, s in entries]))
        out.append([(m, *rest) for m, (_, *rest) in zip(masks, entries) if m.box is not None])
    return out


def score(data: Path, variant: str, out: Path, jobs: int, extend: int = 0) -> tuple[dict, float]:
    """TrackEval's class average of one variant on one set, and the seconds its run took."""
    cfg = resolve_config(
        "synthetic", data / "input", out, detections=str(data / "detections.json"), **VARIANTS[variant]
    )
    t0 = time.perf_counter()
    if variant in (ORACLE, ORACLE_FILLED):
        folder = out.parent / variant
        write_oracle(data, cfg, folder, fill=variant == ORACLE_FILLED, extend=extend)
        return evaluate_mots(data / "gt", folder)["average"], time.perf_counter() - t0
    run(cfg, jobs=jobs, progress=False)
    return evaluate_mots(data / "gt", out / "mots")["average"], time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("/tmp/vis-sweep"))
    p.add_argument("--presets", nargs="+", default=["noisy", "fast"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="VARIANT")
    p.add_argument("--sequences", type=int, default=3)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--oracle-extend", type=int, default=0, help="oracle-filled: frames filled past each end")
    args = p.parse_args()

    rows = []
    for variant in args.variants:
        scores: dict[str, list[dict]] = {}
        for preset, seed in itertools.product(args.presets, args.seeds):
            data = synthetic_set(args.work, preset, seed, args.sequences, args.frames)
            out = args.work / f"{preset}-{seed}-out" / "run"
            avg, seconds = score(data, variant, out, args.jobs, args.oracle_extend)
            scores.setdefault(preset, []).append(avg)
            print(f"# {variant} {preset} seed {seed}: AssA {avg['AssA']:.3f} IDF1 {avg['IDF1']:.3f} ({seconds:.0f} s)")
        row = [variant]
        for preset in args.presets:
            runs = scores[preset]
            for key in ("AssA", "IDF1", "HOTA"):
                row.append(sum(r[key] for r in runs) / len(runs))
        rows.append(row)
        print(json.dumps(row), flush=True)

    header = ["variant"] + [f"{p} {k}" for p in args.presets for k in ("AssA", "IDF1", "HOTA")]
    print()
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join([row[0]] + [f"{v:.3f}" for v in row[1:]]) + " |")


if __name__ == "__main__":
    main()

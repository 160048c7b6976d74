"""Tracker settings on synthetic sets: AssA / IDF1 / HOTA per preset for a grid of options.

Generates (once, cached under --work) synthetic sets of several presets and seeds, annotates them
with `vis-annotate run` defaults plus each variant, and scores the MOTS output with TrackEval.
This is how the defaults in pipelines/*.toml were chosen (docs/BENCHMARKS.md).

    python bench/sweep_tracker.py --work /tmp/sweep --seeds 1 2 --presets noisy fast
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from vis_annotate.config import resolve_config
from vis_annotate.evaluate import evaluate_mots
from vis_annotate.runner import run
from vis_annotate.synth import generate

VARIANTS: dict[str, dict] = {
    "defaults": {},
    "paper (flow warp only, no lost tracks)": {"motion": False, "max_lost": 0, "min_hits": 1},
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
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("/tmp/vis-sweep"))
    p.add_argument("--presets", nargs="+", default=["noisy", "fast"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS))
    p.add_argument("--sequences", type=int, default=3)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args()

    rows = []
    for variant in args.variants:
        scores = {}
        for preset, seed in itertools.product(args.presets, args.seeds):
            data = args.work / f"{preset}-{seed}"
            if not (data / "synth.json").is_file():
                generate(data, preset=preset, sequences=args.sequences, frames=args.frames, seed=seed)
            out = args.work / f"{preset}-{seed}-out" / variant.replace(" ", "_")
            cfg = resolve_config(
                "synthetic", data / "input", out, detections=str(data / "detections.json"), **VARIANTS[variant]
            )
            run(cfg, jobs=args.jobs, progress=False)
            avg = evaluate_mots(data / "gt", out / "mots")["average"]
            scores.setdefault(preset, []).append(avg)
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

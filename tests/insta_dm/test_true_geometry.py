"""The objective on a rendered 3D street scene: its true depth and ego-motion must cost less than the
same depth with a smaller translation (the small-parallax family untrained networks fall into),
at full resolution and on the image pyramid (bench/true_geometry.py, docs/BENCHMARKS.md)."""

from __future__ import annotations

import sys

from conftest import REPO

sys.path.insert(0, str(REPO / "bench"))
import true_geometry  # noqa: E402

SYNTH = {"preset": "driving", "sequences": 1, "frames": 8, "height": 64, "width": 192, "seed": 21}


def test_the_true_geometry_costs_least(synth):
    held_out = true_geometry.snippets(synth, every=2)
    assert len(held_out) == 3
    table = true_geometry.true_geometry_losses(held_out, scales=[1.0, 0.5, 0.1], factors=[1, 2])
    for factor in (1, 2):
        truth, half, tenth = (table[factor, s][0] for s in (1.0, 0.5, 0.1))
        assert truth < 0.75 * half < 0.75 * tenth, (factor, truth, half, tenth)
        assert table[factor, 1.0][1] > 0.3  # most pixels counted at the truth

"""Each stage's code version is in the sequence digest: a sequence made by older code of a stage
is annotated again on resume, and the flows are computed again only when the flow code changed."""

from __future__ import annotations

import pytest
from synth_runs import synth_config

import vis_annotate.flow.methods
import vis_annotate.track.tracker
from vis_annotate.config import code_versions
from vis_annotate.run import runner
from vis_annotate.run.plan import build_plan
from vis_annotate.synth import generate


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    synth = tmp_path_factory.mktemp("synth")
    generate(synth, preset="clean", sequences=1, frames=4, height=64, width=192, seed=3)
    out = tmp_path_factory.mktemp("out")
    cfg = synth_config(synth, out)
    assert runner.run(cfg, progress=False).failed == []
    return cfg


def test_every_stage_has_a_version():
    assert set(code_versions()) == {"source", "segment", "flow", "occlusion", "track", "write"}
    assert all(isinstance(v, int) for v in code_versions().values())


def test_a_finished_sequence_is_redone_after_its_stage_code_changed(done, monkeypatch):
    assert [p.name for p in build_plan(done).todo] == []
    digest, flows = done.sequence_digest(), done.flow_digest()
    monkeypatch.setattr(vis_annotate.track.tracker, "CODE_VERSION", vis_annotate.track.tracker.CODE_VERSION + 1)
    assert done.sequence_digest() != digest and done.flow_digest() == flows  # the cached flows still serve
    assert len(build_plan(done).todo) == 1
    monkeypatch.undo()
    assert build_plan(done).todo == []


def test_new_flow_code_makes_new_flows(done, monkeypatch):
    flows = done.flow_digest()
    monkeypatch.setattr(vis_annotate.flow.methods, "CODE_VERSION", vis_annotate.flow.methods.CODE_VERSION + 1)
    assert done.flow_digest() != flows and len(build_plan(done).todo) == 1

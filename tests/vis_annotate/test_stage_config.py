"""The segment and flow settings have one home each (SegmentConfig, FlowConfig, as TrackerConfig for
the tracker): the run's fields, the command line's options and the flow digest all come from them."""

from __future__ import annotations

import dataclasses
import inspect

import click
import pytest

from vis_annotate.cli import main
from vis_annotate.config import RunConfig
from vis_annotate.flow.config import RAFT_ITERS, FlowConfig, flow_fields
from vis_annotate.flow.methods import RaftFlow
from vis_annotate.models.config import SegmentConfig, segment_fields


def run_config(**values) -> RunConfig:
    return RunConfig(dataset="folder", input="/in", output="/out", detections="/d.json", **values)


def options() -> dict[str, click.Option]:
    return {p.name: p for p in main.commands["run"].params if isinstance(p, click.Option)}


@pytest.mark.parametrize("field", flow_fields() + segment_fields(), ids=lambda f: f.name)
def test_each_setting_is_an_option_with_its_choices_and_default(field):
    offered = options()
    if not field.metadata["cli"]:
        assert field.name not in offered
        return
    option = offered[field.name]
    assert option.opts == ["--" + field.name.replace("_", "-")]
    if field.metadata["choices"]:
        assert tuple(option.type.choices) == field.metadata["choices"]
    if field.default is not None and not field.metadata["each_preset"]:
        assert f"[preset: {field.default}]" in option.help
    assert field.metadata["help"] in option.help


def test_the_run_takes_the_stage_configs_defaults():
    cfg = run_config()
    for stage in (FlowConfig(), SegmentConfig(detections="/d.json")):
        for f in dataclasses.fields(stage):
            assert getattr(cfg, f.name) == getattr(stage, f.name), f.name
    assert inspect.signature(RaftFlow).parameters["iters"].default == RAFT_ITERS == cfg.raft_iters


@pytest.mark.parametrize("method", sorted(FlowConfig.METHOD_FIELDS))
def test_the_flow_digest_follows_the_methods_fields_only(method):
    cfg = run_config(flow=method)
    changed = {"dis_preset": "fast", "raft_model": "raft_small", "raft_weights": "/w.pth",
               "raft_weights_name": "C_T_V2", "raft_iters": 3}  # fmt: skip
    assert set(changed) == {f.name for f in flow_fields()} - {"flow"}
    for name, value in changed.items():
        other = dataclasses.replace(cfg, **{name: value})
        assert (other.flow_digest() != cfg.flow_digest()) == (name in FlowConfig.METHOD_FIELDS[method]), name


def test_a_weights_file_counts_by_what_it_holds_not_by_its_path():
    """Shards may mount the weights at other paths: the same file must not redo their work (the
    contents are hashed into each sequence's inputs and the flow cache's key)."""
    cfg = RunConfig(
        dataset="folder", input="/in", output="/out", segmenter="maskrcnn", segmenter_weights="/mnt/a/m.pth",
        flow="raft", raft_weights="/mnt/a/raft.pth",
    )  # fmt: skip
    moved = dataclasses.replace(cfg, raft_weights="/shared/raft.pth", segmenter_weights="/shared/m.pth")
    assert (moved.sequence_digest(), moved.flow_digest()) == (cfg.sequence_digest(), cfg.flow_digest())


@pytest.mark.parametrize(
    ("values", "message"),
    [({"flow": "farneback"}, "--flow must be one of"), ({"segmenter_model": "v3"}, "--segmenter-model must be one of")],
)
def test_bad_values_are_refused_naming_the_option(values, message):
    with pytest.raises(ValueError, match=message):
        run_config(**values)

"""The dataset-wide files (youtube_vis.json, train.txt, val.txt, manifest.json) never claim what is
not on disk: removed while a sequence they list is rewritten, written only from sequences done
with all their files, and never left half written."""

from __future__ import annotations

import errno
import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import vis_annotate.run.merge as merge_module
from vis_annotate.config import resolve_config
from vis_annotate.run.lock import LockedError
from vis_annotate.run.merge import DATASET_FILES, merge
from vis_annotate.run.plan import STATE, build_plan
from vis_annotate.run.runner import run
from vis_annotate.writers.atomic import OutputError

NAMES = ["seq0000", "seq0001", "seq0002"]


SYNTH = dict(preset="clean", sequences=3, frames=5, height=48, width=128, seed=4)  # conftest.synth


@pytest.fixture(scope="module")
def dataset(synth, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("out")
    assert run(config(synth, synth / "input", out), progress=False).merged
    return out


@pytest.fixture
def data(synth, tmp_path) -> Path:
    shutil.copytree(synth / "input", tmp_path / "input")
    return tmp_path / "input"


@pytest.fixture
def out(dataset, tmp_path) -> Path:
    shutil.copytree(dataset, tmp_path / "out")
    return tmp_path / "out"


def config(synth: Path, data: Path, out: Path, **kw):
    return resolve_config("folder", data, out, detections=str(synth / "detections.json"), **kw)


def present(out: Path) -> list[str]:
    return [name for name in DATASET_FILES if (out / name).exists()]


def test_a_rerun_whose_every_sequence_fails_leaves_no_dataset_files(synth, data, out):
    for name in NAMES:
        (data / name / "000002.png").write_bytes(b"damaged")
    summary = run(config(synth, data, out), progress=False)
    assert summary.failed == NAMES and not summary.merged
    assert present(out) == []


def test_an_interrupted_rerun_leaves_no_dataset_files_until_it_is_resumed(synth, data, out, monkeypatch):
    import vis_annotate.run.sequence as annotate

    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(annotate, "write_mots", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run(config(synth, data, out, tau=0.6), progress=False)
    monkeypatch.undo()
    assert present(out) == []  # they listed seq0000, whose files the rerun began to rewrite
    assert not list(out.rglob("lock.json"))
    summary = run(config(synth, data, out, tau=0.6), progress=False)
    assert summary.done == NAMES and summary.merged and present(out) == list(DATASET_FILES)
    assert json.loads((out / "manifest.json").read_text())["config"]["tracker"]["tau"] == 0.6


def test_a_run_adding_a_new_sequence_keeps_the_files_describing_the_others(synth, data, tmp_path, monkeypatch):
    import vis_annotate.run.runner as runner

    detections = json.loads((synth / "detections.json").read_text())
    more = len(detections["images"])
    for img in [i for i in detections["images"] if i["file_name"].startswith("seq0002/")]:
        detections["images"].append(img | {"id": img["id"] + more, "file_name": "seq0003/" + img["file_name"][8:]})
    (tmp_path / "d.json").write_text(json.dumps(detections))
    out = tmp_path / "out"
    cfg = resolve_config("folder", data, out, detections=str(tmp_path / "d.json"))
    assert run(cfg, progress=False).merged
    shutil.copytree(data / "seq0002", data / "seq0003")
    seen = []

    def merge_and_look(plan):
        seen.append(present(out))
        return merge(plan)

    monkeypatch.setattr(runner, "merge", merge_and_look)
    summary = run(cfg, progress=False)
    assert summary.done == ["seq0003"] and seen == [list(DATASET_FILES)]  # kept while seq0003 was annotated
    assert sorted(json.loads((out / "manifest.json").read_text())["sequences"]) == [*NAMES, "seq0003"]


def test_a_done_sequence_whose_files_are_missing_is_annotated_again(synth, data, out, caplog):
    missing = out / "segmentation" / "seq0001" / "000003.npy"
    missing.unlink()
    plan = build_plan(config(synth, data, out))
    with caplog.at_level(logging.WARNING, logger="vis_annotate"):
        assert not merge(plan)
    assert f"{missing}: missing, though seq0001 was marked done" in caplog.text
    assert present(out) == [] and plan.states()["pending"] == ["seq0001"]
    summary = run(config(synth, data, out), progress=False)
    assert summary.done == ["seq0001"] and summary.merged and missing.is_file()


@pytest.mark.parametrize("damage", ["ytvis.json", "tracks.json", "cam.txt", "mots"])
def test_every_file_of_a_done_sequence_is_looked_for(synth, data, out, damage):
    path = {
        "ytvis.json": out / STATE / "seq0002" / "ytvis.json",
        "tracks.json": out / STATE / "seq0002" / "tracks.json",
        "cam.txt": out / "image" / "seq0002" / "cam.txt",
        "mots": out / "mots" / "seq0002.txt",
    }[damage]
    path.unlink()
    assert not merge(build_plan(config(synth, data, out)))
    assert present(out) == []


def test_a_merge_that_cannot_finish_leaves_no_dataset_file(synth, data, out, monkeypatch):
    import vis_annotate.run.merge as merging

    real = merging.write_json

    def disk_full_at_the_manifest(path, obj, **kw):
        if Path(path).name == "manifest.json":
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, obj, **kw)

    monkeypatch.setattr(merging, "write_json", disk_full_at_the_manifest)
    for name in DATASET_FILES:
        (out / name).unlink()
    with pytest.raises(OSError, match="No space left"):
        merge(build_plan(config(synth, data, out)))
    assert present(out) == []


def test_a_merge_waits_for_another_merge(synth, data, out, monkeypatch):
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        from test_locks import holder_of, write_lock

        write_lock(out / STATE / "merge-lock.json", holder_of(holder.pid))
        monkeypatch.setattr(merge_module, "MERGE_WAIT_S", 0.3)
        with pytest.raises(LockedError, match=rf"merge-lock.json: held by pid {holder.pid}"):
            merge(build_plan(config(synth, data, out)))
    finally:
        holder.kill()
        holder.wait()
    assert merge(build_plan(config(synth, data, out)))  # its holder is gone: taken over


def test_merge_errors_are_output_errors_when_the_folder_is_full(synth, data, out, monkeypatch):
    import vis_annotate.writers.atomic as atomic

    def full(*args, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", full)
    with pytest.raises(OutputError, match=rf"^{out}: no space left on the device \(free some space"):
        merge(build_plan(config(synth, data, out)))
    monkeypatch.undo()
    assert present(out) == [] and merge(build_plan(config(synth, data, out)))

"""`vis-annotate fix`: the edit format, each edit kind on a built dataset read back with the reference
readers (cv2 for the id maps, pycocotools for YouTube-VIS, TrackEval for MOTS), atomicity,
idempotence, bad edits, the record, and what a later run does."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from pycocotools import mask as mask_utils
from synth_runs import synth_config

from vis_annotate.cli import main
from vis_annotate.fix import EditError, EditsWouldBeLost, fix, parse_edits, recover, tracks_digest
from vis_annotate.fix import apply as fix_apply
from vis_annotate.run.runner import run
from vis_annotate.synth import generate

FRAMES, H, W = 12, 96, 320
SEQ = "seq0000"


#: The edits below pick frames by where tracks end: at their last views, not extended past them.
TRACKS = {"extend_frames": 0}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, Path]:
    """A finished dataset of two noisy synthetic sequences, and its synth folder."""
    synth = tmp_path_factory.mktemp("synth")
    generate(synth, preset="noisy", sequences=2, frames=FRAMES, height=H, width=W, seed=5)
    out = tmp_path_factory.mktemp("built") / "out"
    summary = run(synth_config(synth, out, **TRACKS), progress=False)
    assert summary.merged and not summary.failed
    return out, synth


@pytest.fixture
def out(built, tmp_path) -> Path:
    copy = tmp_path / "out"
    shutil.copytree(built[0], copy)
    return copy


def tracks(root: Path, name: str = SEQ) -> dict[int, dict[int, np.ndarray]]:
    """Track id -> frame -> [H, W] bool mask, from the id maps (cv2)."""
    stems = sorted(p.stem for p in (root / "image" / name).glob("*.jpg"))
    out: dict[int, dict[int, np.ndarray]] = {}
    for t, stem in enumerate(stems):
        ids = cv2.imread(str(root / "instances" / name / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        for value in np.unique(ids[ids > 0]):
            out.setdefault(int(value) % 1000, {})[t] = ids == value
    return out


def classes(root: Path, name: str = SEQ) -> dict[int, int]:
    """Track id -> KITTI-MOTS class id, from the id maps."""
    out = {}
    for path in sorted((root / "instances" / name).glob("*.png")):
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        for value in np.unique(ids[ids > 0]):
            out[int(value) % 1000] = int(value) // 1000
    return out


def same_partition(got: dict[int, dict[int, np.ndarray]], expected: list[dict[int, np.ndarray]]) -> dict[int, int]:
    """Assert the tracks ``got`` are the ``expected`` ones (masks equal frame by frame), whatever
    their ids; returns expected index -> id."""
    assert len(got) == len(expected), (sorted(got), len(expected))
    found = {}
    for i, want in enumerate(expected):
        match = [
            tid
            for tid, have in got.items()
            if set(have) == set(want) and all(np.array_equal(have[t], want[t]) for t in want)
        ]
        assert len(match) == 1, f"expected track {i} (frames {sorted(want)}) found as {match}"
        found[i] = match[0]
    return found


def assert_ordered_by_size(got: dict[int, dict[int, np.ndarray]]) -> None:
    keys = [(-max(int(m.sum()) for m in got[tid].values()), min(got[tid])) for tid in sorted(got)]
    assert keys == sorted(keys), "track ids are not ordered by size"
    assert sorted(got) == list(range(1, len(got) + 1))


def assert_files_agree(root: Path, name: str = SEQ) -> None:
    """MOTS (pycocotools decode), YouTube-VIS (pycocotools), segmentation .npy and tracks.json say
    what the id maps say."""
    id_tracks = tracks(root, name)
    lines = (root / "mots" / f"{name}.txt").read_text().split("\n")
    from_mots: dict[int, dict[int, np.ndarray]] = {}
    for line in filter(None, lines):
        t, oid, cls, h, w, counts = line.split()
        from_mots.setdefault(int(oid) % 1000, {})[int(t)] = mask_utils.decode(
            {"size": [int(h), int(w)], "counts": counts.encode()}
        ).astype(bool)
    assert sorted(from_mots) == sorted(id_tracks)
    for tid in id_tracks:
        assert sorted(from_mots[tid]) == sorted(id_tracks[tid])
        assert all(np.array_equal(from_mots[tid][t], id_tracks[tid][t]) for t in id_tracks[tid])

    dataset = json.loads((root / "youtube_vis.json").read_text())
    video = next(v for v in dataset["videos"] if v["file_names"][0].startswith(name + "/"))
    anns = [a for a in dataset["annotations"] if a["video_id"] == video["id"]]
    assert sorted(a["track_id"] for a in anns) == sorted(id_tracks)
    for ann in anns:
        for t, seg in enumerate(ann["segmentations"]):
            if seg is None:
                assert t not in id_tracks[ann["track_id"]]
                continue
            decoded = mask_utils.decode(mask_utils.frPyObjects(seg, *seg["size"])).astype(bool)
            assert np.array_equal(decoded, id_tracks[ann["track_id"]][t])
    assert [a["id"] for a in dataset["annotations"]] == list(range(1, len(dataset["annotations"]) + 1))

    stems = sorted(p.stem for p in (root / "image" / name).glob("*.jpg"))
    for t, stem in enumerate(stems):
        stack = np.load(root / "segmentation" / name / f"{stem}.npy")
        here = sorted((m[t] for m in id_tracks.values() if t in m), key=lambda m: -int(m.sum()))
        assert stack.shape[0] == 1 + len(here) and not stack[0].any()
        assert [int(c.sum()) for c in stack[1:]] == [int(m.sum()) for m in here]
        assert np.array_equal(stack[1:].any(axis=0), np.any(here, axis=0) if here else np.zeros((H, W), bool))

    summary = json.loads((root / ".state" / name / "tracks.json").read_text())["tracks"]
    assert {e["id"]: sorted(e["frames"] + e["interpolated"]) for e in summary} == {
        tid: sorted(m) for tid, m in id_tracks.items()
    }
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["sequences"][name]["tracks"] == len(id_tracks)
    assert manifest["totals"]["tracks"] == sum(s["tracks"] for s in manifest["sequences"].values())


def edit_file(path: Path, *edits: dict, base: dict | None = None) -> Path:
    doc = {"format": "vis-annotate-edits", "version": 1, "edits": list(edits)}
    if base is not None:
        doc["base"] = base
    path.write_text(json.dumps(doc))
    return path


def snapshot(root: Path) -> dict[str, tuple[str, int]]:
    """Every file under ``root``: its SHA-256 and modification time."""
    return {
        str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def review(root: Path, name: str = SEQ) -> list[dict]:
    return json.loads((root / "manifest.json").read_text())["sequences"][name]["review"]


# ---------- the format ----------


def test_format_errors_name_the_file_and_the_edit():
    good = {"op": "merge", "sequence": "s", "track": 2, "into": 1}

    def doc(*edits, **header):
        return json.dumps({"format": "vis-annotate-edits", "version": 1, "edits": list(edits), **header}).encode()

    parsed = parse_edits(doc(good, {"op": "accept", "sequence": "s", "track": 1, "frame": 0}), "E.json")
    assert [e.op for e in parsed.edits] == ["merge", "accept"] and parsed.sequences() == ["s"]
    accept = {"op": "accept", "sequence": "s", "track": 1, "frame": 0}
    assert parsed.sha256 == hashlib.sha256(doc(good, accept)).hexdigest()
    for data, match in [
        (b"{", r"E\.json: not valid JSON"),
        (json.dumps({"edits": []}).encode(), r"E\.json: not a vis-annotate edit file"),
        (doc(version=2), r"E\.json: edit file version 2"),
        (doc(good, {"op": "rename", "sequence": "s"}), r"E\.json: edit 1: op 'rename' is not one of"),
        (doc({"op": "merge", "sequence": "s", "track": 2}), r"E\.json: edit 0 \(merge\): field 'into' is missing"),
        (doc(good, good | {"track": "2"}), r"E\.json: edit 1 \(merge\): field 'track' must be an integer"),
        (doc(good | {"from": -1}), r"edit 0 \(merge\): field 'from' must be at least 0"),
        (doc(good | {"frame": 3}), r"edit 0 \(merge\): unknown field\(s\) 'frame'"),
        (doc(good | {"sequence": ""}), r"edit 0 \(merge\): field 'sequence' must be"),
        (doc({"op": "set_class", "sequence": "s", "track": 1, "category": 3.5}), r"edit 0 \(set_class\): field 'cat"),
    ]:
        with pytest.raises(EditError, match=match):
            parse_edits(data, "E.json")


# ---------- each edit kind ----------


def test_merge_whole_track_and_from_a_frame(out, tmp_path):
    before, cls_before = tracks(out), classes(out)
    # The two halves of track 1 after a split at 8 go into track 6, which ends at frame 7.
    assert max(before[6]) == 7 and min(before[1]) == 0 and max(before[1]) == 11
    path = edit_file(
        tmp_path / "e.json",
        {"op": "split", "sequence": SEQ, "track": 1, "frame": 8, "new_track": 20},
        {"op": "merge", "sequence": SEQ, "track": 20, "into": 6},
    )
    summary = fix(out, path)
    after = tracks(out)
    keep = [before[t] for t in before if t not in (1, 6)]
    first = {t: m for t, m in before[1].items() if t < 8}
    joined = before[6] | {t: m for t, m in before[1].items() if t >= 8}
    found = same_partition(after, [*keep, first, joined])
    assert_ordered_by_size(after)
    assert_files_agree(out)
    assert summary.fixed == {SEQ: 2} and summary.ids[SEQ][6] == found[len(keep) + 1]
    assert classes(out)[found[len(keep) + 1]] == cls_before[6]  # the merged track keeps its class

    # "from" on a merge: track 6's new frames 8.. go back into (what is now) the first half's track.
    half, whole = found[len(keep)], found[len(keep) + 1]
    path2 = edit_file(tmp_path / "e2.json", {"op": "merge", "sequence": SEQ, "track": whole, "into": half, "from": 8})
    fix(out, path2)
    same_partition(tracks(out), [*keep, before[1], before[6]])
    assert_files_agree(out)


def test_split_swap_delete_and_class(out, tmp_path):
    before, cls_before = tracks(out), classes(out)
    path = edit_file(
        tmp_path / "e.json",
        {"op": "swap", "sequence": SEQ, "track": 1, "with": 5, "from": 6},
        {"op": "delete_track", "sequence": SEQ, "track": 3},
        {"op": "delete_detection", "sequence": SEQ, "track": 2, "frame": 5},
        {"op": "set_class", "sequence": SEQ, "track": 7, "category": "car"},
        {"op": "split", "sequence": SEQ, "track": 4, "frame": 6},
    )
    fix(out, path)
    after = tracks(out)
    swap = lambda a, b: {t: (a if t < 6 else b)[t] for t in set(a) | set(b) if t in (a if t < 6 else b)}  # noqa: E731
    expected = [
        swap(before[1], before[5]),
        swap(before[5], before[1]),
        {t: m for t, m in before[2].items() if t != 5},
        {t: m for t, m in before[4].items() if t < 6},
        {t: m for t, m in before[4].items() if t >= 6},
        before[6],
        before[7],
    ]
    found = same_partition(after, expected)
    assert_ordered_by_size(after)
    assert_files_agree(out)
    cls = classes(out)
    assert cls_before[7] == 2 and cls[found[6]] == 1  # a pedestrian made a car: class id 1 in every frame
    assert cls[found[3]] == cls[found[4]] == cls_before[4]
    dataset = json.loads((out / "youtube_vis.json").read_text())
    video = next(v["id"] for v in dataset["videos"] if v["file_names"][0].startswith(SEQ))
    ann = next(a for a in dataset["annotations"] if a["video_id"] == video and a["track_id"] == found[6])
    assert ann["category_id"] == 3


def test_mots_scores_perfectly_against_the_expected_tracks(out, tmp_path):
    pytest.importorskip("trackeval", reason="pip install --no-deps trackeval==1.3.0 tabulate")
    from vis_annotate.evaluate import evaluate_mots
    from vis_annotate.instances import TrackedInstances
    from vis_annotate.writers.mots import write_mots

    before, cls_before = tracks(out), classes(out)
    fix(out, edit_file(tmp_path / "e.json", {"op": "swap", "sequence": SEQ, "track": 1, "with": 5, "from": 6}))
    # The ground truth: tracks 1 and 5 exchanged from frame 6 on, written with their old ids.
    frames = []
    for t in range(FRAMES):
        items = []
        for tid, masks in before.items():
            src = {1: 5, 5: 1}.get(tid, tid) if t >= 6 else tid
            if t in before[src]:
                items.append((before[src][t], tid, 3 if cls_before[tid] == 1 else 1))
        frames.append(
            TrackedInstances(
                np.array([m for m, _, _ in items]).reshape(-1, H, W),
                np.array([i for _, i, _ in items], np.int64),
                np.array([c for _, _, c in items], np.int64),
                np.ones(len(items), np.float32),
            )
        )
    gt = tmp_path / "gt"
    write_mots(gt / f"{SEQ}.txt", frames)
    results = tmp_path / "res"
    results.mkdir()
    shutil.copy(out / "mots" / f"{SEQ}.txt", results / f"{SEQ}.txt")
    scores = evaluate_mots(gt, results, lengths={SEQ: FRAMES})
    assert scores["average"]["HOTA"] == pytest.approx(1.0)
    assert all(row["IDSW"] == 0 for row in scores["classes"].values())


def test_accept_and_settled_entries_leave_the_review_list(out, tmp_path):
    entries = review(out)
    accepted = entries[0]
    deleted_track = 3
    path = edit_file(
        tmp_path / "e.json",
        {"op": "accept", "sequence": SEQ, **{k: accepted[k] for k in ("track", "frame", "kind")}},
        {"op": "delete_track", "sequence": SEQ, "track": deleted_track},
    )
    summary = fix(out, path)
    ids = summary.ids[SEQ]
    left = review(out)
    settled = [e for e in entries if e is accepted or e["track"] == deleted_track]
    settled += [e for e in entries if e["kind"] == "fragment" and e["detail"]["after"] == deleted_track]
    assert len(left) == len(entries) - len(settled)
    renamed = []
    for e in entries:
        if e in settled:
            continue
        e = {**e, "track": ids[e["track"]]}
        if e["kind"] == "fragment":
            old, new = e["detail"]["after"], ids[e["detail"]["after"]]
            e["detail"] = {**e["detail"], "after": new}
            e["message"] = e["message"].replace(f"after track {old} was", f"after track {new} was")
        renamed.append(e)
    assert left == sorted(renamed, key=lambda e: -e["doubt"])  # ties in the review's own order
    done = json.loads((out / ".state" / SEQ / "done.json").read_text())
    assert done["review"] == left and done["edits"][-1]["review_settled"] == len(settled)


def test_a_fragment_entry_names_the_earlier_track_by_its_new_id():
    from vis_annotate.fix.sequence import _fragment_renamed

    entry = {
        "kind": "fragment", "track": 2, "frame": 12, "doubt": 0.5,
        "message": "starts at frame 12, 10 frame(s) after track 1 was last seen 0.4 object sizes away: "
        "one object in two tracks?",
        "detail": {"after": 1, "gap": 10, "distance": 0.4},
    }  # fmt: skip
    renamed = _fragment_renamed(entry, {(1, 2): 5})  # the earlier track, last seen at frame 2, is 5 now
    assert renamed["detail"]["after"] == 5 and "after track 5 was last seen" in renamed["message"]
    assert _fragment_renamed(entry, {}) is None  # deleted: nothing to join
    assert _fragment_renamed(entry, {(1, 2): 2}) is None  # merged into the entry's own track: settled


# ---------- record, idempotence, atomicity ----------


def test_manifest_records_the_file_and_a_second_application_changes_nothing(out, tmp_path):
    path = edit_file(tmp_path / "e.json", {"op": "delete_track", "sequence": SEQ, "track": 3})
    fix(out, path)
    manifest = json.loads((out / "manifest.json").read_text())
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    assert [e["sha256"] for e in manifest["edits"]] == [sha] and manifest["edits"][0]["sequences"] == {SEQ: 1}
    assert manifest["edits"][0]["applied"][:4].isdigit() and manifest["edits"][0]["file"] == str(path)
    record = manifest["sequences"][SEQ]["edits"][0]
    assert record["sha256"] == sha and record["edits"] == [{"op": "delete_track", "sequence": SEQ, "track": 3}]
    before = snapshot(out)
    again = fix(out, path)
    assert again.already == [SEQ] and not again.fixed and not again.dataset_files
    assert snapshot(out) == before


def test_the_dataset_files_keep_the_class_list_and_coco_instances_follows_the_edit(built, tmp_path):
    from pycocotools.coco import COCO

    from vis_annotate.writers.ytvis import merge_ytvis
    from vis_annotate.writers.ytvis_classes import relabel

    out = tmp_path / "out2019"
    assert run(synth_config(built[1], out, ytvis_classes="2019", **TRACKS), progress=False).merged
    fix(out, edit_file(tmp_path / "e.json", {"op": "delete_track", "sequence": SEQ, "track": 1}))
    names = sorted(json.loads((out / "manifest.json").read_text())["sequences"])
    parts = [json.loads((out / ".state" / n / "ytvis.json").read_text()) for n in names]
    expected, dropped = relabel(merge_ytvis(parts), "2019")
    assert json.loads((out / "youtube_vis.json").read_text()) == expected
    assert len(expected["categories"]) == 40  # the 2019 list, not COCO's ids
    assert json.loads((out / "manifest.json").read_text())["ytvis_classes"] == {"scheme": "2019", "dropped": dropped}
    coco = COCO(str(out / "coco_instances.json"))  # the reference reader
    edited = [a for a in coco.dataset["annotations"] if coco.imgs[a["image_id"]]["file_name"].startswith(SEQ + "/")]
    assert len(edited) == sum(len(masks) for masks in tracks(out).values())  # a mask per track and frame, as now


def test_bad_edits_are_one_line_and_write_nothing(out, tmp_path):
    before = snapshot(out)
    t = tracks(out)
    overlap = sorted(set(t[1]) & set(t[2]))
    for edit, match in [
        ({"op": "merge", "sequence": "nope", "track": 2, "into": 1}, r"edit 1 \(merge\): sequence 'nope' is not in"),
        ({"op": "delete_track", "sequence": SEQ, "track": 99}, r"edit 1 \(delete_track\): seq0000: has no track 99"),
        ({"op": "split", "sequence": SEQ, "track": 1, "frame": 40}, r"edit 1 \(split\): seq0000: frame 40 is out of"),
        (
            {"op": "merge", "sequence": SEQ, "track": 2, "into": 1},
            rf"edit 1 \(merge\): seq0000: tracks 2 and 1 overlap in time \(both in frames {overlap[0]}-{overlap[-1]}",
        ),
        ({"op": "accept", "sequence": SEQ, "track": 1, "frame": 0, "kind": "x"}, r"edit 1 \(accept\): .*no x entry"),
    ]:
        good = {"op": "delete_track", "sequence": "seq0001", "track": 1}
        path = edit_file(tmp_path / "bad.json", good, edit)
        with pytest.raises(EditError, match=match) as err:
            fix(out, path)
        assert "\n" not in str(err.value) and str(path) in str(err.value)
        assert snapshot(out) == before
    result = CliRunner().invoke(main, ["fix", str(out), "--edits", str(path)])
    assert result.exit_code == 2 and "edit 1 (accept)" in result.output and len(result.output.splitlines()) == 1


def test_edits_made_for_another_state_are_refused(out, tmp_path):
    digest = tracks_digest(out / "mots" / f"{SEQ}.txt")
    fix(out, edit_file(tmp_path / "a.json", {"op": "delete_track", "sequence": SEQ, "track": 3}, base={SEQ: digest}))
    stale = edit_file(tmp_path / "b.json", {"op": "delete_track", "sequence": SEQ, "track": 2}, base={SEQ: digest})
    with pytest.raises(EditError, match=rf"b\.json: made for another state of {SEQ}"):
        fix(out, stale)


def test_a_kill_between_two_sequences_leaves_each_before_or_after(out, built, tmp_path, monkeypatch):
    path = edit_file(
        tmp_path / "e.json",
        {"op": "delete_track", "sequence": SEQ, "track": 3},
        {"op": "delete_track", "sequence": "seq0001", "track": 2},
    )
    clean = tmp_path / "clean"
    shutil.copytree(out, clean)
    fix(clean, path)

    original = snapshot(out)
    commit = fix_apply._commit_sequence
    calls = []

    def killed_after_one(*args, **kw):
        if calls:
            raise KeyboardInterrupt
        calls.append(1)
        return commit(*args, **kw)

    monkeypatch.setattr(fix_apply, "_commit_sequence", killed_after_one)
    with pytest.raises(KeyboardInterrupt):
        fix(out, path)
    monkeypatch.undo()
    now = snapshot(out)
    for rel, (sha, _) in now.items():
        if rel.startswith(("instances/seq0001", "segmentation/seq0001", "mots/seq0001", ".state/seq0001")):
            assert original[rel][0] == sha, rel  # the second sequence: as before
    for rel in ("mots/seq0000.txt", ".state/seq0000/tracks.json", ".state/seq0000/ytvis.json"):
        assert now[rel][0] == snapshot(clean)[rel][0], rel  # the first: as after
    assert "manifest.json" not in now  # set aside: it would describe the second sequence wrongly

    fix(out, path)  # the same file again finishes the job
    again = {k: v[0] for k, v in snapshot(out).items() if "viewer" not in k and not k.endswith(("edits.json",))}
    want = {k: v[0] for k, v in snapshot(clean).items() if "viewer" not in k and not k.endswith(("edits.json",))}
    for rel in ("manifest.json", "youtube_vis.json"):  # they hold the time of application and the path
        again.pop(rel), want.pop(rel)
    dones = [k for k in want if k.endswith("done.json")]
    for rel in dones:
        a, b = (json.loads((r / rel).read_text()) for r in (out, clean))
        assert [{k: v for k, v in e.items() if k != "applied"} for e in a.pop("edits")] == [
            {k: v for k, v in e.items() if k != "applied"} for e in b.pop("edits")
        ]
        assert a == b
        again.pop(rel), want.pop(rel)
    assert again == want
    assert_files_agree(out, SEQ) and assert_files_agree(out, "seq0001")
    # the manifest lists the application whole: the sequence committed before the kill too
    assert [e["sequences"] for e in json.loads((out / "manifest.json").read_text())["edits"]] == [
        {SEQ: 1, "seq0001": 1}
    ]


def test_a_sequence_a_run_is_writing_stops_the_fix_before_anything_is_written(out, tmp_path):
    from dataclasses import asdict

    from vis_annotate.run.lock import LockedError, LockHolder

    path = edit_file(
        tmp_path / "e.json",
        {"op": "delete_track", "sequence": SEQ, "track": 3},
        {"op": "delete_track", "sequence": "seq0001", "track": 2},
    )
    before = snapshot(out)
    lock = out / ".state" / "seq0001" / "lock.json"
    lock.write_text(json.dumps(asdict(LockHolder.this_process())))  # a live writer
    with pytest.raises(LockedError, match="seq0001: a run is writing it"):
        fix(out, path)
    lock.unlink()
    assert snapshot(out) == before  # the first sequence untouched, the dataset files in place
    fix(out, path)
    assert_files_agree(out, SEQ) and assert_files_agree(out, "seq0001")


def test_a_kill_after_the_commit_point_is_completed_by_the_next_command(out, tmp_path, monkeypatch):
    path = edit_file(tmp_path / "e.json", {"op": "delete_track", "sequence": SEQ, "track": 3})
    move = fix_apply._move
    moved = []

    def killed_after_two(src, dst):
        if len(moved) == 2:
            raise KeyboardInterrupt
        moved.append(dst)
        move(src, dst)

    monkeypatch.setattr(fix_apply, "_move", killed_after_two)
    with pytest.raises(KeyboardInterrupt):
        fix(out, path)
    monkeypatch.undo()
    assert (out / ".state" / SEQ / "fix-commit.json").is_file()
    assert recover(out) == [SEQ]
    assert json.loads((out / ".state" / "edits.json").read_text())[-1]["sequences"] == {SEQ: 1}
    assert not (out / ".state" / SEQ / "fix-commit.json").exists()
    assert not (out / ".state" / SEQ / "fix-staging").exists()
    fix(out, path)  # writes the dataset files the kill left unwritten; the sequence is not edited twice
    assert 3 in tracks(out)  # renumbered: the old 3 is gone, 7 tracks became 6
    assert len(tracks(out)) == 6
    assert_files_agree(out)


# ---------- a later run ----------


def test_a_later_run_keeps_fixed_sequences_or_refuses(out, built, tmp_path):
    _, synth = built
    fix(out, edit_file(tmp_path / "e.json", {"op": "delete_track", "sequence": SEQ, "track": 3}))
    fixed = snapshot(out)
    cfg = synth_config(synth, out, **TRACKS)
    summary = run(cfg, progress=False)
    assert sorted(summary.skipped) == [SEQ, "seq0001"] and summary.merged
    kept = snapshot(out)
    for rel, (sha, _) in fixed.items():
        if rel.startswith(("instances/", "mots/", "segmentation/")):
            assert kept[rel][0] == sha, rel
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["edits"]) == 1 and manifest["sequences"][SEQ]["edits"]

    refused = rf"{SEQ} was corrected by `vis-annotate fix` \(.*e\.json\).*--discard-edits"
    with pytest.raises(EditsWouldBeLost, match=refused):
        run(cfg, force=True, progress=False)
    detections = str(synth / "detections.json")
    args = ["run", "--input", str(synth / "input"), "--output", str(out), "--detections", detections]
    result = CliRunner().invoke(main, [*args, "--force"])
    assert result.exit_code == 2 and "--discard-edits" in result.output
    # The dry run says so too, instead of listing the sequence as one to annotate.
    result = CliRunner().invoke(main, [*args, "--force", "--dry-run"])
    assert result.exit_code == 0, result.output
    assert f"refuse   {SEQ} (corrected by `vis-annotate fix`" in result.output
    assert "the run would stop" in result.output and "--discard-edits" in result.output
    summary = run(cfg, force=True, discard_edits=True, progress=False)
    assert sorted(summary.done) == [SEQ, "seq0001"]
    assert len(tracks(out)) == 7 and "edits" not in json.loads((out / ".state" / SEQ / "done.json").read_text())


def test_cli_fix_and_check(out, tmp_path):
    path = edit_file(tmp_path / "e.json", {"op": "delete_track", "sequence": SEQ, "track": 3})
    before = snapshot(out)
    result = CliRunner().invoke(main, ["fix", str(out), "--edits", str(path), "--check"])
    assert result.exit_code == 0 and "1 edit(s) check out" in result.output
    assert snapshot(out) == before
    result = CliRunner().invoke(main, ["fix", str(out), "--edits", str(path)])
    assert result.exit_code == 0 and "seq0000: 1 edit(s) applied" in result.output
    result = CliRunner().invoke(main, ["fix", str(out), "--edits", str(path)])
    assert result.exit_code == 0 and "applied before" in result.output



def test_frames_in_messages_are_runs():
    from vis_annotate.fix.sequence import _frames_text

    assert _frames_text([3]) == "frame 3"
    assert _frames_text([4, 0, 1, 2, 3, 6, 7, 9]) == "frames 0-4, 6-7, 9"

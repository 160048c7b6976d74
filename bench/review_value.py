"""What the review list is worth: a user who fixes its top entries, on synthetic sets whose truth is known.

For each preset and seed, a synthetic set is generated (cached under --work) and errors are planted
in its detections before `vis-annotate run` sees them:

- ``class flip``: a car's detections in the first 60% of its frames say truck (the track's COCO
  category comes out wrong in youtube_vis.json; KITTI-MOTS calls both car);
- ``fragment``: an object's detections vanish for ``max_lost + 3`` frames in its middle (an
  occlusion longer than the tracker bridges: it comes back as a new track).

Id swaps are not planted (detections carry no ids): those counted are the ones the tracker makes
at the sets' crossings, found against the truth. After the run, the tracker's output is compared
with the ground truth: in each frame, the output masks are assigned to the true objects by IoU (one
mask an object), and a mask is the object it is assigned to when their IoU is at least ``MATCH``
(0.2: a person calls a mask on half a car that car, badly drawn; TrackEval's lower alphas match it
too). That lists the errors that are left: ``swap`` (a track that changes object), ``fragment`` (a
true object split over tracks that do not overlap in time: each piece after the first), ``class``
(a track whose COCO category is not its object's) and ``false`` (a track that matches no object in
most frames).

Then a careful user goes down each sequence's review list, worst first, and for each entry looks
at the truth around the entry's track and frame, on the tracks as the edits before left them, and
makes the repair that leaves the most frames in their object's track (IDF1's IDTP: frames whose
track is the one track assigned to their object), among: for each switch of the track within
``WINDOW`` frames of the entry, a ``swap`` from there with a track that holds one of the two
objects near it, or cutting out the other object's stretch (``split`` at both ends) and giving it
to a track of that object (``merge``) or leaving it a track of its own, while a track of the
track's own object hands over its continuation (``merge``, from the switch on); a ``merge`` with
another piece of the track's object. It makes the best repair while one gains frames (at most
``REPAIRS``: a crossing may need a swap and a merge), then ``set_class`` when the track's category
is not its object's; ``delete_track`` a false track; ``accept`` when nothing is wrong there. The
edits of the top k entries of every sequence go into one edit file, applied with `vis-annotate
fix` to a copy of the output, and scored with TrackEval. Printed: AssA / IDF1 / HOTA before any fix
and after the top k; the errors left, and how many of them the top k entries point at (an entry
points at an error when it names one of its tracks within 3 frames of it; a class error at any
frame of the track).

The orders of the same lists: ``listed`` as the run wrote it; ``repeats_kept`` without the rule
that halves the doubt of an entry near a worse one of its track; ``before`` as the rules before
the ``fragment`` rule ordered it.

    python bench/review_value.py --work W --seeds 1 2 3 4 --orders listed repeats_kept before --groups "1 2" "3 4"
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import time
from collections import Counter
from pathlib import Path

import numpy as np
from pycocotools.coco import COCO
from scipy.optimize import linear_sum_assignment

from vis_annotate.config import resolve_config
from vis_annotate.evaluate import evaluate_mots
from vis_annotate.fix import EditError, fix, parse_edits
from vis_annotate.fix.sequence import read_sequence
from vis_annotate.run.runner import run
from vis_annotate.synth import generate
from vis_annotate.track.review import ReviewRules
from vis_annotate.writers.mots import read_mots

CAR, TRUCK = 3, 8
WINDOW = 5  # frames a user looks at on each side of an entry
NEAR = 3  # an entry points at an error within this many frames
MATCH = 0.2  # a mask is an object it overlaps by at least this IoU (Judge)
REPAIRS = 3  # repairs a user makes for one entry at most


# ---------- the set, its planted errors and the run ----------


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.logical_and(a, b).sum()
    return float(inter / max(np.logical_or(a, b).sum(), 1))


def truth(data: Path, name: str) -> dict[int, dict[int, tuple[np.ndarray, int]]]:
    """Frame -> true object id -> (mask, KITTI-MOTS class), from gt/<seq>.txt."""
    out: dict[int, dict[int, tuple[np.ndarray, int]]] = {}
    for obj in read_mots(data / "gt" / f"{name}.txt"):
        out.setdefault(obj.frame, {})[obj.track_id] = (obj.mask(), obj.class_id)
    return out


def plant(data: Path, max_lost: int, seed: int) -> dict:
    """Plant a class flip and a fragment per sequence into ``data/detections.json`` (the original
    kept as detections-original.json); returns what was planted and each object's true category."""
    original = data / "detections-original.json"
    if not original.is_file():
        shutil.copy(data / "detections.json", original)
    coco = COCO(str(original))
    rng = np.random.default_rng(seed)
    doc = json.loads(original.read_text())
    by_image = {img["id"]: img for img in doc["images"]}
    names = sorted({img["file_name"].split("/")[0] for img in doc["images"]})
    stems = {n: sorted(i["file_name"] for i in doc["images"] if i["file_name"].startswith(n + "/")) for n in names}
    drop, recategorise = set(), {}
    planted: dict = {"errors": [], "categories": {}}
    for name in names:
        gt = truth(data, name)
        owner: dict[int, int] = {}  # annotation id -> true object
        frames_of: dict[int, list[int]] = {}
        cats: dict[int, Counter] = {}
        for ann in doc["annotations"]:
            image = by_image[ann["image_id"]]
            if not image["file_name"].startswith(name + "/"):
                continue
            t = stems[name].index(image["file_name"])
            mask = coco.annToMask(coco.anns[ann["id"]]).astype(bool)
            best = max(((g, _iou(mask, m)) for g, (m, _) in gt.get(t, {}).items()), key=lambda x: x[1], default=None)
            if best and best[1] >= 0.5:
                owner[ann["id"]] = best[0]
                frames_of.setdefault(best[0], []).append(t)
                cats.setdefault(best[0], Counter())[ann["category_id"]] += 1
        planted["categories"][name] = {str(g): c.most_common(1)[0][0] for g, c in cats.items()}
        long_ = sorted(g for g, f in frames_of.items() if len(set(f)) >= max_lost + 13)
        cars = [g for g in long_ if cats[g].most_common(1)[0][0] == CAR]
        chosen = list(rng.permutation(long_))
        if cars:
            flip = int(rng.choice(cars))
            frames = sorted(set(frames_of[flip]))
            cut = frames[int(0.6 * len(frames))]
            for aid, g in owner.items():
                if g == flip and stems[name].index(by_image[coco.anns[aid]["image_id"]]["file_name"]) < cut:
                    recategorise[aid] = TRUCK
            planted["errors"].append({"kind": "class flip", "sequence": name, "object": flip, "frame": frames[0]})
            chosen = [g for g in chosen if g != flip]
        if chosen:
            frag = int(chosen[0])
            frames = sorted(set(frames_of[frag]))
            start = frames[len(frames) // 2 - (max_lost + 3) // 2]
            gap = set(range(start, start + max_lost + 3))
            for aid, g in owner.items():
                if g == frag and stems[name].index(by_image[coco.anns[aid]["image_id"]]["file_name"]) in gap:
                    drop.add(aid)
            planted["errors"].append({"kind": "fragment", "sequence": name, "object": frag, "frame": max(gap) + 1})
    doc["annotations"] = [
        {**a, "category_id": recategorise.get(a["id"], a["category_id"])}
        for a in doc["annotations"]
        if a["id"] not in drop
    ]
    (data / "detections.json").write_text(json.dumps(doc))
    (data / "planted.json").write_text(json.dumps(planted, indent=1))
    return planted


def prepared(work: Path, preset: str, seed: int, args: argparse.Namespace) -> tuple[Path, Path, dict]:
    """The set (generated, errors planted) and its annotated output; cached under ``work``."""
    data, out = work / f"{preset}-{seed}", work / f"{preset}-{seed}-out"
    marker = data / "planted.json"
    cfg = resolve_config("synthetic", data / "input", out, detections=str(data / "detections.json"))
    if not marker.is_file():
        generate(data, preset=preset, sequences=args.sequences, frames=args.frames, height=args.height,
                 width=args.width, seed=seed, overwrite=True)  # fmt: skip
        plant(data, cfg.tracker.max_lost, seed)
    planted = json.loads(marker.read_text())
    summary = run(cfg, progress=False)
    assert summary.merged, summary
    return data, out, planted


# ---------- the truth about the output ----------


class Judge:
    """What the truth says of one sequence's output tracks, and the edits a careful user makes.

    A mask is the true object it overlaps most, one mask an object a frame (an assignment of the
    frame's masks to its objects by IoU), when the IoU is at least ``MATCH``: a person who sees a
    mask on half a car calls it that car, badly drawn (and TrackEval's lower alphas match it too).
    """

    def __init__(self, data: Path, out: Path, name: str, categories: dict[str, int]):
        self.seq = read_sequence(out, name)  # the tracks as the user's edits leave them
        self.gt = truth(data, name)
        self.categories = {int(g): c for g, c in categories.items()}
        self.truth_of: dict[tuple[int, int], int] = {}  # (track before the edits, frame) -> true object
        cells: dict[int, list[tuple[int, np.ndarray]]] = {}
        for tid, track in self.seq.tracks.items():
            for t, cell in track.cells.items():
                cells.setdefault(t, []).append((tid, cell.mask.full()))
        for t, masks in cells.items():
            objects = list(self.gt.get(t, {}).items())
            iou = np.array([[_iou(m, g) for _, (g, _) in objects] for _, m in masks]).reshape(len(masks), len(objects))
            rows, cols = linear_sum_assignment(-iou) if objects else ((), ())
            assigned = {i: j for i, j in zip(rows, cols) if iou[i, j] >= MATCH}
            for i, (tid, _) in enumerate(masks):
                self.truth_of[(tid, t)] = objects[assigned[i]][0] if i in assigned else 0
        self.refresh()

    def refresh(self) -> None:
        """``obj``: track -> frame -> true object (0: none), for the tracks as they are now."""
        self.obj = {
            tid: {t: self.truth_of[(c.origin, t)] for t, c in track.cells.items()}
            for tid, track in self.seq.tracks.items()
        }

    def now(self, track: int, frame: int) -> int | None:
        """The id that holds, now, the mask track ``track`` had in ``frame`` before the edits."""
        for tid, tr in self.seq.tracks.items():
            cell = tr.cells.get(frame)
            if cell is not None and cell.origin == track:
                return tid
        return None

    def major(self, tid: int, lo: int = -(10**9), hi: int = 10**9) -> int:
        """The true object of most of the track's frames in [lo, hi] (0: none)."""
        votes = Counter(g for t, g in self.obj[tid].items() if lo <= t <= hi and g)
        return votes.most_common(1)[0][0] if votes else 0

    def switches(self, tid: int, obj: dict[int, dict[int, int]] | None = None) -> list[tuple[int, int, int]]:
        """(frame, object before, object after) where the track changes from one true object to another."""
        frames = (obj or self.obj)[tid]
        out, last = [], 0
        for t in sorted(frames):
            g = frames[t]
            if g and last and g != last:
                out.append((t, last, g))
            if g:
                last = g
        return out

    def errors(self) -> list[dict]:
        """The errors left in the output (module docstring), each with its tracks and frame."""
        out = []
        pieces: dict[int, list[tuple[int, int, int]]] = {}
        for tid, frames in self.obj.items():
            matched = [g for g in frames.values() if g]
            if len(matched) * 2 < len(frames):
                out.append({"kind": "false", "tracks": [tid], "frame": min(frames)})
                continue
            for t, _, _ in self.switches(tid):
                out.append({"kind": "swap", "tracks": [tid], "frame": t})
            g = self.major(tid)
            true = self.categories.get(g)
            if true is not None and self.seq.tracks[tid].category != true:
                out.append({"kind": "class", "tracks": [tid], "frame": None})
            for obj in set(matched):
                span = [t for t, x in frames.items() if x == obj]
                if len(span) >= 2:
                    pieces.setdefault(obj, []).append((min(span), max(span), tid))
        for g, spans in pieces.items():
            spans.sort()
            for (a0, a1, ta), (b0, b1, tb) in zip(spans, spans[1:]):
                if b0 > a1:
                    out.append({"kind": "fragment", "tracks": [ta, tb], "frame": b0})
        return out

    def edits(self, entry: dict, new_id: list[int]) -> list[dict]:
        """The edits a careful user who sees the truth makes for one review entry, on the tracks as
        the edits before left them (module docstring): the repair of the entry's track near its
        frame that leaves the most frames with their object's track, repeated while one helps."""
        f, name = entry["frame"], self.seq.name
        tid = self.now(entry["track"], f)
        if tid is None:
            return []
        frames = self.obj[tid]
        matched = [g for g in frames.values() if g]
        if len(matched) * 2 < len(frames):
            return [{"op": "delete_track", "sequence": name, "track": tid}]
        out: list[dict] = []
        obj = {k: dict(v) for k, v in self.obj.items()}
        score = id_true_positives(obj)
        for _ in range(REPAIRS):
            tid = _holder(obj, tid, f, frames)
            best = None
            for edits in self._repairs(obj, tid, f, new_id[0]):
                after = simulated(obj, edits)
                if after is None:
                    continue
                gain = id_true_positives(after) - score
                if gain > 0 and (best is None or (gain, -len(edits)) > (best[0], -len(best[1]))):
                    best = (gain, edits, after)
            if best is None:
                break
            score, obj = score + best[0], best[2]
            out += [{"sequence": name, **e} for e in best[1]]
            new_id[0] = max([new_id[0], *obj])
        g = Counter(x for x in obj.get(tid, {}).values() if x).most_common(1)
        true = self.categories.get(g[0][0]) if g else None
        if tid in obj and tid in self.seq.tracks and true is not None and self.seq.tracks[tid].category != true:
            out.append({"op": "set_class", "sequence": name, "track": tid, "category": true})
        if not out:
            out.append({"op": "accept", "sequence": name, "track": tid, "frame": f, "kind": entry["kind"]})
        return out

    def _repairs(self, obj: dict[int, dict[int, int]], tid: int, f: int, top: int) -> list[list[dict]]:
        """Candidate repairs of track ``tid`` near frame ``f``: for each switch within WINDOW frames,
        a swap with a track that holds one of its objects there, or cutting out the other object's
        stretch (giving it to a piece of that object, or to a track of its own) and giving the track
        the continuation of its object; for a piece of an object, a merge with another piece."""
        if tid not in obj:
            return []
        out: list[list[dict]] = []
        frames = obj[tid]
        for t, before, after in self.switches(tid, obj):
            if abs(t - f) > WINDOW:
                continue
            later = [s for s, _, _ in self.switches(tid, obj) if s > t]
            end = later[0] if later else None
            around = range(t - WINDOW, t + WINDOW + 1)
            near = {o for o, fr in obj.items() if o != tid and any(fr.get(x) in (before, after) for x in around)}
            for o in near:
                out.append([{"op": "swap", "track": tid, "with": o, "from": t}])
            if t == min(frames):
                continue
            part, rest = top + 1, top + 2
            cut = [{"op": "split", "track": tid, "frame": t, "new_track": part}]
            if end is not None:
                cut.append({"op": "split", "track": part, "frame": end, "new_track": rest})
            homes = [None] + [o for o in obj if o != tid and after in obj[o].values()]
            continuations = [None] + [o for o in obj if o != tid and before in obj[o].values()]
            for home, cont, rejoin in itertools.product(homes, continuations, (False, True) if end else (False,)):
                edits = list(cut)
                if rejoin:  # what follows the stretch goes back to the track
                    edits.append({"op": "merge", "track": rest, "into": tid})
                if home is not None:
                    edits.append({"op": "merge", "track": part, "into": home})
                if cont is not None and cont != home:
                    starts = [x for x, g in obj[cont].items() if g == before and x >= t]
                    if not starts:
                        continue
                    move = {"op": "merge", "track": cont, "into": tid}
                    edits.append(move if min(starts) == min(obj[cont]) else {**move, "from": min(starts)})
                out.append(edits)
        g = Counter(x for x in frames.values() if x).most_common(1)
        if g:
            for o, fr in obj.items():
                if o != tid and g[0][0] in fr.values() and not set(fr) & set(frames):
                    first, second = sorted((o, tid), key=lambda x: min(obj[x]))
                    out.append([{"op": "merge", "track": second, "into": first}])
        return out


def _holder(obj: dict[int, dict[int, int]], tid: int, f: int, frames: dict[int, int]) -> int:
    """The track that holds, after the repairs so far, most of what track ``tid`` held (its id may
    have moved with a swap or a merge)."""
    if tid in obj and f in obj[tid]:
        return tid
    return tid if tid in obj else max(obj, key=lambda o: len(set(obj[o]) & set(frames)), default=tid)


def simulated(obj: dict[int, dict[int, int]], edits: list[dict]) -> dict[int, dict[int, int]] | None:
    """``obj`` (track -> frame -> object) after ``edits`` as `vis-annotate fix` applies them; None
    when one of them would be refused (an unknown track, tracks that overlap in time)."""
    obj = {k: dict(v) for k, v in obj.items()}
    for e in edits:
        op, tid = e["op"], e["track"]
        if tid not in obj:
            return None
        if op == "swap":
            other = e["with"]
            if other not in obj or other == tid:
                return None
            a = {t: g for t, g in obj[tid].items() if t >= e["from"]}
            b = {t: g for t, g in obj[other].items() if t >= e["from"]}
            if not a and not b:
                return None
            for t in a:
                del obj[tid][t]
            for t in b:
                del obj[other][t]
            obj[tid].update(b)
            obj[other].update(a)
        elif op == "split":
            moved = {t: g for t, g in obj[tid].items() if t >= e["frame"]}
            if not moved or len(moved) == len(obj[tid]) or e["new_track"] in obj:
                return None
            for t in moved:
                del obj[tid][t]
            obj[e["new_track"]] = moved
        elif op == "merge":
            into = e["into"]
            moved = {t: g for t, g in obj[tid].items() if t >= e.get("from", -1)}
            if into not in obj or into == tid or not moved or set(moved) & set(obj[into]):
                return None
            for t in moved:
                del obj[tid][t]
            obj[into].update(moved)
        else:
            raise ValueError(op)
        for k in [k for k, v in obj.items() if not v]:
            del obj[k]
    return obj


def id_true_positives(obj: dict[int, dict[int, int]]) -> int:
    """Frames whose track is its object's track, with one track an object (IDF1's IDTP: the
    assignment of tracks to objects that maximises them)."""
    tracks = sorted(obj)
    objects = sorted({g for fr in obj.values() for g in fr.values() if g})
    if not tracks or not objects:
        return 0
    index = {g: j for j, g in enumerate(objects)}
    counts = np.zeros((len(tracks), len(objects)))
    for i, tid in enumerate(tracks):
        for g in obj[tid].values():
            if g:
                counts[i, index[g]] += 1
    rows, cols = linear_sum_assignment(-counts)
    return int(counts[rows, cols].sum())


def order_before(review: list[dict]) -> list[dict]:
    """The list as the review rules before this benchmark ordered it: no ``fragment`` rule, every
    link below tau a ``near_tau`` of doubt 1, doubts clipped at 1 and ties by frame, track, kind."""

    def old(entry: dict) -> float:
        if entry["kind"] == "below_tau":
            return 1.0
        d = entry["doubt"]
        if d <= 0.8:
            return d
        u = (d - 0.8) / 0.2
        return min(1.0, 0.8 + 0.2 * u / (1 - u))

    kept = [e for e in order_repeats_kept(review) if e["kind"] != "fragment"]
    return sorted(kept, key=lambda e: (-round(old(e), 4), e["frame"], e["track"], e["kind"]))


def order_repeats_kept(review: list[dict]) -> list[dict]:
    """The list without the rule that halves the doubt of a repeat (an entry near a worse entry of
    its track, :mod:`vis_annotate.track.review`): the order of the rules before it."""
    rules = ReviewRules()
    whole = [{**e, "doubt": e["doubt"] / rules.repeat} if "repeats" in e["detail"] else e for e in review]
    return sorted(whole, key=lambda e: -e["doubt"])


ORDERS = {"listed": lambda review: review, "repeats_kept": order_repeats_kept, "before": order_before}


def points_at(entry: dict, error: dict) -> bool:
    if entry["track"] not in error["tracks"]:
        return False
    return error["frame"] is None or abs(entry["frame"] - error["frame"]) <= NEAR


# ---------- the user and the scores ----------


def user_edits(data: Path, out: Path, planted: dict, reviews: dict[str, list[dict]], k: int) -> list[dict]:
    """The edits of the top k entries of every sequence, each decided on the tracks as the edits
    before it left them (ids as the edit file names them at that point)."""
    kept = []
    for name, categories in planted["categories"].items():
        judge = Judge(data, out, name, categories)
        for entry in reviews[name][:k]:
            new_id = [max(judge.seq.tracks, default=0)]
            for raw in judge.edits(entry, new_id):
                doc = {"format": "vis-annotate-edits", "version": 1, "edits": [raw]}
                edit = parse_edits(json.dumps(doc).encode()).edits[0]
                try:
                    judge.seq.apply(edit, "user")
                except EditError:
                    continue  # an earlier edit already changed what this one would
                kept.append(raw)
            judge.refresh()
    return kept


def scored(data: Path, out: Path, edits: list[dict], scratch: Path) -> dict:
    """TrackEval's class average after applying ``edits`` to a copy of ``out``."""
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    for sub in ("instances", "segmentation", "mots", ".state"):
        shutil.copytree(out / sub, scratch / sub)
    shutil.copy(out / "manifest.json", scratch / "manifest.json")
    if edits:
        path = scratch / "edits.json"
        path.write_text(json.dumps({"format": "vis-annotate-edits", "version": 1, "edits": edits}))
        fix(scratch, path, viewer=False)
    return evaluate_mots(data / "gt", scratch / "mots")["average"]


def truth_ids(data: Path, out: Path, judges: dict[str, Judge], scratch: Path) -> dict:
    """TrackEval's class average when every mask has its object's id (the Judge's matching; a mask
    of no object keeps a track of its own): what repairs of ids alone can reach."""
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    for name, judge in judges.items():
        lines = []
        for line in (out / "mots" / f"{name}.txt").read_text().splitlines():
            fields = line.split()
            cls, tid = divmod(int(fields[1]), 1000)
            g = judge.truth_of[(tid, int(fields[0]))]
            fields[1] = str(cls * 1000 + (g if g else 500 + tid))
            lines.append(" ".join(fields) + "\n")
        (scratch / f"{name}.txt").write_text("".join(lines))
    return evaluate_mots(data / "gt", scratch)["average"]


def class_errors(data: Path, scratch: Path, planted: dict) -> int:
    """Tracks whose COCO category is not their object's, in ``scratch`` after the edits."""
    count = 0
    for name in planted["categories"]:
        judge = Judge(data, scratch, name, planted["categories"][name])
        count += sum(e["kind"] == "class" for e in judge.errors())
    return count


def evaluate_set(preset: str, seed: int, args: argparse.Namespace) -> list[dict]:
    """One row per order of the review list: the scores and errors found after the top k."""
    data, out, planted = prepared(args.work, preset, seed, args)
    manifest = json.loads((out / "manifest.json").read_text())
    listed = {n: manifest["sequences"][n]["review"] for n in planted["categories"]}
    judges = {n: Judge(data, out, n, planted["categories"][n]) for n in planted["categories"]}
    errors = {n: j.errors() for n, j in judges.items()}
    by_kind = Counter(e["kind"] for errs in errors.values() for e in errs)
    scratch = args.work / f"{preset}-{seed}-fix"
    ceiling = truth_ids(data, out, judges, scratch)
    rows = []
    for order in args.orders:
        reviews = {n: ORDERS[order](r) for n, r in listed.items()}
        row = {"preset": preset, "seed": seed, "order": order, "entries": sum(map(len, reviews.values())),
               "errors": dict(by_kind), "planted": planted["errors"], "k": {},
               "truth_ids": {key: ceiling[key] for key in ("AssA", "IDF1", "HOTA")}}  # fmt: skip
        for k in [0, *args.ks]:
            edits = user_edits(data, out, planted, reviews, k)
            avg = scored(data, out, edits, scratch)
            found = Counter(
                e["kind"] for n, errs in errors.items() for e in errs if any(points_at(x, e) for x in reviews[n][:k])
            )
            row["k"][k] = {
                "AssA": avg["AssA"], "IDF1": avg["IDF1"], "HOTA": avg["HOTA"], "edits": len(edits),
                "found": dict(found), "class_errors": class_errors(data, scratch, planted),
            }  # fmt: skip
        rows.append(row)
    return rows


def table(rows: list[dict], ks: list[int], groups: list[list[int]] | None = None) -> str:
    """The markdown table: per preset, group of seeds and order, the mean scores over the seeds and
    the errors found (one group of all seeds by default)."""
    kinds = ("swap", "fragment", "class", "false")
    header = ["set (seeds)", "order", "k", "edits", "AssA", "IDF1", "HOTA"] + [f"{k} found / left" for k in kinds]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    group_of = {seed: i for i, group in enumerate(groups or []) for seed in group}
    sets: dict[tuple[str, int, str], list[dict]] = {}
    for row in rows:
        sets.setdefault((row["preset"], group_of.get(row["seed"], -1), row["order"]), []).append(row)
    for (preset, _, order), mine in sets.items():
        total: Counter = Counter()
        for r in mine:
            total.update(r["errors"])
        seeds = " ".join(str(r["seed"]) for r in mine)
        for k in [0, *ks]:
            cells = [f"{preset} ({seeds})", order, str(k), str(sum(r["k"][k]["edits"] for r in mine))]
            cells += [f"{np.mean([r['k'][k][key] for r in mine]):.3f}" for key in ("AssA", "IDF1", "HOTA")]
            cells += [f"{sum(r['k'][k]['found'].get(kind, 0) for r in mine)} / {total.get(kind, 0)}" for kind in kinds]
            lines.append("| " + " | ".join(cells) + " |")
        if order == mine[0]["order"] and all("truth_ids" in r for r in mine) and order == rows[0]["order"]:
            cells = [f"{preset} ({seeds})", "every mask its object's id", "-", "-"]
            cells += [f"{np.mean([r['truth_ids'][key] for r in mine]):.3f}" for key in ("AssA", "IDF1", "HOTA")]
            lines.append("| " + " | ".join(cells + ["-"] * len(kinds)) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("/tmp/review-value"))
    p.add_argument("--presets", nargs="+", default=["driving"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--ks", nargs="+", type=int, default=[5, 10, 20])
    p.add_argument("--sequences", type=int, default=2)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=416)
    p.add_argument("--orders", nargs="+", default=["listed"], choices=list(ORDERS),
                   help="listed: the review list as the run wrote it; repeats_kept: without halving the "
                   "doubt of repeats; before: as the rules before the fragment rule ordered it")
    p.add_argument("--groups", nargs="+", help='tables of groups of seeds, e.g. "1 2" "3 4" (default: all in one)')
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args()

    rows = []
    for preset in args.presets:
        for seed in args.seeds:
            t0 = time.perf_counter()
            for row in evaluate_set(preset, seed, args):
                rows.append(row)
                print(json.dumps(row), f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    print()
    print(table(rows, args.ks, [[int(x) for x in g.split()] for g in args.groups] if args.groups else None))


if __name__ == "__main__":
    main()

"""Scoring of our outputs with TrackEval: KITTI-MOTS txt (HOTA, CLEAR, Identity) and YouTube-VIS AP.

TrackEval (PyPI ``trackeval==1.3.0``) is an optional dependency, imported when a score is asked
for. It declares ``opencv-python``, which would replace opencv-contrib's ``cv2`` (and with it
``cv2.optflow``), so install it without dependencies::

    pip install --no-deps trackeval==1.3.0 tabulate

TrackEval wants a fixed folder layout and prints a lot; both functions build the layout from
symlinks (or copies) in a temporary folder, configure it through ``SEQ_INFO`` (no seqmap files,
so any sequence name works), and swallow its printing.

Example (a CLI command does the same)::

    scores = evaluate_mots("kitti_mots/instances_txt", "out/mots")
    print(format_scores(scores))
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from vis_annotate.writers.mots import read_mots

__all__ = ["MOTS_METRICS", "evaluate_mots", "format_scores", "evaluate_ytvis"]

#: Metrics reported per class, in table order. HOTA-family values are means over the 19 alphas.
MOTS_METRICS: tuple[str, ...] = ("HOTA", "DetA", "AssA", "LocA", "IDF1", "MOTSA", "sMOTSA", "IDSW")
_KITTI_MOTS_CLASSES = ("car", "pedestrian")
_TRACKER = "vis-annotate"
_SPLIT = "val"


def _import_trackeval() -> Any:
    try:
        import trackeval
    except ImportError:
        raise ImportError(
            "scoring needs TrackEval: pip install --no-deps trackeval==1.3.0 tabulate "
            "(--no-deps keeps opencv-contrib's cv2; trackeval would pull in opencv-python)"
        ) from None
    return trackeval


def _eval_config() -> dict[str, Any]:
    """Evaluator settings: serial, silent, nothing written (not even TrackEval's error log)."""
    return {
        "USE_PARALLEL": False,
        "BREAK_ON_ERROR": True,
        "LOG_ON_ERROR": None,
        "PRINT_RESULTS": False,
        "PRINT_CONFIG": False,
        "TIME_PROGRESS": False,
        "OUTPUT_SUMMARY": False,
        "OUTPUT_DETAILED": False,
        "PLOT_CURVES": False,
    }


@contextlib.contextmanager
def _silenced() -> Iterator[None]:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        yield


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.symlink(src.resolve(), dst)
    except OSError:
        shutil.copyfile(src, dst)


def _score(trackeval: Any, dataset_cls: Any, dataset_config: dict[str, Any], metrics: list[Any], what: str) -> dict:
    """Build the dataset and run the evaluator, silently.

    Returns:
        TrackEval's ``COMBINED_SEQ`` results: class name -> metric name -> fields.

    Raises:
        ValueError: TrackEval rejected the input (its message, prefixed with ``what``).
    """
    try:
        with _silenced():
            dataset = dataset_cls({**dataset_config, "TRACKERS_TO_EVAL": [_TRACKER], "PRINT_CONFIG": False})
            res, _ = trackeval.Evaluator(_eval_config()).evaluate([dataset], metrics)
    except trackeval.utils.TrackEvalException as err:
        raise ValueError(f"TrackEval could not score {what}: {err}") from None
    except (KeyError, TypeError, IndexError, AssertionError) as err:  # its asserts check the input too
        raise ValueError(f"TrackEval could not score {what}: malformed input ({err!r})") from err
    return res[dataset.get_name()][_TRACKER]["COMBINED_SEQ"]


# --------------------------------------------------------------------------- KITTI-MOTS


def _frames_and_sizes(path: Path) -> tuple[int, set[tuple[int, int]]]:
    """Largest frame index in a KITTI-MOTS file (-1 when empty) and the mask sizes ``(H, W)`` it
    holds; malformed lines raise ValueError."""
    objects = read_mots(path)
    frames = [obj.frame for obj in objects]
    if frames and min(frames) < 0:
        raise ValueError(f"{path}: negative frame index {min(frames)}")
    return max(frames, default=-1), {(obj.height, obj.width) for obj in objects}


def _manifest_lengths(results_dir: Path) -> dict[str, int]:
    """Per-sequence frame counts from ``manifest.json`` beside ``results_dir``, if it has them."""
    path = results_dir.parent / "manifest.json"
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        sequences = manifest.get("sequences") if isinstance(manifest, dict) else None
        if not isinstance(sequences, dict):
            return {}
        return {
            name: int(info["frames"]) for name, info in sequences.items() if isinstance(info, dict) and "frames" in info
        }
    except (OSError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: cannot read per-sequence frame counts ({err})") from None


def _sequence_lengths(
    gt_files: Mapping[str, Path], result_files: Mapping[str, Path], given: Mapping[str, int]
) -> dict[str, int]:
    """Frame count per GT sequence: ``given`` where it has one, else max frame index + 1 (at least 1)."""
    lengths = {}
    for seq, gt in gt_files.items():
        last, sizes = _frames_and_sizes(gt)
        if seq in result_files:
            last_result, result_sizes = _frames_and_sizes(result_files[seq])
            if sizes and result_sizes - sizes:
                theirs, ours = (", ".join(f"{h}x{w}" for h, w in sorted(x)) for x in (result_sizes - sizes, sizes))
                raise ValueError(
                    f"{result_files[seq]}: masks of {theirs}, but the ground truth {gt} is {ours} "
                    "(write the results at the ground truth's size)"
                )
            last = max(last, last_result)
        if seq in given:
            n = int(given[seq])
            if last >= n:
                raise ValueError(f"sequence {seq}: frame index {last} found, but the sequence has {n} frames")
        else:
            n = last + 1
        lengths[seq] = max(n, 1)
    return lengths


def _mots_row(cls_res: Mapping[str, Any]) -> dict[str, float | int]:
    hota, clear, identity, count = (cls_res[k] for k in ("HOTA", "CLEAR", "Identity", "Count"))
    return {
        "HOTA": float(hota["HOTA"].mean()),
        "DetA": float(hota["DetA"].mean()),
        "AssA": float(hota["AssA"].mean()),
        "LocA": float(hota["LocA"].mean()),
        "IDF1": float(identity["IDF1"]),
        "MOTSA": float(clear["MOTA"]),
        "sMOTSA": float(clear["sMOTA"]),
        "IDSW": int(clear["IDSW"]),
        "GT_Dets": int(count["GT_Dets"]),
        "Dets": int(count["Dets"]),
    }


def _class_average(metrics: Sequence[Any], per_class: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """TrackEval's class average over the classes with any GT or tracker detection (all if none)."""
    nonempty = any(r["Count"]["GT_Dets"] + r["Count"]["Dets"] > 0 for r in per_class.values())
    average = {}
    for metric in metrics:
        name = metric.get_name()
        average[name] = metric.combine_classes_class_averaged(
            {cls: r[name] for cls, r in per_class.items()}, ignore_empty_classes=nonempty
        )
    average["Count"] = {k: sum(r["Count"][k] for r in per_class.values()) for k in ("GT_Dets", "Dets")}
    return average


def evaluate_mots(
    gt_dir: str | Path,
    results_dir: str | Path,
    lengths: Mapping[str, int] | None = None,
    classes: Sequence[str] = _KITTI_MOTS_CLASSES,
) -> dict[str, Any]:
    """Score KITTI-MOTS txt results against KITTI-MOTS ground truth with TrackEval.

    Args:
        gt_dir: folder of ``<seq>.txt`` ground-truth files (0-based frames); every one is scored.
        results_dir: folder of ``<seq>.txt`` result files (e.g. ``OUT/mots``). A file missing for
            a GT sequence counts as an empty result; files without GT are ignored.
        lengths: frame count per sequence. Where it has none: the ``frames`` of
            ``{"sequences": {seq: {"frames": N}}}`` in ``manifest.json`` beside ``results_dir``,
            else the largest frame index in GT and results + 1 (frames after the last object
            then go unscored, which only matters for false positives).
        classes: KITTI-MOTS classes to score, a subset of ``("car", "pedestrian")``.

    Returns:
        ``{"classes": {cls: row}, "average": row, "lengths": {seq: N}, "missing": [seq],
        "extra": [seq]}``. A row holds HOTA, DetA, AssA, LocA (means over the alphas), IDF1,
        MOTSA, sMOTSA (floats in [0, 1], MOTSA/sMOTSA may be negative), IDSW, GT_Dets, Dets (ints).
        ``average`` is TrackEval's class average over classes with any GT or result detection;
        in it the counts (IDSW, GT_Dets, Dets) are sums.

    Raises:
        ImportError: TrackEval is not installed.
        FileNotFoundError: ``gt_dir`` or ``results_dir`` is not a folder, or has no GT files.
        ValueError: a malformed file (named, with its line), frames past a sequence's length,
            overlapping masks, or another input TrackEval rejects.
    """
    trackeval = _import_trackeval()
    unknown = sorted(set(classes) - set(_KITTI_MOTS_CLASSES))
    if unknown or not classes:
        raise ValueError(f"KITTI-MOTS classes are {list(_KITTI_MOTS_CLASSES)}, got {list(classes)}")
    gt_dir, results_dir = Path(gt_dir), Path(results_dir)
    for folder in (gt_dir, results_dir):
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: not a folder")
    gt_files = {p.stem: p for p in sorted(gt_dir.glob("*.txt"))}
    if not gt_files:
        raise FileNotFoundError(f"{gt_dir}: no KITTI-MOTS ground-truth files (<seq>.txt)")
    result_files = {p.stem: p for p in sorted(results_dir.glob("*.txt"))}
    given = _manifest_lengths(results_dir) if lengths is None else dict(lengths)
    seq_lengths = _sequence_lengths(gt_files, result_files, given)

    with tempfile.TemporaryDirectory(prefix="vis-annotate-eval-") as tmp:
        root = Path(tmp)
        data_dir = root / "trackers" / _TRACKER / "data"
        data_dir.mkdir(parents=True)
        for seq, gt in gt_files.items():
            _link(gt, root / "gt" / f"{seq}.txt")
            if seq in result_files:
                _link(result_files[seq], data_dir / f"{seq}.txt")
            else:
                (data_dir / f"{seq}.txt").touch()
        dataset_config = {
            "GT_FOLDER": str(root / "gt"),
            "GT_LOC_FORMAT": "{gt_folder}/{seq}.txt",
            "TRACKERS_FOLDER": str(root / "trackers"),
            "OUTPUT_FOLDER": str(root / "output"),
            "CLASSES_TO_EVAL": list(classes),
            "SPLIT_TO_EVAL": _SPLIT,
            "SEQ_INFO": seq_lengths,
        }
        metrics = [
            trackeval.metrics.HOTA({"PRINT_CONFIG": False}),
            trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
            trackeval.metrics.Identity({"PRINT_CONFIG": False}),
        ]
        what = f"{results_dir} against {gt_dir}"
        combined = _score(trackeval, trackeval.datasets.KittiMOTS, dataset_config, metrics, what)

    per_class = {cls: combined[cls] for cls in classes}
    average = _class_average(metrics, per_class)
    return {
        "classes": {cls: _mots_row(r) for cls, r in per_class.items()},
        "average": _mots_row(average),
        "lengths": seq_lengths,
        "missing": sorted(set(gt_files) - set(result_files)),
        "extra": sorted(set(result_files) - set(gt_files)),
    }


def format_scores(scores: Mapping[str, Any]) -> str:
    """A plain-text table of :func:`evaluate_mots` scores (percent, IDSW as a count).

    Returns:
        One header line, one line per class ("-" for a class without GT or result objects), one
        for the class average, then notes on missing / extra result files.
    """
    header = ["class", *MOTS_METRICS]
    rows = [[cls, *_cells(row)] for cls, row in scores["classes"].items()]
    rows.append(["average", *_cells(scores["average"])])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = [
        "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths)))
        for row in [header, *rows]
    ]
    n = len(scores.get("lengths", {}))
    lines.append(f"{n} sequence(s); HOTA, DetA, AssA, LocA, IDF1, MOTSA, sMOTSA in percent")
    if scores.get("missing"):
        lines.append(f"no results (scored as empty): {', '.join(scores['missing'])}")
    if scores.get("extra"):
        lines.append(f"results without ground truth (ignored): {', '.join(scores['extra'])}")
    return "\n".join(lines)


def _cells(row: Mapping[str, Any]) -> list[str]:
    if row["GT_Dets"] + row["Dets"] == 0:  # nothing to score: TrackEval's zeros would mislead
        return ["-"] * len(MOTS_METRICS)
    return [str(row[m]) if m == "IDSW" else f"{100 * row[m]:.2f}" for m in MOTS_METRICS]


# --------------------------------------------------------------------------- YouTube-VIS


def evaluate_ytvis(gt_json: str | Path, results_json: str | Path) -> dict[str, Any]:
    """Score YouTube-VIS results with TrackEval's ``YouTubeVIS`` dataset and ``TrackMAP``.

    TrackMAP is configured as TrackEval's ``run_youtube_vis.py`` does (no time ranges; area
    ranges 0-128², 128²-256², 256²-1e5²); with its defaults it crashes on YouTube-VIS.

    Args:
        gt_json: ground truth in YouTube-VIS layout, e.g. ``OUT/youtube_vis.json`` (uncompressed
            RLE, per-annotation ``height``/``width``).
        results_json: a results list ``[{video_id, category_id, score, segmentations}]`` (see
            :func:`vis_annotate.writers.ytvis.ytvis_results`).

    Returns:
        ``{"AP", "AP50", "AP75", "AR"}``: class-averaged (over classes with GT or results) spatio-
        temporal mask AP over IoU 0.50:0.05:0.95, at IoU 0.5 and 0.75, and recall over IoU 0.50:0.95.

    Raises:
        ImportError: TrackEval is not installed.
        FileNotFoundError: a json file is missing.
        ValueError: TrackEval rejects the input.
    """
    trackeval = _import_trackeval()
    gt_json, results_json = Path(gt_json), Path(results_json)
    for path in (gt_json, results_json):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such file")
    with tempfile.TemporaryDirectory(prefix="vis-annotate-eval-") as tmp:
        root = Path(tmp)
        _link(gt_json, root / "gt" / f"youtube_vis_{_SPLIT}" / "gt.json")
        _link(results_json, root / "trackers" / f"youtube_vis_{_SPLIT}" / _TRACKER / "data" / "results.json")
        dataset_config = {
            # TrackEval appends "youtube_vis_<split>" to both folders by string concatenation.
            "GT_FOLDER": str(root / "gt") + os.sep,
            "TRACKERS_FOLDER": str(root / "trackers") + os.sep,
            "OUTPUT_FOLDER": str(root / "output"),
            "SPLIT_TO_EVAL": _SPLIT,
        }
        metric = trackeval.metrics.TrackMAP(
            {
                "USE_TIME_RANGES": False,
                "AREA_RANGES": [[0, 128**2], [128**2, 256**2], [256**2, 1e5**2]],
                "PRINT_CONFIG": False,
            }
        )
        what = f"{results_json} against {gt_json}"
        combined = _score(trackeval, trackeval.datasets.YouTubeVIS, dataset_config, [metric], what)
    track_map = combined["cls_comb_cls_av"]["TrackMAP"]
    ap, ar = track_map["AP_all"], track_map["AR_all"]
    return {"AP": float(ap.mean()), "AP50": float(ap[0]), "AP75": float(ap[5]), "AR": float(ar.mean())}

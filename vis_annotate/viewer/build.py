"""Write the browser viewer of a dataset as static files under ``OUT/viewer/``.

Layout::

    viewer/index.html, viewer/assets/       the app (package data of vis_annotate.viewer)
    viewer/data/index.js                    the dataset: config, totals, one entry per sequence, failures
    viewer/seq/<dir>/data.js                a sequence: frame stems, tracks, masks as polygons, review list
    viewer/seq/<dir>/frame/<stem>.jpg       the frames, at most ``max_width`` wide
    viewer/seq/<dir>/flow/<stem>.jpg        forward flow in the Middlebury colour wheel
    viewer/seq/<dir>/occlusion/<stem>.png   pixels hidden in the next frame (magenta, else transparent)
    viewer/seq/<dir>/key.json               what the folder was made from, to reuse it next time

Data files are JSON behind one function call (``VisViewer.sequence({...})``) and are loaded with
``<script>`` elements, because browsers refuse ``fetch`` of local files: the same folder works
opened from disk and served over HTTP. Masks are drawn by the browser from the polygons, so they
can be toggled and one track highlighted without a picture per combination.

A sequence whose files (sizes and modification times), tracks file, review list and viewer
options are unchanged since the last ``write_viewer`` is not written again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import re
import shutil
from collections import Counter
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vis_annotate import __version__
from vis_annotate.classes import COCO_NAMES, DEFAULT_CLASS_MAP
from vis_annotate.dataset import SequenceFiles, dataset_sequences, map_sequences, progress_bar, read_manifest
from vis_annotate.fix.edits import tracks_digest
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.render import OCCLUDED_COLOR, class_name, flow_to_color, sequence_flow_scale
from vis_annotate.viewer.data import mask_polygons, read_tracks_file, review_entries, track_summaries
from vis_annotate.writers.atomic import write_bytes, write_json
from vis_annotate.writers.instadm import write_image
from vis_annotate.writers.mots import split_object_id

__all__ = ["VIEWER_DIR", "write_viewer"]

log = logging.getLogger(__name__)

VIEWER_DIR = "viewer"
# Bumped when the files written per sequence change, so that older folders are rebuilt.
_FORMAT = 2  # 2: the tracks' digest (the base of an edit file) and the run's categories
_STATIC = ("index.html", "assets/viewer.js", "assets/viewer.css")
# The run's settings in the header: from the manifest's config, and from its "tracker" table.
_CONFIG_SHOWN = ("dataset", "segmenter", "min_score", "flow", "occlusion")
_TRACKER_SHOWN = ("tau", "max_lost", "min_hits")


def _dir_name(name: str) -> str:
    """A sequence's folder under ``viewer/seq``: its name where that is a plain file name."""
    if re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", name):
        return name
    return "s-" + hashlib.sha1(name.encode()).hexdigest()[:12]


def _write_js(path: Path, function: str, data: Any) -> None:
    text = f"VisViewer.{function}({json.dumps(data, separators=(',', ':'))});\n"
    write_bytes(path, text.encode("utf-8"))


def _stat(path: Path) -> list[int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns]


def _cache_key(files: SequenceFiles, tracks_path: Path, stats: dict, options: dict) -> str:
    """What a sequence's viewer folder is made of: its files' sizes and times, its tracks file, its
    manifest entry (stats and review list) and the options."""
    parts: list[Any] = [_FORMAT, options, stats, _stat(tracks_path), _stat(files.root / "mots" / f"{files.name}.txt")]
    for t in range(len(files)):
        for folder, suffix in (("image", ".jpg"), ("instances", ".png"), ("flow_f", ".flo"), ("flow_b", ".flo")):
            parts.append(_stat(files.path(folder, t, suffix)))
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return image if image.shape[1::-1] == size else cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def _occlusion_png(occluded: np.ndarray, size: tuple[int, int]) -> bytes:
    """Occluded pixels as an RGBA PNG of ``size`` (w, h): :data:`OCCLUDED_COLOR`, opacity from the
    occluded share of each display pixel, transparent elsewhere."""
    share = _resize(occluded.astype(np.float32), size)
    bgra = np.zeros((size[1], size[0], 4), np.uint8)
    bgra[..., :3] = OCCLUDED_COLOR[::-1]
    bgra[..., 3] = np.round(200 * share).astype(np.uint8)
    ok, buf = cv2.imencode(".png", bgra, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise ValueError("OpenCV could not encode the occlusion mask as PNG")
    return buf.tobytes()


def _display_size(width: int, height: int, max_width: int) -> tuple[tuple[int, int], float]:
    """(w, h) of the viewer's pictures and their scale: at most ``max_width`` wide."""
    scale = min(1.0, max_width / width)
    return (max(1, round(width * scale)), max(1, round(height * scale))), scale


def _write_pictures(
    folder: Path, stem: str, rgb: np.ndarray, flows: tuple | None, size: tuple[int, int], flow_scale: float, options
) -> None:
    """A frame's JPEG and, when it has flow to a next frame, its flow JPEG and occlusion PNG."""
    write_image(folder / "frame" / f"{stem}.jpg", _resize(rgb, size), options["jpeg_quality"])
    if flows is None:
        return
    color = flow_to_color(flows[0], flow_scale)
    write_image(folder / "flow" / f"{stem}.jpg", _resize(color, size), options["jpeg_quality"])
    occluded = ~non_occluded(flows[0], flows[1], options["occlusion"])
    write_bytes(folder / "occlusion" / f"{stem}.png", _occlusion_png(occluded, size))


def _remove_stale(folder: Path, stems: list[str]) -> None:
    """Pictures of frames that are gone (the last frame has no flow or occlusion picture)."""
    for sub, suffix, count in (("frame", ".jpg", len(stems)), ("flow", ".jpg", -1), ("occlusion", ".png", -1)):
        keep = {f"{s}{suffix}" for s in stems[:count]}
        for path in (folder / sub).glob(f"*{suffix}"):
            if path.name not in keep:
                path.unlink()


def _write_sequence(
    root: Path, name: str, *, viewer: Path, manifest: dict | None, options: dict, progress: bool
) -> dict[str, Any]:
    """Write one sequence's folder (or keep it, when nothing changed); returns its index entry."""
    folder = viewer / "seq" / _dir_name(name)
    files = SequenceFiles.open(root, name)
    n = len(files)
    stats = ((manifest or {}).get("sequences") or {}).get(name) or {}
    review = review_entries(root / "manifest.json", stats, name, n)
    tracks_path = root / ".state" / name / "tracks.json"
    key = _cache_key(files, tracks_path, stats, options)
    key_path = folder / "key.json"
    if key_path.is_file() and (folder / "data.js").is_file():
        cached = json.loads(key_path.read_text())
        if cached.get("key") == key:
            log.info("%s: viewer files up to date", name)
            return cached["entry"]
    key_path.unlink(missing_ok=True)
    tracks_file = read_tracks_file(tracks_path, n)
    flow_scale = sequence_flow_scale(files.forward_flows()) if n > 1 else 1.0

    seen: dict[int, set[int]] = {}
    classes: dict[int, int] = {}
    frames: list[list] = []
    source = None
    for t in progress_bar(range(n), progress, name):
        rgb, ids = files.frame(t)
        if source is None:
            source = rgb.shape[1::-1]
            size, scale = _display_size(*source, options["max_width"])
        if rgb.shape[1::-1] != source:
            raise ValueError(f"{files.path('image', t, '.jpg')}: size {rgb.shape[:2]} differs from the first frame's")
        instances = []
        for value in np.unique(ids[ids > 0]):
            class_id, tid = split_object_id(int(value))
            seen.setdefault(tid, set()).add(t)
            classes.setdefault(tid, class_id)
            # Outlines within half a pixel of the frame as shown.
            instances.append([tid, mask_polygons(ids == value, tolerance=0.5 / scale)])
        frames.append(instances)
        _write_pictures(folder, files.stems[t], rgb, files.flows(t, rgb.shape), size, flow_scale, options)
    _remove_stale(folder, files.stems)

    tracks = track_summaries(seen, classes, tracks_file, review)
    data = {
        "name": name,
        "stems": files.stems,
        "source_size": list(source),
        "size": list(size),
        "flow_scale": round(flow_scale, 2),
        "occlusion_rule": options["occlusion"],
        "interpolation_known": tracks_file is not None,
        "tracks": tracks,
        "frames": frames,
        "review": review,
        "digest": tracks_digest(mots) if (mots := root / "mots" / f"{name}.txt").is_file() else None,
    }
    _write_js(folder / "data.js", "sequence", data)
    lengths = [t["length"] for t in tracks]
    entry = {
        "name": name,
        "dir": folder.name,
        "frames": n,
        "size": list(source),
        "tracks": len(tracks),
        "tracks_per_class": dict(sorted(Counter(t["class_name"] for t in tracks).items())),
        "mean_track_length": round(float(np.mean(lengths)), 2) if lengths else 0.0,
        "occluded_fraction": stats.get("occluded_fraction"),
        "review": None if review is None else len(review),
        "max_doubt": max((e["doubt"] for e in review or []), default=None),
    }
    write_bytes(key_path, json.dumps({"key": key, "entry": entry}).encode())
    return entry


def _categories(config: dict) -> list[dict[str, Any]]:
    """The COCO categories the run keeps, for the viewer's class edit: id, name, KITTI-MOTS class."""
    class_map = {int(k): int(v) for k, v in (config.get("class_map") or DEFAULT_CLASS_MAP).items()}
    return [
        {"id": cid, "name": COCO_NAMES.get(cid, str(cid)), "class": cls, "class_name": class_name(cls)}
        for cid, cls in sorted(class_map.items())
    ]


def _wheel_png(size: int = 64) -> bytes:
    """The flow colour wheel as an RGBA PNG disc, the legend of the flow panel (up is up)."""
    r = (np.arange(size, dtype=np.float32) + 0.5) / size * 2 - 1
    flow = np.stack(np.meshgrid(r, r), axis=-1)
    rgba = np.dstack([flow_to_color(flow, 1.0), np.where(np.hypot(*flow.transpose(2, 0, 1)) <= 1, 255, 0)])
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgba.astype(np.uint8), cv2.COLOR_RGBA2BGRA))
    if not ok:
        raise ValueError("OpenCV could not encode the flow legend as PNG")
    return buf.tobytes()


def _shown_config(config: dict) -> dict:
    """The settings the viewer's header shows, the tracker's among them (they sit under ``tracker``)."""
    tracker = config.get("tracker") or {}
    shown = {k: config[k] for k in _CONFIG_SHOWN if k in config}
    return shown | {k: tracker[k] for k in _TRACKER_SHOWN if k in tracker}


def _copy_static(viewer: Path) -> None:
    static = resources.files("vis_annotate.viewer").joinpath("static")
    for rel in _STATIC:
        write_bytes(viewer / rel, static.joinpath(*rel.split("/")).read_bytes())
    write_bytes(viewer / "assets" / "wheel.png", _wheel_png())


#: The picture options the viewer was written with (``viewer/data/options.json``), and their defaults.
_OPTIONS_FILE = "options.json"
_DEFAULT_OPTIONS = {"max_width": 832, "jpeg_quality": 80}


def _picture_options(viewer: Path, given: dict[str, int | None]) -> dict[str, int]:
    """The options given; those not given as the viewer was last written (a later ``fix`` keeps a
    ``view --max-width``), else the defaults."""
    try:
        kept = json.loads((viewer / "data" / _OPTIONS_FILE).read_text())
    except (OSError, ValueError):
        kept = {}
    kept = kept if isinstance(kept, dict) else {}
    options = {}
    for key, default in _DEFAULT_OPTIONS.items():
        if given.get(key) is not None:
            options[key] = given[key]
        elif isinstance(kept.get(key), int):
            options[key] = kept[key]
        else:
            options[key] = default
    return options


def write_viewer(
    root: str | Path,
    *,
    max_width: int | None = None,
    jpeg_quality: int | None = None,
    jobs: int = 1,
    progress: bool = False,
) -> Path:
    """Write (or bring up to date) the browser viewer of a dataset in ``root/viewer``.

    Args:
        root: the dataset folder (``vis-annotate run``'s output).
        max_width: frames wider than this are shrunk to it (the masks stay exact: polygons);
            None: as the viewer was last written, else 832.
        jpeg_quality: quality of the frame and flow JPEGs, 1..100; None: as last written, else 80.
        jobs: sequences written in parallel processes.
        progress: show progress bars.

    Returns:
        ``root/viewer/index.html``, to open in a browser (from disk or served).

    Raises:
        FileNotFoundError, ValueError: not a dataset, a missing or unreadable file, a malformed
            manifest, review list or tracks file; the message names the file.
    """
    root = Path(root)
    viewer = root / VIEWER_DIR
    pictures = _picture_options(viewer, {"max_width": max_width, "jpeg_quality": jpeg_quality})
    max_width, jpeg_quality = pictures["max_width"], pictures["jpeg_quality"]
    if max_width < 16:
        raise ValueError(f"max_width must be at least 16 pixels, got {max_width}")
    if not 1 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
    manifest = read_manifest(root)
    names = dataset_sequences(root, manifest)
    config = (manifest or {}).get("config") or {}
    options = pictures | {"occlusion": config.get("occlusion", "instadm")}
    dirs = {name: _dir_name(name) for name in names}
    if len(set(dirs.values())) != len(dirs):
        raise ValueError(f"{root}: two sequences map to the same viewer folder: {sorted(dirs)}")
    one = functools.partial(
        _write_sequence, root, viewer=viewer, manifest=manifest, options=options, progress=progress and jobs == 1
    )
    entries = map_sequences(one, names, jobs=jobs, progress=progress)
    if (viewer / "seq").is_dir():
        for path in (viewer / "seq").iterdir():
            if path.is_dir() and path.name not in set(dirs.values()):
                shutil.rmtree(path)

    split = (manifest or {}).get("split") or {}
    for entry in entries:
        entry["split"] = next((s for s in ("train", "val") if entry["name"] in split.get(s, ())), None)
    failed = (manifest or {}).get("failed") or {}
    index = {
        "title": root.resolve().name,
        "path": str(root.resolve()),
        "written": (manifest or {}).get("written"),
        "viewer_version": __version__,
        "config": _shown_config(config),
        "totals": {
            "sequences": len(entries),
            "frames": sum(e["frames"] for e in entries),
            "tracks": sum(e["tracks"] for e in entries),
            "review": sum(e["review"] or 0 for e in entries),
        },
        "sequences": entries,
        "failed": [{"name": k, "error": str(v)} for k, v in sorted(failed.items())],
        "has_manifest": manifest is not None,
        "categories": _categories(config),
    }
    _copy_static(viewer)
    _write_js(viewer / "data" / "index.js", "dataset", index)
    write_json(viewer / "data" / _OPTIONS_FILE, pictures)
    return viewer / "index.html"

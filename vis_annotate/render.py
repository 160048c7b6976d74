"""Overlays of an annotated dataset: masks coloured by track, ids and classes, flow and occlusion.

``vis-annotate render OUT`` writes, per sequence, one JPEG per frame (``OUT/render/<seq>/<stem>.jpg``)
or one MP4 (``OUT/render/<seq>.mp4``). Each picture stacks, top to bottom:

- the frame with every instance of ``instances/<seq>/<stem>.png`` filled translucently in its
  track's colour, outlined, and labelled ``<track id> <class>`` (labels that would cover one
  another are moved apart);
- with ``flow``, the forward flow ``flow_f/<seq>/<stem>.flo`` in the Middlebury colour wheel, at
  one scale for the whole sequence, with the wheel as its colour key and the speed of its rim;
- with ``occlusion``, the frame in grey with the pixels that are not visible in the next frame
  (:func:`vis_annotate.flow.occlusion.non_occluded` on the stored flows, with the run's rule) in magenta.

Each panel is titled (on frames of at least :data:`MIN_ANNOTATED_PANEL`). The last frame has no
flow to the next one: its panels say so. An MP4 is H.264 or VP9 where the installed OpenCV can
encode them (browsers play both), else MPEG-4 part 2 with a warning. A track's colour depends on its
id only, so it is the same in every frame, in every render and in the browser viewer.
"""

from __future__ import annotations

import colorsys
import functools
import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np

from vis_annotate.classes import MOTS_CLASS_NAMES
from vis_annotate.dataset import SequenceFiles, dataset_sequences, map_sequences, progress_bar, read_manifest
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.writers.instadm import write_image
from vis_annotate.writers.mots import split_object_id

__all__ = [
    "OCCLUDED_COLOR",
    "track_color",
    "class_name",
    "flow_to_color",
    "sequence_flow_scale",
    "draw_instances",
    "draw_occlusion",
    "render_sequence",
    "render_dataset",
    "draw_title",
    "flow_key",
    "MP4_CODECS",
    "MIN_ANNOTATED_PANEL",
]

log = logging.getLogger(__name__)

#: RGB of the pixels the occlusion check finds hidden in the next frame.
OCCLUDED_COLOR = (255, 0, 255)

# The Middlebury colour wheel (Baker et al., "A Database and Evaluation Methodology for Optical
# Flow", IJCV 2011): hue segments red -> yellow -> green -> cyan -> blue -> magenta -> red of
# 15, 6, 4, 11, 13 and 6 steps, so that perceptually similar hue ranges get similar angles.
_WHEEL_STEPS = (15, 6, 4, 11, 13, 6)
_WHEEL_KEYS = np.array(
    [(255, 0, 0), (255, 255, 0), (0, 255, 0), (0, 255, 255), (0, 0, 255), (255, 0, 255), (255, 0, 0)], np.float64
)
_WHEEL_SIZE = sum(_WHEEL_STEPS)

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def track_color(track_id: int) -> tuple[int, int, int]:
    """The RGB colour of a track: a function of its id alone (golden-ratio hue steps, so that
    consecutive ids get far-apart hues)."""
    hue = (int(track_id) * 0.618033988749895) % 1.0
    saturation = 0.85 if track_id % 2 else 0.6
    r, g, b = colorsys.hsv_to_rgb(hue, saturation, 0.95)
    return round(r * 255), round(g * 255), round(b * 255)


def class_name(class_id: int) -> str:
    """The KITTI-MOTS name of a class id (``car``, ``pedestrian``...), ``class <id>`` if unnamed."""
    return MOTS_CLASS_NAMES.get(int(class_id), f"class {class_id}")


def flow_to_color(flow: np.ndarray, max_magnitude: float | None = None) -> np.ndarray:
    """Optical flow in the Middlebury colour wheel: hue from the direction, saturation from the speed.

    Rightward flow is red, downward yellow-orange, leftward cyan-blue, upward blue-magenta; zero
    flow is white and flow of ``max_magnitude`` pixels or more is fully saturated (Middlebury's
    own code darkens the pixels above the maximum instead; with a scale shared by a whole
    sequence they are better shown saturated).

    Args:
        flow: ``[H, W, 2]`` displacements in pixels, channel 0 horizontal (u), 1 vertical (v).
        max_magnitude: speed in pixels drawn fully saturated; None: this field's largest.

    Returns:
        ``[H, W, 3]`` uint8 RGB.
    """
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"expected an [H, W, 2] flow field, got shape {flow.shape}")
    u = np.nan_to_num(flow[..., 0].astype(np.float64))
    v = np.nan_to_num(flow[..., 1].astype(np.float64))
    magnitude = np.hypot(u, v)
    if max_magnitude is None:
        max_magnitude = float(magnitude.max())
    saturation = np.clip(magnitude / max(max_magnitude, 1e-9), 0.0, 1.0)[..., None]
    # Angle pi (rightward, as atan2(-v, -u) sees it) is position 0 of the wheel, red.
    position = (np.arctan2(-v, -u) / np.pi + 1.0) / 2.0 * _WHEEL_SIZE % _WHEEL_SIZE
    knots = np.concatenate([[0], np.cumsum(_WHEEL_STEPS)])
    hue = np.stack([np.interp(position, knots, _WHEEL_KEYS[:, c]) for c in range(3)], axis=-1)
    rgb = 255.0 - saturation * (255.0 - hue)
    return np.round(rgb).astype(np.uint8)


def sequence_flow_scale(flows: Iterable[np.ndarray], percentile: float = 99.0) -> float:
    """One speed scale for a sequence's flow pictures: the largest per-frame ``percentile`` of the
    flow magnitude (a few wild pixels do not wash out every frame). 1 px when all flow is zero."""
    scale = 0.0
    for flow in flows:
        scale = max(scale, float(np.percentile(np.hypot(flow[..., 0], flow[..., 1]), percentile)))
    return scale if scale > 0 else 1.0


def _text_color(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    """Black or white, whichever reads better on ``rgb``."""
    luma = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
    return (0, 0, 0) if luma > 140 else (255, 255, 255)


def _label_box(image: np.ndarray, text: str) -> tuple[float, int, int, int]:
    """Font scale, text width, text height and tag height of a label in ``image``."""
    h, w = image.shape[:2]
    scale = max(0.35, min(h, w) / 700)
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, 1)
    return scale, tw, th, th + base + 2


def _draw_label(
    image: np.ndarray, text: str, x: int, y: int, color: tuple[int, int, int], taken: list | None = None
) -> None:
    """A filled tag with ``text`` just above (x, y), or just below it at the top edge; in place.

    ``taken`` holds the ``(x0, y0, x1, y1)`` boxes of the tags drawn before: the tag moves down
    (then up) in steps of its height until it overlaps none of them, and its box is added, so the
    labels of distant cars bunched together stay readable."""
    h, w = image.shape[:2]
    scale, tw, th, tag_h = _label_box(image, text)
    top = y - tag_h if y >= tag_h else y
    x = min(max(x, 0), max(w - tw - 4, 0))
    if taken is not None:
        width = tw + 4

        def free(t: int) -> bool:
            return all(x + width <= a or a2 <= x or t + tag_h <= b or b2 <= t for a, b, a2, b2 in taken)

        steps = range(1, h // tag_h + 1)
        candidates = [top] + [top + k * tag_h for k in steps] + [top - k * tag_h for k in steps]
        top = next((t for t in candidates if 0 <= t <= h - tag_h and free(t)), top)
        taken.append((x, top, x + width, top + tag_h))
    cv2.rectangle(image, (x, top), (x + tw + 3, top + tag_h - 1), color, cv2.FILLED)
    cv2.putText(image, text, (x + 2, top + th + 1), _FONT, scale, _text_color(color), 1, cv2.LINE_AA)


def draw_instances(
    rgb: np.ndarray,
    ids: np.ndarray,
    *,
    alpha: float = 0.45,
    outline: bool = True,
    labels: bool = True,
) -> np.ndarray:
    """Draw the instances of an id map over a frame.

    Each instance is filled with its track's colour at opacity ``alpha``, its boundary pixels
    drawn in that colour, and tagged ``<track id> <class>`` above its top-left corner (moved
    down where it would cover another instance's tag).

    Args:
        rgb: ``[H, W, 3]`` uint8 frame.
        ids: ``[H, W]`` id map, ``class_id * 1000 + track_id``, 0 = background.
        alpha: opacity of the fill, in [0, 1].
        outline: draw each instance's boundary.
        labels: draw the id and class tags.

    Returns:
        ``[H, W, 3]`` uint8, a new array.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or ids.shape != rgb.shape[:2]:
        raise ValueError(f"expected an [H, W, 3] frame and an [H, W] id map, got {rgb.shape} and {ids.shape}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    out = rgb.astype(np.float32)
    instances = [int(v) for v in np.unique(ids) if v != 0]
    masks = {v: ids == v for v in instances}
    for value, mask in masks.items():
        out[mask] = (1.0 - alpha) * out[mask] + alpha * np.array(track_color(split_object_id(value)[1]), np.float32)
    out = np.round(out).astype(np.uint8)
    if outline:
        for value, mask in masks.items():
            contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(out, contours, -1, track_color(split_object_id(value)[1]), 1)
    if labels:
        taken: list[tuple[int, int, int, int]] = []
        corners = {}
        for value, mask in masks.items():
            ys, xs = np.nonzero(mask)
            corners[value] = (int(ys.min()), int(xs.min()))
        for value in sorted(corners, key=corners.get):  # top to bottom: each moves below the ones above
            class_id, track_id = split_object_id(value)
            y, x = corners[value]
            _draw_label(out, f"{track_id} {class_name(class_id)}", x, y, track_color(track_id), taken)
    return out


def draw_occlusion(rgb: np.ndarray, occluded: np.ndarray, *, alpha: float = 0.7) -> np.ndarray:
    """The frame in dimmed grey with the occluded pixels in :data:`OCCLUDED_COLOR`.

    Args:
        rgb: ``[H, W, 3]`` uint8 frame.
        occluded: ``[H, W]`` bool, True where the pixel is not visible in the next frame.
        alpha: opacity of the occlusion colour.

    Returns:
        ``[H, W, 3]`` uint8.
    """
    if occluded.shape != rgb.shape[:2]:
        raise ValueError(f"expected an [H, W] occlusion mask for a {rgb.shape[:2]} frame, got {occluded.shape}")
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) * 0.6
    out = np.repeat(grey[..., None], 3, axis=2)
    out[occluded] = (1.0 - alpha) * out[occluded] + alpha * np.array(OCCLUDED_COLOR, np.float32)
    return np.round(out).astype(np.uint8)


def _blank_panel(height: int, width: int, text: str) -> np.ndarray:
    panel = np.full((height, width, 3), 48, np.uint8)
    scale = max(0.35, min(height, width) / 600)
    (tw, th), _ = cv2.getTextSize(text, _FONT, scale, 1)
    cv2.putText(panel, text, ((width - tw) // 2, (height + th) // 2), _FONT, scale, (200, 200, 200), 1, cv2.LINE_AA)
    return panel


#: Panels smaller than this (H, W) get no title or colour key: they would hide most of the picture.
MIN_ANNOTATED_PANEL = (96, 160)


def _annotated(panel: np.ndarray) -> bool:
    return panel.shape[0] >= MIN_ANNOTATED_PANEL[0] and panel.shape[1] >= MIN_ANNOTATED_PANEL[1]


def draw_title(panel: np.ndarray, text: str) -> np.ndarray:
    """``text`` on a dark band across the top-left of ``panel`` (in place; returned); nothing on a
    panel smaller than :data:`MIN_ANNOTATED_PANEL`."""
    if not _annotated(panel):
        return panel
    scale, tw, th, tag_h = _label_box(panel, text)
    band = panel[:tag_h, : min(panel.shape[1], tw + 6)]
    band[:] = (band.astype(np.float32) * 0.35).astype(np.uint8)
    cv2.putText(panel, text, (3, th + 1), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return panel


def flow_key(radius: int, max_magnitude: float) -> np.ndarray:
    """``[2r+1, 2r+1, 3]`` uint8 colour key of :func:`flow_to_color`: the flow that the pixel's
    offset from the centre stands for, the rim at ``max_magnitude``; outside the disc dark grey."""
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    u, v = np.meshgrid(d, d)
    key = flow_to_color(np.stack([u, v], axis=-1) / max(radius, 1) * max_magnitude, max_magnitude)
    key[np.hypot(u, v) > radius] = 40
    return key


def _with_flow_key(panel: np.ndarray, max_magnitude: float) -> np.ndarray:
    """The flow panel with its colour key in the top-right corner and the speed of its rim (none
    on a panel smaller than :data:`MIN_ANNOTATED_PANEL`)."""
    if not _annotated(panel):
        return panel
    h, w = panel.shape[:2]
    r = int(max(8, min(40, min(h, w) // 8)))
    key = flow_key(r, max_magnitude)
    x0, y0 = w - 2 * r - 4, 3
    if x0 > 0 and y0 + 2 * r + 1 < h:
        panel[y0 : y0 + 2 * r + 1, x0 : x0 + 2 * r + 1] = key
        text = f"{max_magnitude:.3g} px"
        scale, tw, th, _ = _label_box(panel, text)
        ty = min(h - 2, y0 + 2 * r + th + 4)
        cv2.putText(panel, text, (max(0, w - tw - 4), ty), _FONT, scale, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(panel, text, (max(0, w - tw - 4), ty), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return panel


def _compose(files: SequenceFiles, t: int, *, flow: bool, occlusion: bool, flow_scale: float, rule: str) -> np.ndarray:
    """Frame ``t``'s picture: the overlay, then the requested panels, stacked vertically, each
    titled; the flow panel carries its colour key."""
    rgb, ids = files.frame(t)
    panels = [draw_title(draw_instances(rgb, ids), f"{files.name} {files.stems[t]}: tracks (id class)")]
    h, w = rgb.shape[:2]
    pair = files.flows(t, (h, w)) if flow or occlusion else None
    if flow:
        panels.append(
            draw_title(_with_flow_key(flow_to_color(pair[0], flow_scale), flow_scale), "forward flow")
            if pair is not None
            else _blank_panel(h, w, "last frame: no flow to a next frame")
        )
    if occlusion:
        panels.append(
            draw_title(
                draw_occlusion(rgb, ~non_occluded(pair[0], pair[1], rule)),
                f"occlusion ({rule}): magenta = not visible in the next frame",
            )
            if pair is not None
            else _blank_panel(h, w, "last frame: no occlusion check")
        )
    return np.concatenate(panels, axis=0)


#: Codecs tried for ``--mp4``, best first: H.264 and VP9 play in browsers; MPEG-4 part 2 (what
#: OpenCV's pip wheels always have) plays in desktop players only.
MP4_CODECS = (("avc1", "H.264"), ("vp09", "VP9"), ("mp4v", "MPEG-4 part 2"))


class _Mp4Writer:
    """An MP4 written to a hidden temporary file and moved onto ``path`` when complete, in the first
    codec of :data:`MP4_CODECS` the installed OpenCV can encode (a warning says when browsers will
    not play it). Frames are padded to even sizes, which the encoders need."""

    def __init__(self, path: Path, fps: float, height: int, width: int) -> None:
        self.path = path
        self.size = (width + width % 2, height + height % 2)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.mp4")
        # A codec this OpenCV lacks is expected: OpenCV's lines about it ("[ERROR] ... Failed to
        # initialize VideoWriter") are silenced while the codecs are tried, FFmpeg's ("Could not open
        # codec h264_...") for the process unless the user set OPENCV_FFMPEG_LOGLEVEL (FFmpeg reads
        # it once, when OpenCV first uses it).
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        try:
            for fourcc, codec in MP4_CODECS:
                self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*fourcc), fps, self.size)
                if self.writer.isOpened():
                    self.codec = codec
                    break
                self.writer.release()
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not self.writer.isOpened():
            self.tmp.unlink(missing_ok=True)
            raise ValueError(
                f"{path}: this OpenCV ({cv2.__version__}) cannot encode MP4 (none of "
                f"{', '.join(c for _, c in MP4_CODECS)}); render JPEG frames instead (leave out --mp4)"
            )
        if self.codec == "MPEG-4 part 2":
            log.warning(
                "%s: written as MPEG-4 part 2, which browsers do not play: this OpenCV (%s) encodes neither H.264 "
                "nor VP9 (an OpenCV built with FFmpeg's libx264 or libvpx does)",
                path,
                cv2.__version__,
            )

    def write(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        if (w + w % 2, h + h % 2) != self.size:
            raise ValueError(f"{self.path}: frame size {(h, w)} differs from the video's {self.size[::-1]}")
        bgr = cv2.copyMakeBorder(rgb[..., ::-1], 0, h % 2, 0, w % 2, cv2.BORDER_REPLICATE)
        self.writer.write(np.ascontiguousarray(bgr))

    def close(self, ok: bool) -> None:
        self.writer.release()
        if ok:
            os.replace(self.tmp, self.path)
        self.tmp.unlink(missing_ok=True)


def render_sequence(
    root: str | Path,
    name: str,
    dest: str | Path | None = None,
    *,
    mp4: bool = False,
    flow: bool = False,
    occlusion: bool = False,
    fps: float = 10.0,
    rule: str | None = None,
    progress: bool = False,
) -> Path:
    """Render one sequence's overlays (see the module docstring for what a picture holds).

    Args:
        root: the dataset folder (``vis-annotate run``'s output).
        name: the sequence.
        dest: output folder; default ``root/render``.
        mp4: one MP4 ``dest/<seq>.mp4`` instead of JPEG frames ``dest/<seq>/<stem>.jpg``.
        flow: add the forward-flow panel.
        occlusion: add the occlusion panel.
        fps: frame rate of the MP4.
        rule: occlusion rule; default the run's (``manifest.json``), else ``instadm``.
        progress: show a progress bar over the frames.

    Returns:
        The MP4 file or the folder of JPEG frames.

    Raises:
        FileNotFoundError, ValueError: a file of the sequence is missing or unreadable, sizes
            disagree, or MP4 cannot be written; the message names the file.
    """
    root = Path(root)
    dest = Path(dest) if dest is not None else root / "render"
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if rule is None:
        rule = ((read_manifest(root) or {}).get("config") or {}).get("occlusion", "instadm")
    files = SequenceFiles.open(root, name)
    scale = sequence_flow_scale(files.forward_flows()) if flow else 1.0
    frames = progress_bar(range(len(files)), progress, name)
    if not mp4:
        folder = dest / name
        for t in frames:
            picture = _compose(files, t, flow=flow, occlusion=occlusion, flow_scale=scale, rule=rule)
            write_image(folder / f"{files.stems[t]}.jpg", picture, quality=90)
        keep = set(files.stems)
        for stale in folder.glob("*.jpg"):
            if stale.stem not in keep:
                stale.unlink()
        return folder
    video: _Mp4Writer | None = None
    ok = False
    try:
        for t in frames:
            picture = _compose(files, t, flow=flow, occlusion=occlusion, flow_scale=scale, rule=rule)
            if video is None:
                video = _Mp4Writer(dest / f"{name}.mp4", fps, *picture.shape[:2])
            video.write(picture)
        ok = True
    finally:
        if video is not None:
            video.close(ok)
    return dest / f"{name}.mp4"


def render_dataset(
    root: str | Path,
    names: Sequence[str] | None = None,
    dest: str | Path | None = None,
    *,
    jobs: int = 1,
    progress: bool = False,
    **options,
) -> list[Path]:
    """:func:`render_sequence` for the given sequences (default: all of the dataset), ``jobs`` at a time.

    Raises:
        ValueError: a requested sequence is not in the dataset.
    """
    root = Path(root)
    known = dataset_sequences(root, read_manifest(root))
    unknown = [n for n in names or () if n not in known]
    if unknown:
        raise ValueError(f"{root}: no sequence {', '.join(map(repr, unknown))}; the dataset has {known[:10]}")
    one = functools.partial(render_sequence, root, dest=dest, progress=progress and jobs == 1, **options)
    return map_sequences(one, list(names) if names else known, jobs=jobs, progress=progress)

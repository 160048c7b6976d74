"""The 2D scene of a synthetic video: textured background, camera pan, objects and their boxes,
and frame rendering with occlusion (nearer objects drawn later)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vis_annotate.synth.rectangles.presets import SynthConfig
from vis_annotate.synth.settings import CAR, MAX_OBJECTS, PERSON

__all__ = [
    "Scene",
    "SceneObject",
    "background_texture",
    "camera_path",
    "make_objects",
    "object_texture",
    "render_frame",
    "smooth_noise",
]


def smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float) -> np.ndarray:
    """Gaussian-smoothed white noise of unit std, float32 of ``shape`` (``[h, w]`` or ``[h, w, c]``)."""
    noise = cv2.GaussianBlur(rng.standard_normal(shape, dtype=np.float32), (0, 0), sigma)
    return noise / max(float(noise.std()), 1e-6)


def background_texture(rng: np.random.Generator, height: int, width: int, s: float) -> np.ndarray:
    """Textured background ``[height, width, 3]`` uint8: noise at four scales plus rectangles.

    ``s`` scales the coarse structure (1 for a 256-px-high frame).
    """
    base = np.linspace(rng.uniform(90, 170, 3), rng.uniform(60, 140, 3), height, dtype=np.float32)
    img = np.repeat(base[:, None, :], width, axis=1)
    for sigma, amplitude in ((1.0, 14.0), (3.0, 20.0), (9.0, 26.0), (27.0, 32.0)):
        colour = rng.normal(1.0, 0.25, 3).astype(np.float32) * amplitude
        img += smooth_noise(rng, (height, width), max(1.0, sigma * s))[:, :, None] * colour
    for _ in range(int(height * width / (2500 * s * s))):  # facades, windows, poles: several scales
        h, w = (max(1, int(v * s)) for v in np.exp(rng.uniform(np.log(3), np.log(60), 2)))
        y, x = int(rng.integers(0, height)), int(rng.integers(0, width))
        img[y : y + h, x : x + w] += rng.uniform(-45, 45, 3).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def object_texture(rng: np.random.Generator, category: int, h: int, w: int) -> np.ndarray:
    """Texture ``[h, w, 3]`` uint8 of a car (body, windows, wheels) or a pedestrian (head, torso, legs)."""
    img = np.empty((h, w, 3), np.float32)
    if category == CAR:
        img[:] = rng.uniform(30, 225, 3)
        img[int(0.1 * h) : int(0.45 * h), int(0.15 * w) : int(0.85 * w)] *= 0.45
        for x0, x1 in ((0.08, 0.3), (0.7, 0.92)):
            img[int(0.78 * h) :, int(x0 * w) : int(x1 * w)] = rng.uniform(15, 45)
    else:
        img[:] = rng.uniform(20, 220, 3)  # legs
        img[: int(0.58 * h)] = rng.uniform(20, 235, 3)  # torso
        img[: max(1, int(0.15 * h))] = rng.uniform([150, 100, 70], [235, 190, 160])  # head
    img += smooth_noise(rng, (h, w, 3), 1.0) * 12 + smooth_noise(rng, (h, w, 3), 3.0) * 15
    return np.clip(img, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class SceneObject:
    """An object of the scene, with its image boxes over the whole sequence.

    Attributes:
        category: COCO category id (car 3, person 1).
        lane: bottom edge in the lane range, 0 far .. 1 near; nearer objects are drawn later.
        size: ``(h, w)`` of the box at scale 1; its texture has this size.
        boxes: ``[T, 4]`` int ``(x0, y0, x1, y1)`` in image pixels, end-exclusive, not clipped.
        alive: ``[T]`` bool, the frames the object is in the scene (one run).
    """

    category: int
    lane: float
    size: tuple[int, int]
    boxes: np.ndarray
    alive: np.ndarray

    def box(self, t: int) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = self.boxes[t]
        return int(x0), int(y0), int(x1), int(y1)


@dataclass(frozen=True)
class Scene:
    """Frame size, the scale of the config's lengths, and the camera path.

    It is also the :class:`~vis_annotate.synth.detector.BlobPlacement` of the 2D videos: a false
    blob sticks to the background, which pans with the camera.
    """

    frames: int
    height: int
    width: int
    s: float  # height / 256
    camera: np.ndarray  # [T, 2] int (x, y) of the frame's top-left corner on the background

    def anchor(self, t: int, centre: np.ndarray, half_size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The blob's centre on the background and its half size."""
        return self.camera[t] + centre, half_size

    def footprint(self, anchor: tuple[np.ndarray, np.ndarray], t: int) -> tuple[np.ndarray, np.ndarray]:
        centre, half_size = anchor
        return centre - self.camera[t], half_size


def camera_path(rng: np.random.Generator, cfg: SynthConfig, frames: int, s: float) -> np.ndarray:
    """``[T, 2]`` float camera positions (relative to the first frame) from a jittered pan velocity.

    The velocity drifts back towards its start (10% a frame), so long sequences keep their pan speed.
    """
    v0 = (
        np.array(
            [rng.uniform(*cfg.pan_speed) * rng.choice([-1.0, 1.0]), rng.uniform(-cfg.pan_vertical, cfg.pan_vertical)]
        )
        * s
    )
    v = np.empty((max(frames - 1, 0), 2))
    v_t = v0.copy()
    for t in range(len(v)):
        v[t] = v_t
        v_t = v_t + rng.normal(0.0, cfg.pan_jitter * s, 2) * (1.0, 1 / 3) + 0.1 * (v0 - v_t)
        v_t[1] = np.clip(v_t[1], -cfg.pan_vertical * s, cfg.pan_vertical * s)
    return np.concatenate([np.zeros((1, 2)), np.cumsum(v, axis=0)])


def _walk(rng: np.random.Generator, frames: int, t_ref: int, std: float) -> np.ndarray:
    """``[T]`` position offset of a random velocity walk (acceleration noise ``std``), 0 at ``t_ref``."""
    walk = np.cumsum(np.cumsum(rng.normal(0.0, std, frames)))
    return walk - walk[t_ref]


def _size(
    rng: np.random.Generator, cfg: SynthConfig, category: int, lane: float, s: float, max_height: float = np.inf
) -> tuple[int, int]:
    """``(h, w)`` in pixels of a new object whose bottom is at ``lane`` (0 far .. 1 near).

    Nearer objects are bigger; ``max_height`` (pixels) caps the height, not below the config's range.
    """
    if category == CAR:
        heights, aspects, widths = cfg.car_height, cfg.car_aspect, cfg.car_width
    else:
        heights, aspects, widths = cfg.person_height, cfg.person_aspect, cfg.person_width
    near = float(np.clip(lane + rng.normal(0.0, 0.25), 0.0, 1.0))
    h = max(min(heights[0] + near * (heights[1] - heights[0]), max_height / s), heights[0])
    w = float(np.clip(h * rng.uniform(*aspects), *widths))
    return max(1, round(h * s)), max(1, round(w * s))


def _velocity(rng: np.random.Generator, cfg: SynthConfig, category: int, s: float) -> float:
    """Signed world speed of a new object, px/frame (0 for a parked car)."""
    if category == CAR:
        speed = 0.0 if rng.random() < cfg.parked_fraction else rng.uniform(*cfg.car_speed) * s
    else:
        speed = rng.uniform(*cfg.person_speed) * s
    return speed * rng.choice([-1.0, 1.0])


def _new_object(
    rng: np.random.Generator,
    cfg: SynthConfig,
    scene: Scene,
    category: int,
    lane: float,
    size: tuple[int, int],
    t_ref: int,
    x_image: float,
    velocity: float,
    start: int,
) -> SceneObject | None:
    """An object whose box centre is at image column ``x_image`` at frame ``t_ref``.

    Its life is its first run of frames in view from ``start`` on; None when it is never in view.
    """
    T, cam = scene.frames, scene.camera
    t = np.arange(T) - t_ref
    x = cam[t_ref, 0] + x_image + velocity * t + _walk(rng, T, t_ref, cfg.accel * scene.s)
    y_image = (cfg.lanes[0] + lane * (cfg.lanes[1] - cfg.lanes[0])) * scene.height
    y = cam[t_ref, 1] + y_image + _walk(rng, T, t_ref, cfg.accel * scene.s / 5)
    scale = np.exp(np.clip(rng.uniform(*cfg.growth) * t, np.log(0.5), np.log(2.0)))
    h = np.maximum(1, np.round(size[0] * scale)).astype(int)
    w = np.maximum(1, np.round(size[1] * scale)).astype(int)
    x0 = np.round(x - w / 2).astype(int) - cam[:, 0]
    y1 = np.round(y).astype(int) - cam[:, 1]
    boxes = np.stack([x0, y1 - h, x0 + w, y1], axis=1)
    in_view = (x0 + w > 0) & (x0 < scene.width) & (y1 > 0) & (y1 - h < scene.height) & (t >= start - t_ref)
    if not in_view.any():
        return None
    first = int(np.argmax(in_view))
    gone = np.flatnonzero(~in_view[first:])
    alive = np.zeros(T, bool)
    alive[first : first + int(gone[0]) if gone.size else T] = True
    return SceneObject(category, lane, size, boxes, alive)


def _random_object(rng: np.random.Generator, cfg: SynthConfig, scene: Scene, t: int) -> SceneObject | None:
    """A random object born at frame ``t``.

    At frame 0 it is anywhere, or (``leaving_fraction``) placed to leave the frame during the
    sequence; later it enters from the side it comes from (or appears inside when it barely moves
    in the image).
    """
    category = PERSON if rng.random() < cfg.person_fraction else CAR
    lane = rng.random()
    size = _size(rng, cfg, category, lane, scene.s)
    velocity = _velocity(rng, cfg, category, scene.s)
    pan = (scene.camera[min(t + 1, scene.frames - 1), 0] - scene.camera[max(t - 1, 0), 0]) / 2
    image_velocity = velocity - pan
    leaving = t == 0 and rng.random() < cfg.leaving_fraction and abs(image_velocity) >= 0.5
    if leaving:  # placed so that it has just left at a random frame
        gone_at = rng.uniform(0.2, 0.9) * (scene.frames - 1)
        x_image = (scene.width + size[1] / 2 if image_velocity > 0 else -size[1] / 2) - image_velocity * gone_at
    elif t == 0:
        x_image = rng.uniform(-0.1, 1.1) * scene.width
    elif abs(image_velocity) < 0.5:  # (nearly) still in the image: appears inside
        x_image = rng.uniform(0.1, 0.9) * scene.width
    else:  # just outside, on the side it enters from
        x_image = -size[1] / 2 if image_velocity > 0 else scene.width + size[1] / 2
    return _new_object(rng, cfg, scene, category, lane, size, t, x_image, velocity, start=t)


def _crossing_pair(rng: np.random.Generator, cfg: SynthConfig, scene: Scene) -> list[SceneObject | None]:
    """A far and a near object in overlapping lanes that cross each other.

    They move in opposite directions and meet in the middle half of the frame in the middle half
    of the sequence. Half of the pairs are a pedestrian behind a car, no taller than the part of the car in front
    of it, with speeds (within their ranges) that hide it for about 2-8 frames.
    """
    t_meet = int(rng.uniform(0.25, 0.75) * (scene.frames - 1))
    x_meet = rng.uniform(0.25, 0.75) * scene.width
    hidden = rng.random() < 0.5
    if hidden:
        far_category, near_category = PERSON, CAR
    else:
        far_category, near_category = (PERSON if rng.random() < cfg.person_fraction else CAR for _ in "fn")
    near_lane = rng.uniform(0.4, 1.0)
    near_size = _size(rng, cfg, near_category, near_lane, scene.s)
    lift = rng.uniform(0.1, 0.4) * near_size[0]  # the far bottom edge is this much higher, px
    far_lane = max(near_lane - lift / max((cfg.lanes[1] - cfg.lanes[0]) * scene.height, 1.0), 0.0)
    far_size = _size(rng, cfg, far_category, far_lane, scene.s, near_size[0] - lift - 1 if hidden else np.inf)
    near_speed = max(abs(_velocity(rng, cfg, near_category, scene.s)), scene.s)
    far_speed = max(abs(_velocity(rng, cfg, far_category, scene.s)), scene.s)
    if hidden:
        frames_hidden = rng.uniform(2.0, 8.0)
        wanted = (near_size[1] - far_size[1]) / frames_hidden - far_speed
        near_speed = float(np.clip(wanted, cfg.car_speed[0] * scene.s, cfg.car_speed[1] * scene.s))
    direction = rng.choice([-1.0, 1.0])
    return [
        _new_object(rng, cfg, scene, far_category, far_lane, far_size, t_meet, x_meet, -direction * far_speed, 0),
        _new_object(rng, cfg, scene, near_category, near_lane, near_size, t_meet, x_meet, direction * near_speed, 0),
    ]


def make_objects(rng: np.random.Generator, cfg: SynthConfig, scene: Scene) -> list[SceneObject]:
    """All objects of a sequence, far to near (the drawing order)."""
    objects = [
        _random_object(rng, cfg, scene, 0)
        for _ in range(int(rng.integers(cfg.initial_objects[0], cfg.initial_objects[1] + 1)))
    ]
    for _ in range(cfg.crossings):
        objects += _crossing_pair(rng, cfg, scene)
    for t in range(1, scene.frames):
        objects += [_random_object(rng, cfg, scene, t) for _ in range(int(rng.poisson(cfg.spawn_rate)))]
    objects = [obj for obj in objects if obj is not None][:MAX_OBJECTS]
    return sorted(objects, key=lambda o: o.lane)


def render_frame(
    background: np.ndarray,
    scene: Scene,
    objects: list[SceneObject],
    textures: list[np.ndarray],
    t: int,
    rng: np.random.Generator,
    noise: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``t`` and its owner map (``textures[k]``: ``[h, w, 3]`` uint8 of ``objects[k]``).

    Returns:
        image: ``[H, W, 3]`` uint8 RGB.
        owner: ``[H, W]`` int32, index into ``objects`` of the visible object, -1 for background.
    """
    H, W = scene.height, scene.width
    cx, cy = scene.camera[t]
    image = background[cy : cy + H, cx : cx + W].copy()
    owner = np.full((H, W), -1, np.int32)
    for k, (obj, texture) in enumerate(zip(objects, textures)):
        if not obj.alive[t]:
            continue
        x0, y0, x1, y1 = obj.box(t)
        if texture.shape[:2] != (y1 - y0, x1 - x0):
            texture = cv2.resize(texture, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        image[cy0:cy1, cx0:cx1] = texture[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        owner[cy0:cy1, cx0:cx1] = k
    if noise > 0:
        noisy = rng.standard_normal(image.shape, dtype=np.float32)
        noisy *= noise
        noisy += image + np.float32(0.5)  # + 0.5: the cast below rounds
        image = np.clip(noisy, 0, 255, out=noisy).astype(np.uint8)
    return image, owner

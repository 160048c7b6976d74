"""One synthetic 3D driving sequence rendered in memory: frames, depth, poses, object motion,
visible ground truth and noisy detections.

The street of :mod:`~vis_annotate.synth.driving.street` is ray cast (:mod:`~vis_annotate.synth.driving.world`)
and shaded with the filtered textures of :mod:`~vis_annotate.synth.driving.textures`, times a fixed
Lambertian factor per face (light fixed to each box, so a turning car keeps its shading): a
surface point looks the same in every frame that sees it, up to the sensor noise (``pixel_noise``)
and the texture filtering of its footprint. The world frame is the frame of camera 0 (OpenCV axes).

Ground truth and detections are made as for the 2D videos
(:func:`~vis_annotate.synth.sequence.annotate_frame`, :class:`~vis_annotate.synth.detector.Detector`):
an object's full box is the bounding box of its projection, its visible mask the pixels where it is
the nearest surface. False blobs stick to the 3D point they were born on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vis_annotate.synth.detector import Detector
from vis_annotate.synth.driving.presets import DRIVING, DrivingConfig, as_driving_config
from vis_annotate.synth.driving.street import FACADE_STYLES, StreetLayout, make_street
from vis_annotate.synth.driving.street_textures import (
    SKY_ELEVATION,
    facade_texture,
    lot_texture,
    pole_texture,
    road_texture,
    sky_texture,
)
from vis_annotate.synth.driving.textures import Texture, TextureAtlas
from vis_annotate.synth.driving.traffic_textures import car_textures, person_textures
from vis_annotate.synth.driving.world import (
    Box,
    Plane,
    cast_rays,
    invert_pose,
    kitti_intrinsics,
    pixel_rays,
    project_boxes,
)
from vis_annotate.synth.sequence import RenderedSequence, annotate_frame, as_detections, check_size, sequence_name
from vis_annotate.synth.settings import CAR, REFERENCE_HEIGHT

__all__ = ["DriveSequence", "ObjectTruth", "object_motions", "render_drive"]

_LIGHT = np.array([0.35, -0.85, 0.4]) / np.linalg.norm([0.35, -0.85, 0.4])  # towards the light, in each box's frame
_NORMALS = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], np.float64)  # faces 0..5
_FACE_SHADE = (0.6 + 0.4 * np.maximum(0.0, _NORMALS @ _LIGHT)).astype(np.float32)  # ambient plus diffuse
_GROUND_SHADE = np.float32(0.6 + 0.4 * _NORMALS[2] @ _LIGHT)  # the ground faces up (-y) as a box top
_SKY_DEPTH = 60.0  # m: a false blob born on the sky sticks to a point this far away
_ROAD, _LOT, _SKY = 0, 1, 2  # the first textures of a street


@dataclass(frozen=True)
class ObjectTruth:
    """One object of the traffic (parked cars and standing pedestrians included).

    Attributes:
        track_id: its track id in the ground truth, 0 if it never had ``gt_min_area`` visible pixels.
        category: COCO category id (car 3, person 1).
        kind: how it moves (:class:`~vis_annotate.synth.driving.street.Mover`).
        size: ``(width, height, length)`` of its box along its own x, y, z axes, m.
        T_w_o: ``[T, 4, 4]`` its pose in each frame: maps object points (origin at the box centre,
            x right, y down, z forward) into the world (camera-0) frame.
    """

    track_id: int
    category: int
    kind: str
    size: tuple[float, float, float]
    T_w_o: np.ndarray


@dataclass(frozen=True)
class DriveSequence(RenderedSequence):
    """One rendered driving sequence: the fields of :class:`~vis_annotate.synth.sequence.RenderedSequence`,
    whose ``boxes`` are the bounding boxes of the projections of the tracked objects in view, and
    the scene's geometry.

    Attributes:
        depth: ``[T, H, W]`` float32 depth Z in each camera, m; 0 where no surface is within 1 km (the sky).
        K: ``[3, 3]`` intrinsics.
        T_w_c: ``[T, 4, 4]`` pose of camera t in the world, the frame of camera 0 (``T_w_c[0] = I``).
        objects: every object of the traffic, tracked or not; their motion between frames is
            :func:`object_motions` ``(T_w_c, obj.T_w_o)``.
        object_map: ``[T, H, W]`` int16 index into ``objects`` of the object seen at each pixel,
            -1 for the static scene and the sky.
    """

    depth: np.ndarray
    K: np.ndarray
    T_w_c: np.ndarray
    objects: list[ObjectTruth]
    object_map: np.ndarray


def object_motions(T_w_c: np.ndarray, T_w_o: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An object's motion between consecutive frames ``t -> t + 1``, three ways.

    Args:
        T_w_c: ``[T, 4, 4]`` camera poses.
        T_w_o: ``[T, 4, 4]`` object poses.

    Returns:
        A tuple ``(T_o_onext, obj_pose_1to2, obj_pose_2to1)``, each ``[T - 1, 4, 4]``:
        ``T_o_onext[t] = T_w_o[t]^-1 T_w_o[t+1]`` the object's pose at t + 1 in its own frame at t
        (forward motion is +z); ``obj_pose_1to2[t]`` the paper's object motion ``P^k_{1->2}`` with
        1 = t, 2 = t + 1: applied in camera t + 1 to object points after the ego-motion
        ``T_c2_c1``, it gives their true place, ``T_c2_w T_w_o2 T_o1_w T_w_c2``;
        ``obj_pose_2to1[t]`` the reverse ``P^k_{2->1}`` in camera t, ``T_c1_w T_w_o1 T_o2_w T_w_c1``.
    """
    T_o_onext = invert_pose(T_w_o[:-1]) @ T_w_o[1:]
    world_1to2 = T_w_o[1:] @ invert_pose(T_w_o[:-1])  # object points at t -> at t + 1, world frame
    obj_pose_1to2 = invert_pose(T_w_c[1:]) @ world_1to2 @ T_w_c[1:]
    obj_pose_2to1 = invert_pose(T_w_c[:-1]) @ invert_pose(world_1to2) @ T_w_c[:-1]
    return T_o_onext, obj_pose_1to2, obj_pose_2to1


def _derivatives(coords: np.ndarray, key: np.ndarray, axis: int) -> np.ndarray:
    """``[2, H, W]`` change of ``coords`` (``[2, H, W]``) to the next pixel along ``axis`` (1: column, 0: row).

    Differences are taken within one surface face (same ``key`` ``[H, W]``): forward where the next
    pixel shares the key, else backward, else 0 (a lone pixel gets the finest texture level).
    """
    n = key.shape[axis]
    head = (slice(None),) * axis + (slice(None, n - 1),)  # pixels with a next one
    tail = (slice(None),) * axis + (slice(1, None),)  # pixels with a previous one
    same = key[tail] == key[head]
    diff = np.where(same, coords[(slice(None), *tail)] - coords[(slice(None), *head)], np.float32(0))
    out = np.zeros_like(coords)
    out[(slice(None), *tail)] = diff  # backward differences
    forward = out[(slice(None), *head)]
    forward[:] = np.where(same, diff, forward)  # forward ones where there is a next pixel on the face
    return out


class _Renderer:
    """Textures and surface tables of a street; renders its frames."""

    def __init__(self, layout: StreetLayout, rng: np.random.Generator, K: np.ndarray, height: int, width: int):
        self.layout, self.K, self.height, self.width = layout, K, height, width
        ray_x, ray_y = pixel_rays(K, height, width)
        self.rays = np.stack(np.broadcast_arrays(ray_x[None], ray_y[:, None], np.ones((1, 1))), -1).reshape(-1, 3)
        section = layout.section
        self.half_width = section.half_width
        self.ground = Plane(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))  # coords (x, z)
        self.textures: list[Texture] = [road_texture(rng, section), lot_texture(rng), sky_texture(rng)]  # _ROAD, ...
        facades = [len(self.textures) + k for k in range(FACADE_STYLES)]
        self.textures += [facade_texture(rng, *style) for style in layout.facades]
        pole = len(self.textures)
        self.textures.append(pole_texture(rng))
        # Surfaces: the ground, the buildings and poles, the movers. Per surface and face: texture, colour factor.
        statics = layout.buildings
        n = 1 + len(statics) + len(layout.movers)
        self.texture_of = np.zeros((n, 6), np.int16)
        factor = np.ones((n, 6), np.float32)
        factor[0] = _GROUND_SHADE
        for k, building in enumerate(statics, start=1):
            self.texture_of[k] = facades[building.style] if building.style >= 0 else pole
            factor[k] = _FACE_SHADE * building.brightness
        self.static_boxes = [Box(b.T_map_o, np.asarray(b.size) / 2) for b in statics]
        for k, mover in enumerate(layout.movers, start=1 + len(statics)):
            faces = (car_textures if mover.category == CAR else person_textures)(rng, mover.size)
            ids = {name: len(self.textures) + i for i, name in enumerate(faces)}
            self.textures += list(faces.values())
            front = ids["front"]
            back, top = ids.get("back", front), ids["top"]
            self.texture_of[k] = [ids["side"], ids["side"], top, top, back, front]
            factor[k] = _FACE_SHADE
        self.factor = factor.ravel()
        self.first_mover = 1 + len(statics)
        self.atlas = TextureAtlas(self.textures)

    def mover_boxes(self, t: int) -> list[Box]:
        return [Box(m.T_map_o[t], np.asarray(m.size) / 2) for m in self.layout.movers]

    def render(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame ``t`` without sensor noise.

        Returns:
            image: ``[H, W, 3]`` float32 RGB.
            depth: ``[H, W]`` float32, m, 0 for the sky.
            owner: ``[H, W]`` int index of the mover seen, -1 for none.
        """
        H, W = self.height, self.width
        T_map_c = self.layout.T_map_c[t]
        hits = cast_rays(self.K, T_map_c, H, W, [self.ground], self.static_boxes + self.mover_boxes(t))
        surface, face = hits.surface.ravel(), hits.face.ravel().astype(np.int32)
        coords = hits.coords.reshape(2, -1)
        key = surface * 8 + face
        texture = self.texture_of[np.maximum(surface, 0), np.maximum(face, 0)]

        ground = np.flatnonzero(surface == 0)
        station, lateral = self.layout.road.to_road(coords[0, ground], coords[1, ground])
        street = np.abs(lateral) < self.half_width
        coords[0, ground[street]] = lateral[street] + self.half_width
        coords[1, ground[street]] = station[street]
        texture[ground[~street]] = _LOT  # the lot keeps the map coordinates (x, z)
        key[ground[~street]] = 1

        sky = np.flatnonzero(surface < 0)
        rays = self.rays[sky] @ T_map_c[:3, :3].T
        coords[0, sky] = np.arctan2(rays[:, 0], rays[:, 2]) + np.pi
        coords[1, sky] = SKY_ELEVATION - np.arctan2(-rays[:, 1], np.hypot(rays[:, 0], rays[:, 2]))
        texture[sky] = _SKY

        grid, key = coords.reshape(2, H, W), key.reshape(H, W)
        du = _derivatives(grid, key, 1).reshape(2, -1)
        dv = _derivatives(grid, key, 0).reshape(2, -1)
        image = self.atlas.sample(texture, coords, du, dv)
        image *= np.where(surface >= 0, np.take(self.factor, surface * 6 + face, mode="clip"), np.float32(1))[:, None]
        owner = np.where(surface >= self.first_mover, surface - self.first_mover, -1).reshape(H, W)
        return image.reshape(H, W, 3), hits.depth, owner


@dataclass(frozen=True)
class _InView:
    """A mover as :func:`annotate_frame` sees it: its class, and its projected box per frame."""

    category: int
    alive: np.ndarray  # [T] bool
    boxes: np.ndarray  # [T, 4] int

    def box(self, t: int) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = self.boxes[t]
        return int(x0), int(y0), int(x1), int(y1)


def _boxes_in_view(
    boxes: list[Box], K: np.ndarray, T_w_c: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Full image boxes ``[B, 4]`` int64 ``(x0, y0, x1, y1)`` (end-exclusive, not clipped) of boxes, and
    ``[B]`` bool whether each is in front of the camera with a box that overlaps the frame."""
    extent, z_min = project_boxes(boxes, K, T_w_c)
    # The pixels whose centres lie in the projection: ceil of the low ends, floor + 1 of the high ones.
    extent = np.nan_to_num(extent, nan=0.0)
    box = np.concatenate([np.ceil(extent[:, :2]), np.floor(extent[:, 2:]) + 1], 1).astype(np.int64)
    x0, y0, x1, y1 = box.T
    in_view = np.isfinite(z_min) & (x1 > np.maximum(x0, 0)) & (x0 < width) & (y1 > np.maximum(y0, 0)) & (y0 < height)
    return box, in_view


@dataclass(frozen=True)
class _BlobPlacement:
    """False blobs of the 3D scenes stick to the scene point at their centre (the sky: 60 m away)."""

    height: int
    width: int
    s: float
    depth: np.ndarray  # [T, H, W]
    T_w_c: np.ndarray  # [T, 4, 4]
    K: np.ndarray

    def anchor(self, t: int, centre: np.ndarray, half_size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World point under the blob's centre and its half size in metres."""
        x, y = (int(np.clip(np.round(c), 0, n - 1)) for c, n in zip(centre, (self.width, self.height)))
        z = float(self.depth[t, y, x]) or _SKY_DEPTH
        point = z * np.linalg.solve(self.K, [centre[0], centre[1], 1.0])
        return self.T_w_c[t, :3, :3] @ point + self.T_w_c[t, :3, 3], half_size * z / self.K[[0, 1], [0, 1]]

    def footprint(self, anchor: tuple[np.ndarray, np.ndarray], t: int) -> tuple[np.ndarray, np.ndarray] | None:
        point, half_size = anchor
        T_c_w = invert_pose(self.T_w_c[t])
        p = self.K @ (T_c_w[:3, :3] @ point + T_c_w[:3, 3])
        if p[2] < 0.5:
            return None
        return p[:2] / p[2], half_size * self.K[[0, 1], [0, 1]] / p[2]


def render_drive(
    config: DrivingConfig | str = DRIVING,
    *,
    frames: int = 40,
    height: int = 256,
    width: int = 832,
    seed: int = 0,
    index: int = 0,
    on_frame: Callable[[], None] | None = None,
) -> DriveSequence:
    """Render one synthetic driving sequence in memory.

    Args:
        config: a :class:`DrivingConfig` or a driving preset name (``driving``, ``driving-clean``,
            ``driving-dense``, ``driving-static``).
        frames: number of frames ``T`` (>= 1), 10 per second.
        height, width: frame size ``H x W`` (each >= 16); K is :func:`kitti_intrinsics`.
        seed: base seed; with ``index`` it picks the random streams (layout, detections,
            appearance, sensor noise): the same arguments give the same sequence, and the scene does
            not depend on the frame size.
        index: sequence index (names it and keys its random streams).
        on_frame: called after each frame is rendered (a progress display).

    Returns:
        Frames, depth, poses, objects, ground truth and detections (:class:`DriveSequence`).
    """
    cfg = as_driving_config(config)
    check_size(frames, height, width)
    layout = make_street(np.random.default_rng([seed, index, 0]), cfg, frames)
    K = kitti_intrinsics(height, width)
    renderer = _Renderer(layout, np.random.default_rng([seed, index, 3]), K, height, width)
    sensor = np.random.default_rng([seed, index, 4])
    T_w_map = invert_pose(layout.T_map_c[0])
    T_w_c = T_w_map @ layout.T_map_c
    T_w_c[0] = np.eye(4)  # exactly, not up to rounding

    images, depth, owners = (
        [],
        np.empty((frames, height, width), np.float32),
        np.empty((frames, height, width), np.int16),
    )
    alive = np.zeros((len(layout.movers), frames), bool)
    boxes = np.zeros((len(layout.movers), frames, 4), np.int64)
    for t in range(frames):
        image, depth[t], owners[t] = renderer.render(t)
        if cfg.pixel_noise > 0:
            image += sensor.standard_normal(image.shape, dtype=np.float32) * np.float32(cfg.pixel_noise)
        images.append(np.clip(image + 0.5, 0, 255).astype(np.uint8))
        boxes[:, t], alive[:, t] = _boxes_in_view(renderer.mover_boxes(t), K, layout.T_map_c[t], height, width)
        if on_frame is not None:
            on_frame()

    in_view = [_InView(m.category, alive[k], boxes[k]) for k, m in enumerate(layout.movers)]
    placement = _BlobPlacement(height, width, height / REFERENCE_HEIGHT, depth, T_w_c, K)
    detector = Detector(np.random.default_rng([seed, index, 1]), cfg.noise, placement)
    track_of: dict[int, int] = {}  # mover index -> track id
    gts, detections, detection_tracks, frame_boxes = [], [], [], []
    for t in range(frames):
        gt, found, frame_box = annotate_frame(cfg.noise, in_view, owners[t], t, track_of, detector)
        dets, tracks = as_detections(found, height, width)
        gts.append(gt)
        detections.append(dets)
        detection_tracks.append(tracks)
        frame_boxes.append(frame_box)
    objects = [
        ObjectTruth(track_of.get(k, 0), m.category, m.kind, m.size, T_w_map @ m.T_map_o)
        for k, m in enumerate(layout.movers)
    ]
    return DriveSequence(
        name=sequence_name(index),
        images=images,
        gt=gts,
        detections=detections,
        detection_tracks=detection_tracks,
        boxes=frame_boxes,
        depth=depth,
        K=K,
        T_w_c=T_w_c,
        objects=objects,
        object_map=owners,
    )

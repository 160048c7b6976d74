"""The street's textures: the road (asphalt, markings, kerbs, sidewalks), parking lots, facades,
poles and the sky, each a :class:`~vis_annotate.synth.driving.textures.Texture`."""

from __future__ import annotations

import numpy as np

from vis_annotate.synth.driving.road import CrossSection
from vis_annotate.synth.driving.textures import (
    Texture,
    clip_grey,
    jitter_colour,
    octaves,
    periodic_noise,
    round_up,
    texel_box,
    texel_grid,
)

__all__ = ["SKY_ELEVATION", "facade_texture", "lot_texture", "pole_texture", "road_texture", "sky_texture"]


def _asphalt(rng: np.random.Generator, shape: tuple[int, int], texel: float, base: float) -> np.ndarray:
    """Grey levels ``[rows, cols]`` of asphalt: grain, aggregate stones, patches and stains (``texel`` m)."""
    c = 0.02 / texel  # the layers are specified for 2 cm texels
    grain = periodic_noise(rng, shape, 0.6 * c)
    grey = base + 13 * grain + octaves(rng, shape, ((1.5 * c, 7.0), (6 * c, 5.0), (25 * c, 7.0), (80 * c, 6.0)))
    grey += np.where(grain > 2.0, 28.0, 0.0) - np.where(grain < -2.3, 18.0, 0.0)  # aggregate stones
    return grey


def road_texture(rng: np.random.Generator, section: CrossSection, period: float = 18.0) -> Texture:
    """The street between the building fronts: lanes, markings, parking strips, kerbs, sidewalks.

    Surface coordinates: ``(lateral + half_width, station)``; the tile spans the whole width and
    repeats every ``period`` m along the road (dashes 3 m every 9 m, parking bays every 6 m and
    paving slabs of 0.5 m all fit it).
    """
    width = 2 * section.half_width
    cols, rows = round_up(width / 0.02, 64), round_up(period / 0.02, 64)
    texel = (width / cols, period / rows)
    side = np.abs((np.arange(cols) + 0.5) * texel[0] - section.half_width)  # [cols] distance from the centre
    station = ((np.arange(rows) + 0.5) * texel[1])[:, None]  # [rows, 1]
    grey = _asphalt(rng, (rows, cols), texel[0], rng.uniform(88, 104))
    parking = (side >= section.road_edge) & (side < section.kerb)
    grey[:, parking] += rng.uniform(4, 10)

    paint = np.broadcast_to((np.abs(side - 0.12) < 0.06) | (np.abs(side - section.road_edge) < 0.08), grey.shape)
    lines = np.zeros(cols, bool)  # dashed lines between lanes of one direction
    for k in range(1, section.lanes):
        lines |= np.abs(side - k * section.lane_width) < 0.06
    paint = paint | (lines & (np.mod(station, 9.0) < 3.0)) | (parking & (np.mod(station + 0.05, 6.0) < 0.1))
    wear = np.clip(0.75 + 0.25 * periodic_noise(rng, (rows, cols), 4.0), 0, 1)
    grey = np.where(paint, grey + (215 - grey) * wear, grey)

    kerb = (side >= section.kerb) & (side < section.kerb + section.kerb_width)
    walk = side >= section.kerb + section.kerb_width
    fine = periodic_noise(rng, (rows, cols), 0.7)
    grey[:, kerb] = 150 + 8 * fine[:, kerb]
    across = side[walk] - section.kerb - section.kerb_width  # [n] from the kerb
    slab = (
        np.floor(across / 0.5) * np.sign(np.arange(cols)[walk] - cols / 2) * 12.9898 + np.floor(station / 0.5) * 78.233
    )
    shade = np.sin(slab) * 43758.5453  # a fixed pseudo-random brightness per slab
    joint = (np.mod(across, 0.5) < 0.012) | (np.mod(station, 0.5) < 0.012)
    grey[:, walk] = (
        rng.uniform(128, 150)
        + (shade - np.floor(shade) - 0.5) * 18
        + 9 * fine[:, walk]
        + octaves(rng, (rows, cols), ((3.0, 5.0), (30.0, 6.0)))[:, walk]
        - 45 * joint
    )
    tint = np.where(walk[:, None], [1.03, 1.0, 0.96], [1.0, 1.0, 1.03]).astype(np.float32)  # [cols, 3]
    return Texture(clip_grey(grey[..., None] * tint), texel)


def lot_texture(rng: np.random.Generator) -> Texture:
    """Ground beyond the street (side streets, yards): darker, worn asphalt, an 8 m tile."""
    n = 384
    grey = _asphalt(rng, (n, n), 8.0 / n, rng.uniform(70, 85))
    stains = octaves(rng, (n, n), ((40.0, 10.0),))
    tint = stains[..., None] * np.array([0.8, 1.0, 0.6], np.float32)
    return Texture(clip_grey(grey[..., None] + tint), (8.0 / n,) * 2)


_WALLS = ((196, 180, 150), (170, 160, 150), (210, 205, 190), (150, 120, 95), (185, 150, 120), (130, 135, 140))


def facade_texture(rng: np.random.Generator, bay: float, floor: float) -> Texture:
    """One window bay of a facade, ``bay`` m wide and ``floor`` m high, repeating in both directions.

    Surface coordinates ``(along the wall, down from the roof line)``: buildings are a whole number
    of floors high, so the windows line up with the ground. Walls are plaster or brick; windows
    have frames, glass with mullions and sills.
    """
    texel = 0.012
    cols, rows = round_up(bay / texel, 32), round_up(floor / texel, 32)
    tx = (bay / cols, floor / rows)
    s, t = texel_grid(rows, cols, tx)
    wall = jitter_colour(rng, _WALLS[rng.integers(len(_WALLS))], 12)
    image = np.broadcast_to(wall, (rows, cols, 3)).copy()
    if rng.random() < 0.4:  # brick: courses of 7.5 cm, bricks of 24 cm, staggered, mortar joints
        course = np.floor(t / 0.075)
        shift = np.mod(course, 2) * 0.12
        brick = np.floor((s + shift) / 0.24)
        shade = np.sin(brick * 12.9898 + course * 78.233) * 43758.5453
        image += ((shade - np.floor(shade) - 0.5) * 26)[..., None]
        mortar = (np.mod(t, 0.075) < 0.012) | (np.mod(s + shift, 0.24) < 0.012)
        image[mortar] = jitter_colour(rng, (175, 170, 160), 8)
    image += octaves(rng, (rows, cols), ((0.7, 7.0), (3.0, 6.0), (12.0, 5.0)))[..., None]
    image[t[:, 0] < 0.12] *= 0.85  # cornice band at each floor line

    width = bay * rng.uniform(0.35, 0.55)
    top, bottom = floor * rng.uniform(0.18, 0.28), floor - rng.uniform(0.8, 1.0)
    left, right = (bay - width) / 2, (bay + width) / 2
    frame = rng.uniform(0.05, 0.08)
    image[texel_box(s, t, left - frame, right + frame, top - frame, bottom + frame)] = jitter_colour(
        rng, (225, 225, 220) if rng.random() < 0.6 else (60, 55, 50), 6
    )
    glass = texel_box(s, t, left, right, top, bottom)
    sky = (t - top) / (bottom - top)  # reflections darken downwards (static, baked)
    pane = (
        np.array([60, 70, 85], np.float32)
        + (40 * (1 - sky))[..., None]
        + octaves(rng, (rows, cols), ((1.0, 6.0), (6.0, 10.0)))[..., None]
    )
    image[glass] = pane[glass]
    mullion = (np.abs(s - bay / 2) < 0.025) | (np.abs(t - (top + 0.3 * (bottom - top))) < 0.025)
    image[glass & mullion] = image[texel_box(s, t, left - frame, left, top, bottom)].mean(0)
    image[texel_box(s, t, left - 2 * frame, right + 2 * frame, bottom + frame, bottom + 2.2 * frame)] = 205
    image[texel_box(s, t, left, right, top, top + 0.04)] *= 0.6  # shadow of the lintel
    return Texture(clip_grey(image), tx)


def pole_texture(rng: np.random.Generator) -> Texture:
    """Painted metal of street-light poles: a 0.64 m x 1.28 m tile with streaks and rust spots."""
    rows, cols = 128, 64
    grey = rng.uniform(95, 140) + octaves(rng, (rows, cols), ((0.7, 6.0), (3.0, 6.0)))
    grey -= np.where(periodic_noise(rng, (rows, cols), 2.0) > 2.0, 30.0, 0.0)
    image = grey[..., None] * np.array([1.0, 1.0, 1.02], np.float32)
    return Texture(clip_grey(image), (0.01, 0.01))


SKY_ELEVATION = np.pi / 4  # the sky tile spans elevations -45..45 degrees


def sky_texture(rng: np.random.Generator) -> Texture:
    """The sky by direction: coordinates ``(azimuth, SKY_ELEVATION - elevation)`` in radians.

    A gradient from a pale horizon to blue above, with soft clouds; the tile wraps around in azimuth.
    """
    rows, cols = 256, 2048
    texel = (2 * np.pi / cols, 2 * SKY_ELEVATION / rows)
    elevation = SKY_ELEVATION - texel_grid(rows, cols, texel)[1]
    up = np.clip(elevation / 0.6, 0, 1)
    horizon, zenith = np.array([208, 214, 222], np.float32), np.array([95, 140, 200], np.float32)
    image = horizon + (zenith - horizon) * up[..., None]
    clouds = octaves(rng, (rows, cols), ((6.0, 0.5), (20.0, 1.0), (60.0, 1.0)))
    cover = np.clip((clouds - rng.uniform(0.0, 0.8)) * 0.8, 0, 1) * np.clip(elevation / 0.05, 0, 1)
    image += (np.array([238, 238, 240], np.float32) - image) * cover[..., None]
    return Texture(clip_grey(image), texel)

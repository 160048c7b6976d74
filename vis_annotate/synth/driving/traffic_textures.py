"""The traffic's textures: cars and pedestrians, a
:class:`~vis_annotate.synth.driving.textures.Texture` per face of their box."""

from __future__ import annotations

import numpy as np

from vis_annotate.synth.driving.textures import (
    Texture,
    clip_grey,
    jitter_colour,
    octaves,
    periodic_noise,
    texel_box,
    texel_grid,
)

__all__ = ["car_textures", "person_textures"]


_PAINTS = (
    (228, 228, 224),
    (232, 230, 226),
    (28, 28, 30),
    (38, 38, 42),
    (168, 170, 174),
    (120, 122, 126),
    (80, 82, 86),
    (150, 24, 22),
    (30, 52, 118),
    (22, 34, 70),
    (40, 80, 50),
    (200, 160, 40),
)


def car_textures(rng: np.random.Generator, size: tuple[float, float, float]) -> dict[str, Texture]:
    """Textures of a car's faces: ``side`` (x faces), ``front`` (+z), ``back`` (-z), ``top`` (-y).

    Args:
        size: ``(width, height, length)`` of the car's box, m.

    Face coordinates follow :mod:`~vis_annotate.synth.driving.world`: sides ``(z, y)`` from the back and the
    roof down, front and back ``(x, y)``, top ``(x, z)``.
    """
    w, h, length = size
    texel = 0.015
    paint = jitter_colour(rng, _PAINTS[rng.integers(len(_PAINTS))], 6)
    glass_colour = np.array([45, 52, 62], np.float32)

    def tile(width: float, height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
        """Painted tile, its coordinates, its fine noise (reused for glass and plates) and texel size."""
        cols, rows = max(2, round(width / texel)), max(2, round(height / texel))
        tx = (width / cols, height / rows)
        s, t = texel_grid(rows, cols, tx)
        fine = periodic_noise(rng, (rows, cols), 0.7)
        image = paint + (4 * fine + 5 * periodic_noise(rng, (rows, cols), 4.0))[..., None]
        return image, s, t, fine, tx

    def glass(image: np.ndarray, mask: np.ndarray, s: np.ndarray, t: np.ndarray, fine: np.ndarray) -> None:
        pane = glass_colour + (25 * np.sin(3 * s[mask] + 1.3 * t[mask]) + 6 * fine[mask])[:, None]
        image[mask] = pane

    textures = {}
    # Side: window band with pillars, door seams, wheels with rims, a dark sill.
    image, s, t, fine, tx = tile(length, h)
    glass(image, texel_box(s, t, 0.16 * length, 0.84 * length, 0.05 * h, 0.38 * h), s, t, fine)
    for pillar in (0.5, 0.52):
        image[texel_box(s, t, pillar * length, pillar * length + 0.06, 0.05 * h, 0.38 * h)] = paint
    for seam in (0.3, 0.52, 0.74):
        image[texel_box(s, t, seam * length, seam * length + 0.012, 0.38 * h, 0.85 * h)] *= 0.45
        image[texel_box(s, t, seam * length - 0.2, seam * length - 0.08, 0.47 * h, 0.5 * h)] *= 0.7  # handle
    image[t[:, 0] > 0.86 * h] *= 0.35
    radius = min(0.33, 0.3 * h)
    for centre in (0.18 * length, 0.82 * length):
        r = np.hypot(s - centre, t - (h - radius))
        image[r < radius + 0.05] *= 0.4  # wheel arch
        image[r < radius] = 28
        rim = r < 0.6 * radius
        spokes = np.cos(5 * np.arctan2(t - (h - radius), s - centre)) > 0.2
        image[rim] = np.where(spokes[rim][:, None], 150, 70)
    textures["side"] = Texture(clip_grey(image), tx, wrap=False)

    for name, light in (("front", (235, 232, 210)), ("back", (200, 30, 25))):
        image, s, t, fine, tx = tile(w, h)
        glass(image, texel_box(s, t, 0.08 * w, 0.92 * w, 0.05 * h, 0.38 * h), s, t, fine)
        for x0 in (0.06 * w, 0.74 * w):
            image[texel_box(s, t, x0, x0 + 0.2 * w, 0.48 * h, 0.58 * h)] = light
        if name == "front":
            grille = texel_box(s, t, 0.32 * w, 0.68 * w, 0.5 * h, 0.66 * h)
            image[grille] = np.where((np.mod(t, 0.04) < 0.015)[grille.nonzero()[0], 0][:, None], 20, 55)
        plate = texel_box(s, t, 0.38 * w, 0.62 * w, 0.7 * h, 0.78 * h)
        glyphs = (fine > 0.4) & texel_box(s, t, 0.4 * w, 0.6 * w, 0.715 * h, 0.765 * h)
        image[plate] = 225
        image[glyphs] = 30
        image[texel_box(s, t, 0.0, w, 0.8 * h, 0.88 * h)] *= 0.6  # bumper
        image[t[:, 0] > 0.88 * h] = 25
        textures[name] = Texture(clip_grey(image), tx, wrap=False)

    image, s, t, fine, tx = tile(w, length)
    glass(image, texel_box(s, t, 0.08 * w, 0.92 * w, 0.1 * length, 0.22 * length), s, t, fine)  # rear window
    glass(image, texel_box(s, t, 0.08 * w, 0.92 * w, 0.62 * length, 0.78 * length), s, t, fine)  # windscreen
    textures["top"] = Texture(clip_grey(image), tx, wrap=False)
    return textures


_SKIN = ((230, 190, 160), (200, 150, 115), (150, 105, 75), (95, 65, 45))


def person_textures(rng: np.random.Generator, size: tuple[float, float, float]) -> dict[str, Texture]:
    """Textures of a pedestrian's box: ``front`` (z faces), ``side`` (x faces), ``top`` (-y).

    Hair, face, torso, trousers with a gap between the legs (front and back), shoes; fabric grain.
    """
    w, h, length = size
    texel = 0.01
    hair = jitter_colour(rng, (60, 45, 30), 25)
    skin = jitter_colour(rng, _SKIN[rng.integers(len(_SKIN))], 8)
    shirt = rng.uniform(25, 230, 3).astype(np.float32)
    trousers = rng.uniform(20, 140, 3).astype(np.float32)
    textures = {}
    for name, width in (("front", w), ("side", length)):
        cols, rows = max(2, round(width / texel)), max(2, round(h / texel))
        tx = (width / cols, h / rows)
        s, t = texel_grid(rows, cols, tx)
        image = np.empty((rows, cols, 3), np.float32)
        image[:] = trousers
        image[(t < 0.52 * h)[:, 0]] = shirt
        image[(t < 0.14 * h)[:, 0]] = skin
        image[(t < 0.06 * h)[:, 0]] = hair
        head = np.abs(s - width / 2) < 0.32 * width
        image[(t < 0.14 * h) & ~head] = shirt * 0.3 + 120  # beside the head (a box is filled): a hood
        if name == "front":
            image[texel_box(s, t, 0.47 * width, 0.53 * width, 0.56 * h, h)] *= 0.55
            image[texel_box(s, t, 0, 0.14 * width, 0.16 * h, 0.5 * h)] *= 0.8  # arms
            image[texel_box(s, t, 0.86 * width, width, 0.16 * h, 0.5 * h)] *= 0.8
        image[(t > 0.96 * h)[:, 0]] = 35
        image += octaves(rng, (rows, cols), ((0.6, 8.0), (2.5, 6.0)))[..., None]
        textures[name] = Texture(clip_grey(image), tx, wrap=False)
    cols, rows = max(2, round(w / texel)), max(2, round(length / texel))
    top = np.broadcast_to(hair, (rows, cols, 3)) + octaves(rng, (rows, cols), ((0.6, 8.0),))[..., None]
    textures["top"] = Texture(clip_grey(top), (w / cols, length / rows), wrap=False)
    return textures

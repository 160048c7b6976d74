"""The textures of the driving scenes: their filtered lookup, and what painting a tile takes.

The tiles themselves: the street's (road, parking lots, facades, poles, sky) in
:mod:`~vis_annotate.synth.driving.street_textures`, the traffic's (cars, pedestrians) in
:mod:`~vis_annotate.synth.driving.traffic_textures`.

A :class:`Texture` is an image tile laid on a surface at a fixed size in metres per texel, with a mip
pyramid. A :class:`TextureAtlas` of a scene's textures is sampled at surface coordinates (m) with
the footprint of each pixel on the surface (the screen-space derivatives of the coordinates, as a
GPU does): a level of detail from the minor axis of the footprint and a few taps along its major
axis (anisotropic filtering), blended trilinearly between levels. So appearance is a fixed
function of the surface point and the footprint: it moves with the geometry, with detail down to
about a centimetre close up and no aliasing shimmer far away. Periodic tiles (road, facades, sky)
wrap; object tiles clamp.

Colours are float32 RGB in grey levels (0..255). Lighting is not in the tiles: the renderer
multiplies a fixed factor per surface and face (Lambertian, view-independent).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = [
    "Texture",
    "TextureAtlas",
    "clip_grey",
    "jitter_colour",
    "octaves",
    "periodic_noise",
    "round_up",
    "texel_box",
    "texel_grid",
]

TAPS = 4  # most taps along the major axis of a pixel's footprint
_REMAP_COLS = 4096  # cv2.remap wants maps narrower than 2^15


def round_up(n: float, multiple: int) -> int:
    """``n`` rounded up to a positive multiple of ``multiple``."""
    return max(multiple, int(np.ceil(n / multiple)) * multiple)


def periodic_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """Gaussian-smoothed white noise of unit std that tiles seamlessly, float32 ``[h, w]``.

    Coarse noise (``sigma`` >= 4 px) is smoothed on a grid 2^k times coarser and upsampled, so its
    cost does not grow with ``sigma``; ``h`` and ``w`` must then be multiples of 2^k.
    """
    h, w = shape
    k = 1
    while sigma / (2 * k) >= 2 and h % (2 * k) == 0 and w % (2 * k) == 0:
        k *= 2
    noise = rng.standard_normal((h // k, w // k), dtype=np.float32)
    s = sigma / k
    pad = int(np.ceil(4 * s)) + 2
    tiled = np.pad(noise, pad, mode="wrap")
    smooth = cv2.GaussianBlur(tiled, (0, 0), s)
    if k > 1:
        smooth = cv2.resize(smooth, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
        # resize puts output pixel i at input (i + 0.5) / k - 0.5: crop the padding's share.
        smooth = smooth[pad * k : pad * k + h, pad * k : pad * k + w]
    else:
        smooth = smooth[pad:-pad, pad:-pad]
    return smooth / max(float(smooth.std()), 1e-6)


def octaves(rng: np.random.Generator, shape: tuple[int, int], layers: tuple[tuple[float, float], ...]) -> np.ndarray:
    """Sum of :func:`periodic_noise` layers ``(sigma px, amplitude)``, float32 ``[h, w]``."""
    out = np.zeros(shape, np.float32)
    for sigma, amplitude in layers:
        out += amplitude * periodic_noise(rng, shape, sigma)
    return out


def _remap(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples ``[n, 3]`` of ``image`` at texel positions ``x``, ``y`` (float32, ``n`` values each)."""
    n = x.size
    rows = -(-n // _REMAP_COLS)
    maps = np.zeros((2, rows * _REMAP_COLS), np.float32)
    maps[0, :n], maps[1, :n] = x.ravel(), y.ravel()
    maps = maps.reshape(2, rows, _REMAP_COLS)
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)[:n]


class Texture:
    """An RGB tile on a surface, with its mip pyramid.

    Texel ``(row i, column j)`` covers surface coordinates ``[j sx, (j + 1) sx) x [i sy, (i + 1) sy)``;
    level L is the tile blurred and halved L times (``cv2.pyrDown``, which keeps the even texels:
    texel i of level L sits on texel ``2^L i`` of level 0).

    Args:
        image: ``[h, w, 3]`` float32 RGB, 0..255; a periodic tile needs ``h`` and ``w`` divisible
            by 2 as often as it has levels (use multiples of 32 or 64).
        texel: ``(sx, sy)`` size of a texel along the surface's first and second coordinate, m.
        wrap: the tile repeats (else its border texels extend).
    """

    def __init__(self, image: np.ndarray, texel: tuple[float, float], wrap: bool = True):
        self.texel = np.asarray(texel, np.float64)
        self.wrap = wrap
        levels = [np.ascontiguousarray(image, np.float32)]
        while min(levels[-1].shape[:2]) >= 16 and not (wrap and any(n % 2 for n in levels[-1].shape[:2])):
            pad = cv2.copyMakeBorder(levels[-1], 4, 4, 4, 4, cv2.BORDER_WRAP if wrap else cv2.BORDER_REFLECT_101)
            levels.append(cv2.pyrDown(pad)[2:-2, 2:-2])
        self.levels = levels


class TextureAtlas:
    """The textures of a scene, each mip level packed into one image, and their filtered lookup.

    Every tile sits in the level's atlas with a border of ``BORDER`` texels (wrapped or repeated),
    wide enough for the bilinear taps around a point that lies in the tile, so that samples never mix
    tiles and one ``cv2.remap`` per (level, tap count) samples all the surfaces of a frame.

    Args:
        textures: the textures; a pixel names its texture by the index in this list.
    """

    BORDER = 4  # texels: taps reach 3 texels (of their level) beyond a point, bilinear sampling one more

    def __init__(self, textures: list[Texture]):
        self.scale = np.array([1.0 / t.texel for t in textures], np.float32).T  # [2, n] texels per m
        self.top = np.array([len(t.levels) - 1 for t in textures], np.float32)  # the coarsest level
        self.wrap = np.array([t.wrap for t in textures], np.int16)
        levels = int(self.top.max()) + 1
        self.origin = np.zeros((levels, 2, len(textures)), np.float32)  # (x, y) of texel (0, 0) of each tile
        self.size = np.ones((levels, 2, len(textures)), np.float32)  # (w, h) of each tile
        self.atlases = []
        b = self.BORDER
        for level in range(levels):
            tiles = [(k, t.levels[level]) for k, t in enumerate(textures) if level <= self.top[k]]
            width = max(2048, max(tile.shape[1] + 2 * b for _, tile in tiles))
            x = y = shelf = 0
            placed = []
            for k, tile in sorted(tiles, key=lambda kt: -kt[1].shape[0]):  # shelves of similar height
                h, w = tile.shape[:2]
                if x + w + 2 * b > width:
                    x, y, shelf = 0, y + shelf, 0
                placed.append((k, tile, x, y))
                x, shelf = x + w + 2 * b, max(shelf, h + 2 * b)
            atlas = np.zeros((y + shelf, width, 3), np.float32)
            for k, tile, x, y in placed:
                h, w = tile.shape[:2]
                border = cv2.BORDER_WRAP if textures[k].wrap else cv2.BORDER_REPLICATE
                atlas[y : y + h + 2 * b, x : x + w + 2 * b] = cv2.copyMakeBorder(tile, b, b, b, b, border)
                self.origin[level, :, k] = x + b, y + b
                self.size[level, :, k] = w, h
            self.atlases.append(atlas)

    def sample(self, texture: np.ndarray, coords: np.ndarray, du: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """Filtered colours at surface points.

        Args:
            texture: ``[n]`` int texture index of each point.
            coords: ``[2, n]`` float32 surface coordinates, m.
            du, dv: ``[2, n]`` float32 change of the coordinates from one pixel to the next along the
                image row and column (m per pixel): the pixel's footprint.

        Returns:
            ``[n, 3]`` float32 RGB.
        """
        scale = self.scale[:, texture]
        x, y = coords * scale - np.float32(0.5)  # texel centres at integers
        du, dv = du * scale, dv * scale
        square_u, square_v = du[0] * du[0] + du[1] * du[1], dv[0] * dv[0] + dv[1] * dv[1]
        longer, shorter = np.maximum(square_u, square_v), np.minimum(square_u, square_v)  # squared lengths
        # Taps along the major axis: 1, 2 or 4, enough for the footprint's elongation (up to TAPS).
        elongation = longer / np.maximum(shorter, np.float32(1e-12))
        taps = np.where(elongation > 9, np.int16(TAPS), np.where(elongation > 2.25, np.int16(2), np.int16(1)))
        level = np.float32(0.5) * np.log2(np.maximum(np.maximum(shorter, longer / (taps * taps)), np.float32(1)))
        level = np.minimum(level, self.top[texture])
        base = level.astype(np.int16)  # level >= 0: truncation is floor
        # Taps span the footprint's major axis: taps texels of their level at most (less than the footprint
        # only where the level is capped by the tile's size), so that the tile's border holds them.
        spread = np.minimum(np.float32(1), taps * np.exp2(level) / np.sqrt(np.maximum(longer, np.float32(1e-12))))
        group = (base * (TAPS + 1) + taps) * 2 + self.wrap[texture]
        # Sort the points by group once, so that each group is a slice.
        order = np.argsort(group, kind="stable")  # int16: a radix sort
        ordered = group[order]
        x, y, level, texture, spread = x[order], y[order], level[order], texture[order], spread[order]
        major = np.where((square_u >= square_v)[order], du[:, order], dv[:, order]) * spread
        bounds = np.concatenate([[0], np.flatnonzero(ordered[1:] != ordered[:-1]) + 1, [len(x)]])
        colours = np.empty((len(x), 3), np.float32)
        last = len(self.atlases) - 1
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
            (L, k), wrap = divmod(int(ordered[a]) // 2, TAPS + 1), bool(ordered[a] % 2)
            tex, s = texture[a:b], np.float32(0.5**L)
            # The point on its tile at level L (wrapped or clamped once; its taps stay in the border) ...
            px, py, w, h = x[a:b] * s, y[a:b] * s, self.size[L, 0, tex], self.size[L, 1, tex]
            if wrap:
                px -= np.floor(px / w) * w
                py -= np.floor(py / h) * h
            else:
                px, py = np.minimum(np.maximum(px, 0), w - 1), np.minimum(np.maximum(py, 0), h - 1)
            offsets = ((np.arange(k) + 0.5) / k - 0.5).astype(np.float32)[:, None] * s
            ox, oy = offsets * major[0, a:b], offsets * major[1, a:b]  # [k, m]
            # ... and on level L + 1 (which halves the tile); textures at their top have weight 0 there.
            colour = []
            for lev, f in ((L, np.float32(1)), (min(L + 1, last), np.float32(0.5 if L < last else 1))):
                X = (px * f + self.origin[lev, 0, tex]) + ox * f
                Y = (py * f + self.origin[lev, 1, tex]) + oy * f
                colour.append(_remap(self.atlases[lev], X, Y).reshape(k, -1, 3).sum(0))
            fine, coarse = colour
            fine += (coarse - fine) * (level[a:b] - np.float32(L))[:, None]
            colours[a:b] = fine * np.float32(1 / k) if k > 1 else fine
        out = np.empty_like(colours)
        out[order] = colours
        return out


# --------------------------------------------------------------------------- painting tiles


def texel_grid(rows: int, cols: int, texel: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Surface coordinates ``s``, ``t`` (``[rows, cols]`` each, m) of the texel centres."""
    s = (np.arange(cols) + 0.5) * texel[0]
    t = (np.arange(rows) + 0.5) * texel[1]
    return np.broadcast_to(s[None], (rows, cols)), np.broadcast_to(t[:, None], (rows, cols))


def texel_box(s: np.ndarray, t: np.ndarray, s0: float, s1: float, t0: float, t1: float) -> np.ndarray:
    """``[rows, cols]`` bool: texels with ``s0 <= s < s1`` and ``t0 <= t < t1``."""
    return (s >= s0) & (s < s1) & (t >= t0) & (t < t1)


def jitter_colour(rng: np.random.Generator, base: tuple[float, float, float], spread: float) -> np.ndarray:
    """``[3]`` a colour near ``base`` (brightness and hue jittered by ``spread`` grey levels)."""
    return np.asarray(base, np.float32) + rng.normal(0, spread) + rng.normal(0, spread / 3, 3).astype(np.float32)


def clip_grey(image: np.ndarray) -> np.ndarray:
    """``image`` clipped to grey levels 0..255, float32."""
    return np.clip(image, 0, 255).astype(np.float32)

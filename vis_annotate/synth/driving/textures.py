"""Procedural textures of the driving scenes and their filtered lookup.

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

from vis_annotate.synth.driving.road import CrossSection

__all__ = [
    "Texture",
    "TextureAtlas",
    "car_textures",
    "facade_texture",
    "lot_texture",
    "periodic_noise",
    "person_textures",
    "pole_texture",
    "road_texture",
    "sky_texture",
]

TAPS = 4  # most taps along the major axis of a pixel's footprint
_REMAP_COLS = 4096  # cv2.remap wants maps narrower than 2^15


def _up(n: float, multiple: int) -> int:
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


def _octaves(rng: np.random.Generator, shape: tuple[int, int], layers: tuple[tuple[float, float], ...]) -> np.ndarray:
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


# --------------------------------------------------------------------------- tiles


def _grid(rows: int, cols: int, texel: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Surface coordinates ``s``, ``t`` (``[rows, cols]`` each, m) of the texel centres."""
    s = (np.arange(cols) + 0.5) * texel[0]
    t = (np.arange(rows) + 0.5) * texel[1]
    return np.broadcast_to(s[None], (rows, cols)), np.broadcast_to(t[:, None], (rows, cols))


def _box(s: np.ndarray, t: np.ndarray, s0: float, s1: float, t0: float, t1: float) -> np.ndarray:
    """``[rows, cols]`` bool: texels with ``s0 <= s < s1`` and ``t0 <= t < t1``."""
    return (s >= s0) & (s < s1) & (t >= t0) & (t < t1)


def _colour(rng: np.random.Generator, base: tuple[float, float, float], spread: float) -> np.ndarray:
    """``[3]`` a colour near ``base`` (brightness and hue jittered by ``spread`` grey levels)."""
    return np.asarray(base, np.float32) + rng.normal(0, spread) + rng.normal(0, spread / 3, 3).astype(np.float32)


def _finish(image: np.ndarray) -> np.ndarray:
    return np.clip(image, 0, 255).astype(np.float32)


def _asphalt(rng: np.random.Generator, shape: tuple[int, int], texel: float, base: float) -> np.ndarray:
    """Grey levels ``[rows, cols]`` of asphalt: grain, aggregate stones, patches and stains (``texel`` m)."""
    c = 0.02 / texel  # the layers are specified for 2 cm texels
    grain = periodic_noise(rng, shape, 0.6 * c)
    grey = base + 13 * grain + _octaves(rng, shape, ((1.5 * c, 7.0), (6 * c, 5.0), (25 * c, 7.0), (80 * c, 6.0)))
    grey += np.where(grain > 2.0, 28.0, 0.0) - np.where(grain < -2.3, 18.0, 0.0)  # aggregate stones
    return grey


def road_texture(rng: np.random.Generator, section: CrossSection, period: float = 18.0) -> Texture:
    """The street between the building fronts: lanes, markings, parking strips, kerbs, sidewalks.

    Surface coordinates: ``(lateral + half_width, station)``; the tile spans the whole width and
    repeats every ``period`` m along the road (dashes 3 m every 9 m, parking bays every 6 m and
    paving slabs of 0.5 m all fit it).
    """
    width = 2 * section.half_width
    cols, rows = _up(width / 0.02, 64), _up(period / 0.02, 64)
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
        + _octaves(rng, (rows, cols), ((3.0, 5.0), (30.0, 6.0)))[:, walk]
        - 45 * joint
    )
    tint = np.where(walk[:, None], [1.03, 1.0, 0.96], [1.0, 1.0, 1.03]).astype(np.float32)  # [cols, 3]
    return Texture(_finish(grey[..., None] * tint), texel)


def lot_texture(rng: np.random.Generator) -> Texture:
    """Ground beyond the street (side streets, yards): darker, worn asphalt, an 8 m tile."""
    n = 384
    grey = _asphalt(rng, (n, n), 8.0 / n, rng.uniform(70, 85))
    stains = _octaves(rng, (n, n), ((40.0, 10.0),))
    return Texture(_finish(grey[..., None] + stains[..., None] * np.array([0.8, 1.0, 0.6], np.float32)), (8.0 / n,) * 2)


_WALLS = ((196, 180, 150), (170, 160, 150), (210, 205, 190), (150, 120, 95), (185, 150, 120), (130, 135, 140))


def facade_texture(rng: np.random.Generator, bay: float, floor: float) -> Texture:
    """One window bay of a facade, ``bay`` m wide and ``floor`` m high, repeating in both directions.

    Surface coordinates ``(along the wall, down from the roof line)``: buildings are a whole number
    of floors high, so the windows line up with the ground. Walls are plaster or brick; windows
    have frames, glass with mullions and sills.
    """
    texel = 0.012
    cols, rows = _up(bay / texel, 32), _up(floor / texel, 32)
    tx = (bay / cols, floor / rows)
    s, t = _grid(rows, cols, tx)
    wall = _colour(rng, _WALLS[rng.integers(len(_WALLS))], 12)
    image = np.broadcast_to(wall, (rows, cols, 3)).copy()
    if rng.random() < 0.4:  # brick: courses of 7.5 cm, bricks of 24 cm, staggered, mortar joints
        course = np.floor(t / 0.075)
        shift = np.mod(course, 2) * 0.12
        brick = np.floor((s + shift) / 0.24)
        shade = np.sin(brick * 12.9898 + course * 78.233) * 43758.5453
        image += ((shade - np.floor(shade) - 0.5) * 26)[..., None]
        mortar = (np.mod(t, 0.075) < 0.012) | (np.mod(s + shift, 0.24) < 0.012)
        image[mortar] = _colour(rng, (175, 170, 160), 8)
    image += _octaves(rng, (rows, cols), ((0.7, 7.0), (3.0, 6.0), (12.0, 5.0)))[..., None]
    image[t[:, 0] < 0.12] *= 0.85  # cornice band at each floor line

    width = bay * rng.uniform(0.35, 0.55)
    top, bottom = floor * rng.uniform(0.18, 0.28), floor - rng.uniform(0.8, 1.0)
    left, right = (bay - width) / 2, (bay + width) / 2
    frame = rng.uniform(0.05, 0.08)
    image[_box(s, t, left - frame, right + frame, top - frame, bottom + frame)] = _colour(
        rng, (225, 225, 220) if rng.random() < 0.6 else (60, 55, 50), 6
    )
    glass = _box(s, t, left, right, top, bottom)
    sky = (t - top) / (bottom - top)  # reflections darken downwards (static, baked)
    pane = (
        np.array([60, 70, 85], np.float32)
        + (40 * (1 - sky))[..., None]
        + _octaves(rng, (rows, cols), ((1.0, 6.0), (6.0, 10.0)))[..., None]
    )
    image[glass] = pane[glass]
    mullion = (np.abs(s - bay / 2) < 0.025) | (np.abs(t - (top + 0.3 * (bottom - top))) < 0.025)
    image[glass & mullion] = image[_box(s, t, left - frame, left, top, bottom)].mean(0)
    image[_box(s, t, left - 2 * frame, right + 2 * frame, bottom + frame, bottom + 2.2 * frame)] = 205
    image[_box(s, t, left, right, top, top + 0.04)] *= 0.6  # shadow of the lintel
    return Texture(_finish(image), tx)


def pole_texture(rng: np.random.Generator) -> Texture:
    """Painted metal of street-light poles: a 0.64 m x 1.28 m tile with streaks and rust spots."""
    rows, cols = 128, 64
    grey = rng.uniform(95, 140) + _octaves(rng, (rows, cols), ((0.7, 6.0), (3.0, 6.0)))
    grey -= np.where(periodic_noise(rng, (rows, cols), 2.0) > 2.0, 30.0, 0.0)
    image = grey[..., None] * np.array([1.0, 1.0, 1.02], np.float32)
    return Texture(_finish(image), (0.01, 0.01))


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
    paint = _colour(rng, _PAINTS[rng.integers(len(_PAINTS))], 6)
    glass_colour = np.array([45, 52, 62], np.float32)

    def tile(width: float, height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
        """Painted tile, its coordinates, its fine noise (reused for glass and plates) and texel size."""
        cols, rows = max(2, round(width / texel)), max(2, round(height / texel))
        tx = (width / cols, height / rows)
        s, t = _grid(rows, cols, tx)
        fine = periodic_noise(rng, (rows, cols), 0.7)
        image = paint + (4 * fine + 5 * periodic_noise(rng, (rows, cols), 4.0))[..., None]
        return image, s, t, fine, tx

    def glass(image: np.ndarray, mask: np.ndarray, s: np.ndarray, t: np.ndarray, fine: np.ndarray) -> None:
        pane = glass_colour + (25 * np.sin(3 * s[mask] + 1.3 * t[mask]) + 6 * fine[mask])[:, None]
        image[mask] = pane

    textures = {}
    # Side: window band with pillars, door seams, wheels with rims, a dark sill.
    image, s, t, fine, tx = tile(length, h)
    glass(image, _box(s, t, 0.16 * length, 0.84 * length, 0.05 * h, 0.38 * h), s, t, fine)
    for pillar in (0.5, 0.52):
        image[_box(s, t, pillar * length, pillar * length + 0.06, 0.05 * h, 0.38 * h)] = paint
    for seam in (0.3, 0.52, 0.74):
        image[_box(s, t, seam * length, seam * length + 0.012, 0.38 * h, 0.85 * h)] *= 0.45
        image[_box(s, t, seam * length - 0.2, seam * length - 0.08, 0.47 * h, 0.5 * h)] *= 0.7  # handle
    image[t[:, 0] > 0.86 * h] *= 0.35
    radius = min(0.33, 0.3 * h)
    for centre in (0.18 * length, 0.82 * length):
        r = np.hypot(s - centre, t - (h - radius))
        image[r < radius + 0.05] *= 0.4  # wheel arch
        image[r < radius] = 28
        rim = r < 0.6 * radius
        spokes = np.cos(5 * np.arctan2(t - (h - radius), s - centre)) > 0.2
        image[rim] = np.where(spokes[rim][:, None], 150, 70)
    textures["side"] = Texture(_finish(image), tx, wrap=False)

    for name, light in (("front", (235, 232, 210)), ("back", (200, 30, 25))):
        image, s, t, fine, tx = tile(w, h)
        glass(image, _box(s, t, 0.08 * w, 0.92 * w, 0.05 * h, 0.38 * h), s, t, fine)
        for x0 in (0.06 * w, 0.74 * w):
            image[_box(s, t, x0, x0 + 0.2 * w, 0.48 * h, 0.58 * h)] = light
        if name == "front":
            grille = _box(s, t, 0.32 * w, 0.68 * w, 0.5 * h, 0.66 * h)
            image[grille] = np.where((np.mod(t, 0.04) < 0.015)[grille.nonzero()[0], 0][:, None], 20, 55)
        plate = _box(s, t, 0.38 * w, 0.62 * w, 0.7 * h, 0.78 * h)
        glyphs = (fine > 0.4) & _box(s, t, 0.4 * w, 0.6 * w, 0.715 * h, 0.765 * h)
        image[plate] = 225
        image[glyphs] = 30
        image[_box(s, t, 0.0, w, 0.8 * h, 0.88 * h)] *= 0.6  # bumper
        image[t[:, 0] > 0.88 * h] = 25
        textures[name] = Texture(_finish(image), tx, wrap=False)

    image, s, t, fine, tx = tile(w, length)
    glass(image, _box(s, t, 0.08 * w, 0.92 * w, 0.1 * length, 0.22 * length), s, t, fine)  # rear window
    glass(image, _box(s, t, 0.08 * w, 0.92 * w, 0.62 * length, 0.78 * length), s, t, fine)  # windscreen
    textures["top"] = Texture(_finish(image), tx, wrap=False)
    return textures


_SKIN = ((230, 190, 160), (200, 150, 115), (150, 105, 75), (95, 65, 45))


def person_textures(rng: np.random.Generator, size: tuple[float, float, float]) -> dict[str, Texture]:
    """Textures of a pedestrian's box: ``front`` (z faces), ``side`` (x faces), ``top`` (-y).

    Hair, face, torso, trousers with a gap between the legs (front and back), shoes; fabric grain.
    """
    w, h, length = size
    texel = 0.01
    hair = _colour(rng, (60, 45, 30), 25)
    skin = _colour(rng, _SKIN[rng.integers(len(_SKIN))], 8)
    shirt = rng.uniform(25, 230, 3).astype(np.float32)
    trousers = rng.uniform(20, 140, 3).astype(np.float32)
    textures = {}
    for name, width in (("front", w), ("side", length)):
        cols, rows = max(2, round(width / texel)), max(2, round(h / texel))
        tx = (width / cols, h / rows)
        s, t = _grid(rows, cols, tx)
        image = np.empty((rows, cols, 3), np.float32)
        image[:] = trousers
        image[(t < 0.52 * h)[:, 0]] = shirt
        image[(t < 0.14 * h)[:, 0]] = skin
        image[(t < 0.06 * h)[:, 0]] = hair
        head = np.abs(s - width / 2) < 0.32 * width
        image[(t < 0.14 * h) & ~head] = shirt * 0.3 + 120  # beside the head (a box is filled): a hood
        if name == "front":
            image[_box(s, t, 0.47 * width, 0.53 * width, 0.56 * h, h)] *= 0.55
            image[_box(s, t, 0, 0.14 * width, 0.16 * h, 0.5 * h)] *= 0.8  # arms
            image[_box(s, t, 0.86 * width, width, 0.16 * h, 0.5 * h)] *= 0.8
        image[(t > 0.96 * h)[:, 0]] = 35
        image += _octaves(rng, (rows, cols), ((0.6, 8.0), (2.5, 6.0)))[..., None]
        textures[name] = Texture(_finish(image), tx, wrap=False)
    cols, rows = max(2, round(w / texel)), max(2, round(length / texel))
    top = np.broadcast_to(hair, (rows, cols, 3)) + _octaves(rng, (rows, cols), ((0.6, 8.0),))[..., None]
    textures["top"] = Texture(_finish(top), (w / cols, length / rows), wrap=False)
    return textures


SKY_ELEVATION = np.pi / 4  # the sky tile spans elevations -45..45 degrees


def sky_texture(rng: np.random.Generator) -> Texture:
    """The sky by direction: coordinates ``(azimuth, SKY_ELEVATION - elevation)`` in radians.

    A gradient from a pale horizon to blue above, with soft clouds; the tile wraps around in azimuth.
    """
    rows, cols = 256, 2048
    texel = (2 * np.pi / cols, 2 * SKY_ELEVATION / rows)
    elevation = SKY_ELEVATION - _grid(rows, cols, texel)[1]
    up = np.clip(elevation / 0.6, 0, 1)
    horizon, zenith = np.array([208, 214, 222], np.float32), np.array([95, 140, 200], np.float32)
    image = horizon + (zenith - horizon) * up[..., None]
    clouds = _octaves(rng, (rows, cols), ((6.0, 0.5), (20.0, 1.0), (60.0, 1.0)))
    cover = np.clip((clouds - rng.uniform(0.0, 0.8)) * 0.8, 0, 1) * np.clip(elevation / 0.05, 0, 1)
    image += (np.array([238, 238, 240], np.float32) - image) * cover[..., None]
    return Texture(_finish(image), texel)

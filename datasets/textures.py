"""Procedural surface colours of the synthetic world, evaluated at surface coordinates (u, v) in metres.

The true colour of any surface point is `surface_albedo(material, object, u, v)`: the simulated camera images
it (uniform diffuse light, so image colour = albedo) and the mesh faces carry it at their centroids. Textures
have edges (tiles, grout, posters, books) and fine structure, so images are not flat colour.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Material(IntEnum):
    WALL = 0
    FLOOR = 1
    CEILING = 2
    CONCRETE = 3
    WOOD = 4
    METAL = 5
    BOOKS = 6
    DOOR = 7
    POSTER = 8
    BOX = 9
    BOARD = 10  # calibration target: looked up in its board image
    BOARD_BACK = 11


# LiDAR reflectivity (0-255 calibrated scale) per material.
REFLECTIVITY = np.array([120, 60, 140, 80, 50, 200, 70, 55, 90, 75, 160, 40], dtype=np.uint8)

def _hash(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray | int) -> np.ndarray:
    """Deterministic pseudo-random float32 in [0, 1) per integer lattice point (32-bit integer hash, wrapping)."""
    with np.errstate(over="ignore"):
        x = (np.asarray(ix).astype(np.int64) + np.asarray(seed).astype(np.int64) * 7919).astype(np.uint32)
        h = x * np.uint32(0x9E3779B1) ^ np.asarray(iy).astype(np.int64).astype(np.uint32) * np.uint32(0x85EBCA77)
        h ^= h >> np.uint32(15)
        h *= np.uint32(0x2C1B3C6D)
        h ^= h >> np.uint32(12)
        h *= np.uint32(0x297A2D39)
        h ^= h >> np.uint32(15)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def value_noise(u: np.ndarray, v: np.ndarray, cell_m: float, seed: np.ndarray | int) -> np.ndarray:
    """Smooth noise in [0, 1) with features of about `cell_m` metres (float32)."""
    x = (np.asarray(u) / cell_m).astype(np.float32)
    y = (np.asarray(v) / cell_m).astype(np.float32)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    ix = x0.astype(np.int64) + np.asarray(seed).astype(np.int64) * 7919
    iy = y0.astype(np.int64)
    a = _hash(ix, iy, 0)
    b = _hash(ix + 1, iy, 0)
    c = _hash(ix, iy + 1, 0)
    d = _hash(ix + 1, iy + 1, 0)
    return a + (b - a) * sx + (c - a + (a - b - c + d) * sx) * sy


def texel_noise(u: np.ndarray, v: np.ndarray, cell_m: float, seed: np.ndarray | int) -> np.ndarray:
    """Blocky white noise in [0, 1): one random value per `cell_m` square (paint grain, speckle)."""
    return _hash(np.floor(np.asarray(u) / cell_m).astype(np.int64), np.floor(np.asarray(v) / cell_m).astype(np.int64), seed)


def fbm(u: np.ndarray, v: np.ndarray, cell_m: float, seed: np.ndarray | int, octaves: int = 3) -> np.ndarray:
    """Fractal noise in about [0, 1): octaves of value noise, each half the size and weight."""
    total = np.zeros(np.shape(u), dtype=np.float32)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        total += amp * value_noise(u, v, cell_m / (2**k), np.asarray(seed) * 7 + k)
        norm += amp
        amp *= 0.5
    return total / norm


def _mix(c0: tuple[float, float, float], c1: tuple[float, float, float], t: np.ndarray) -> np.ndarray:
    a, b = np.asarray(c0, np.float32), np.asarray(c1, np.float32)
    return a + (b - a) * np.asarray(t, np.float32)[:, None]


def _palette(seed: np.ndarray, salt: int) -> np.ndarray:
    """A saturated colour per seed, (N, 3) in [0, 1]."""
    h = _hash(seed, np.full_like(seed, salt), 11) * 6.0
    s = 0.45 + 0.4 * _hash(seed, np.full_like(seed, salt), 12)
    val = 0.45 + 0.45 * _hash(seed, np.full_like(seed, salt), 13)
    i = np.floor(h).astype(int) % 6
    f = h - np.floor(h)
    p, q, t = val * (1 - s), val * (1 - s * f), val * (1 - s * (1 - f))
    r = np.choose(i, [val, q, p, p, t, val])
    g = np.choose(i, [t, val, val, q, p, p])
    b = np.choose(i, [p, p, t, val, val, q])
    return np.stack([r, g, b], 1)


def _wall(u, v, obj):
    n = 0.7 * value_noise(u, v, 0.6, obj) + 0.3 * value_noise(u, v, 0.15, obj + 1)
    grain = texel_noise(u, v, 0.003, obj + 101)
    base = _mix((0.80, 0.77, 0.70), (0.88, 0.86, 0.80), n)
    return base * (0.965 + 0.05 * grain)[:, None]


def _floor(u, v, obj):
    tile = 0.6
    iu, iv = np.floor(u / tile), np.floor(v / tile)
    shade = _hash(iu, iv, obj + 3)
    speck = texel_noise(u, v, 0.006, obj + 5)
    base = _mix((0.42, 0.40, 0.38), (0.62, 0.60, 0.56), 0.7 * shade + 0.3 * speck)
    grout = (np.minimum(u / tile - iu, v / tile - iv) * tile) < 0.006
    base[grout] = (0.18, 0.17, 0.16)
    return base


def _ceiling(u, v, obj):
    panel = 0.6
    fu, fv = np.mod(u, panel), np.mod(v, panel)
    frame = (np.minimum(fu, fv) < 0.02)
    pores = texel_noise(u, v, 0.005, obj + 7)
    base = _mix((0.86, 0.86, 0.84), (0.95, 0.95, 0.93), pores)
    base[frame] = (0.70, 0.70, 0.72)
    return base


def _concrete(u, v, obj):
    n = fbm(u, v, 0.3, obj + 9, 3)
    return _mix((0.45, 0.45, 0.46), (0.70, 0.70, 0.69), 0.85 * n + 0.15 * texel_noise(u, v, 0.004, obj + 10))


def _wood(u, v, obj):
    warp = fbm(u, v, 0.25, obj + 13, 2)
    ring = 0.5 + 0.5 * np.sin(2 * np.pi * (v * 9.0 + 3.0 * warp))
    return _mix((0.45, 0.28, 0.14), (0.70, 0.50, 0.30), 0.7 * ring + 0.3 * warp)


def _metal(u, v, obj):
    brushed = value_noise(u * 20.0, v, 0.02, obj + 17)
    return _mix((0.40, 0.45, 0.52), (0.55, 0.60, 0.66), brushed)


def _books(u, v, obj):
    # Spines of random width (2-6 cm): stripes along u, each its own colour; dark gap between shelf levels.
    k = np.floor(u / 0.04 + 0.5 * value_noise(u, np.zeros_like(u), 0.04, obj + 19))
    col = _palette(k.astype(np.int64) + obj.astype(np.int64) * 1000, 1)
    level = np.mod(v, 0.4)
    col[level < 0.03] = (0.12, 0.12, 0.13)
    title = (np.abs(np.mod(v, 0.4) - 0.22) < 0.015) & (np.mod(u, 0.04) > 0.01)
    col[title] = col[title] * 0.35 + 0.6
    return col


def _door(u, v, obj):
    wood = _wood(u * 0.5, v * 0.3, obj)
    inset = (np.abs(np.mod(u, 0.9) - 0.45) > 0.33) | (np.abs(np.mod(v, 1.05) - 0.525) > 0.42)
    wood[~inset] *= 0.82
    handle = (np.abs(u - 0.78) < 0.06) & (np.abs(v - 1.05) < 0.015)
    wood[handle] = (0.75, 0.75, 0.72)
    return wood


def _poster(u, v, obj):
    # Blocks of colour and text-like stripes: strong edges for the camera.
    cell = 0.12
    iu, iv = np.floor(u / cell), np.floor(v / cell)
    col = _palette((iu * 131 + iv * 7).astype(np.int64) + obj.astype(np.int64) * 17, 3)
    stripe = (np.mod(v, 0.03) < 0.012) & (np.mod(iu + iv, 3) == 0)
    col[stripe] = (0.08, 0.08, 0.1)
    return col


def _box(u, v, obj):
    base = _palette(obj.astype(np.int64), 5)
    band = np.mod(u + v, 0.25) < 0.04
    out = base * (0.9 + 0.1 * value_noise(u, v, 0.05, obj + 23))[:, None]
    out[band] = out[band] * 0.55
    return out


def _board_back(u, v, obj):
    return _mix((0.30, 0.30, 0.32), (0.36, 0.36, 0.38), value_noise(u, v, 0.05, obj + 29))


_SHADERS = {
    Material.WALL: _wall,
    Material.FLOOR: _floor,
    Material.CEILING: _ceiling,
    Material.CONCRETE: _concrete,
    Material.WOOD: _wood,
    Material.METAL: _metal,
    Material.BOOKS: _books,
    Material.DOOR: _door,
    Material.POSTER: _poster,
    Material.BOX: _box,
    Material.BOARD_BACK: _board_back,
}


def surface_albedo(
    material: np.ndarray,
    obj: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    board_images: dict[int, tuple[np.ndarray, float, float]] | None = None,
) -> np.ndarray:
    """(N, 3) float RGB albedo in [0, 1] at surface coordinates (u, v) metres.

    `board_images` maps a board object id to (grey image, px_per_m, margin_m): board faces are looked up there
    (nearest texel), with (u, v) measured in the board frame.
    """
    out = np.zeros((len(u), 3), np.float32)
    material = np.asarray(material)
    for m in np.unique(material):
        sel = material == m
        if m == Material.BOARD:
            out[sel] = _board_lookup(obj[sel], u[sel], v[sel], board_images or {})
        else:
            out[sel] = _SHADERS[Material(int(m))](u[sel], v[sel], obj[sel].astype(np.int64))
    return np.clip(out, 0.0, 1.0)


def _board_lookup(obj, u, v, board_images):
    out = np.ones((len(u), 3))
    for oid in np.unique(obj):
        if int(oid) not in board_images:
            raise KeyError(f"no board image for object {int(oid)}")
        img, ppm, margin = board_images[int(oid)]
        sel = obj == oid
        col = np.clip(np.floor((u[sel] + margin) * ppm).astype(np.int64), 0, img.shape[1] - 1)
        row = np.clip(np.floor((v[sel] + margin) * ppm).astype(np.int64), 0, img.shape[0] - 1)
        out[sel] = board_albedo(img[row, col])[:, None]
    return out


def board_albedo(grey: np.ndarray) -> np.ndarray:
    """Albedo of printed board texels: printed black is not perfectly black, nor paper perfectly white."""
    return np.float32(0.06) + np.float32(0.86 / 255.0) * grey.astype(np.float32)

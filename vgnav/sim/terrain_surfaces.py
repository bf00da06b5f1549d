"""Surface texture models of the procedural terrain: world-anchored noise and one shader per surface.

Each :class:`~vgnav.sim.terrain_spec.Surface` has a closed-form function of the
ENU position of a pixel and its parcel's parameters (crop rows, tramlines,
furrows, windrows, orchard and solar grids, paving joints), modulated by value
noise sampled from world-anchored lattices (:class:`_Noise`), so the same layout
paints consistently at any ground sampling distance. Patterns finer than about
two pixels fade out instead of aliasing.

Frames and units: world ENU [m]; a parcel's (u, v) frame is ENU rotated by its
angle; colours BGR float32 (0..255).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vgnav.sim.terrain_spec import AMP, BRI, HGT, PA, PB, PC, PHS, Surface, TerrainSpec

class _Noise:
    """World-anchored value noise: uniform lattices at fixed spacings, sampled bicubically."""

    SCALES = (60.0, 15.0, 3.0, 0.9, 0.45)

    def __init__(self, rng: np.random.Generator, extent) -> None:
        e0, e1, n0, n1 = extent
        self.origin = []
        self.lat = []
        for s in self.SCALES:
            pad = 4 * s + 20.0
            self.origin.append((e0 - pad, n1 + pad, s))
            shape = (int((n1 - n0 + 2 * pad) / s) + 2, int((e1 - e0 + 2 * pad) / s) + 2)
            self.lat.append(rng.uniform(-1.0, 1.0, shape).astype(np.float32))

    def _remap(self, k: int, mx: np.ndarray, my: np.ndarray, cubic: bool = True) -> np.ndarray:
        interp = cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR
        return cv2.remap(self.lat[k], mx, my, interp, borderMode=cv2.BORDER_REFLECT)

    def grid(self, k: int, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Noise octave ``k`` on the grid of 1-D east (W,) and north (h,) coordinates -> (h, W)."""
        ex, ny, s = self.origin[k]
        shape = (n.size, e.size)
        mx = np.ascontiguousarray(np.broadcast_to(((e - ex) / s).astype(np.float32), shape))
        my = np.ascontiguousarray(np.broadcast_to(((ny - n) / s).astype(np.float32)[:, None], shape))
        return self._remap(k, mx, my, cubic=s > 2.0)  # fine octaves: a texel or two, linear suffices

    def at(self, k: int, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Noise octave ``k`` at ENU points (any shape; roughly in [-1, 1])."""
        ex, ny, s = self.origin[k]
        e, n = np.asarray(e), np.asarray(n)
        shape = np.broadcast_shapes(e.shape, n.shape)
        mx = np.broadcast_to((e - ex) / s, shape).astype(np.float32)
        my = np.broadcast_to((ny - n) / s, shape).astype(np.float32)
        if mx.ndim != 2:
            size = mx.size
            width = 4096
            rows = max(1, -(-size // width))
            mx = np.resize(mx.ravel(), (rows, width))
            my = np.resize(my.ravel(), (rows, width))
            return self._remap(k, mx, my).ravel()[:size].reshape(shape)
        return self._remap(k, mx, my)


# ----------------------------------------------------------------------------- surfaces
def _ss(lo, hi, x):
    """Smoothstep from 0 at ``lo`` to 1 at ``hi`` (lo > hi flips it)."""
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _fade(period, gsd: float):
    """Contrast of a periodic pattern: 1 above 4 px per period, 0 at 2 px (no aliasing)."""
    return np.clip(period / (2.0 * gsd) - 1.0, 0.0, 1.0)


@dataclass
class _Px:
    """The pixels of one surface in a strip: ENU (float32, K), parcel params/colours, noise octaves."""

    e: np.ndarray
    n: np.ndarray
    prm: np.ndarray
    col: np.ndarray
    cs: np.ndarray      # (K, 2) cos, sin of the parcel angle
    q: list
    gsd: float
    spec: TerrainSpec
    noise: _Noise

    def uv(self):
        c, s = self.cs[:, 0], self.cs[:, 1]
        return c * self.e + s * self.n, -s * self.e + c * self.n

    def rotate(self, vec):
        """An ENU vector (2,) in each pixel's parcel frame."""
        c, s = self.cs[:, 0], self.cs[:, 1]
        a, b = np.float32(vec[0]), np.float32(vec[1])
        return c * a + s * b, -s * a + c * b

    def shadow_uv(self):
        return self.rotate(self.spec.shadow_vector())

    def shade(self, *w):
        return (self.prm[:, BRI] * (1.0 + sum(wi * qi for wi, qi in zip(w, self.q))))[:, None]


def _tram(v, b, phase):
    b = np.maximum(b, 1.0)
    d = np.abs(np.mod(v + phase, b) - b / 2)
    return _ss(0.35, 0.15, np.abs(d - 0.9))


def _s_rows(x: _Px):
    u, v = x.uv()
    a, var = x.prm[:, PA], x.prm[:, PC]
    row = np.cos(2 * np.pi * v / a) * _fade(a, x.gsd)
    tram = _tram(v, x.prm[:, PB], x.prm[:, PHS])
    n1, n2 = x.q[0], x.q[1]
    cover = np.clip(x.prm[:, AMP] + var * (0.22 * n1 + 0.15 * n2) + 0.2 * row, 0, 1) * (1 - 0.8 * tram)
    crop = x.col[:, 0] + (x.col[:, 2] - x.col[:, 0]) * (0.35 * np.clip(0.5 + var * n1, 0, 1))[:, None]
    return (x.col[:, 1] + (crop - x.col[:, 1]) * cover[:, None]) * x.shade(0, 0, 0.05, 0.06, 0.05)


def _s_furrows(x: _Px):
    u, v = x.uv()
    ridge = np.sin(2 * np.pi * v / x.prm[:, PA]) * _fade(x.prm[:, PA], x.gsd)
    m = np.clip(0.5 + 0.6 * x.q[0] + 0.3 * x.q[1], 0, 1)[:, None]
    soil = x.col[:, 0] + (x.col[:, 1] - x.col[:, 0]) * m
    return soil * (x.shade(0, 0, 0.05, 0.1, 0.07) + 0.14 * ridge[:, None])


def _s_stubble(x: _Px):
    u, v = x.uv()
    a = x.prm[:, PA]
    wr = _ss(1.0, 0.5, np.abs(np.mod(v + x.prm[:, PHS], a) - a / 2))
    tram = _tram(v, x.prm[:, PB], x.prm[:, PHS])
    straw = x.col[:, 0] * (1 + 0.12 * wr)[:, None]
    m = np.clip(0.2 + 0.2 * x.q[1] + 0.15 * x.q[0] + 0.5 * tram, 0, 1)[:, None]
    return (straw + (x.col[:, 1] - straw) * m) * x.shade(0, 0, 0.04, 0.06, 0.06)


def _s_grass(x: _Px):
    u, v = x.uv()
    a = x.prm[:, PA]
    stripe = np.where(a > 0, np.tanh(3 * np.sin(np.pi * u / np.maximum(a, 1e-3))), 0.0)
    m = np.clip(0.35 + 0.5 * x.q[0] + 0.3 * x.q[1], 0, 1)[:, None]
    base = x.col[:, 0] + (x.col[:, 1] - x.col[:, 0]) * m
    return base * (x.shade(0, 0, 0.08, 0.07, 0.06) + 0.05 * stripe[:, None])


def _s_scrub(x: _Px):
    sh = x.spec.shadow_vector()
    bush_noise = x.noise.at(3, x.e * 0.6 + 13.1, x.n * 0.6 - 7.7)
    shad_noise = x.noise.at(3, (x.e - sh[0]) * 0.6 + 13.1, (x.n - sh[1]) * 0.6 - 7.7)
    t = 0.72 - x.prm[:, AMP]
    bush = _ss(t, t + 0.1, bush_noise)[:, None]
    shadow = _ss(t, t + 0.1, shad_noise)[:, None]
    ground = x.col[:, 0] * x.shade(0, 0.05, 0.05, 0.06, 0.04) * (1 - 0.45 * shadow * (1 - bush))
    return ground + (x.col[:, 1] * (1 + 0.12 * x.q[4])[:, None] - ground) * bush


def _hash(i, j, salt):
    """Deterministic pseudo-random [0, 1) per integer lattice cell (i, j float arrays)."""
    h = (i.astype(np.int32) * np.int32(73856093)) ^ (j.astype(np.int32) * np.int32(19349663)) ^ np.int32(salt)
    h = (h.view(np.uint32) * np.uint32(2654435761)) >> np.uint32(8)
    return h.astype(np.float32) * np.float32(1.0 / (1 << 24))


def _crowns(u, v, su, sv, r, miss):
    i, j = np.floor(u / su), np.floor(v / sv)
    du, dv = u - (i + 0.5) * su, v - (j + 0.5) * sv
    rad = r * (0.85 + 0.3 * _hash(i, j, 7))
    present = _hash(i, j, 1) >= miss
    return present, du, dv, rad, np.hypot(du, dv)


def _s_orchard(x: _Px):
    u, v = x.uv()
    su, sv, r, miss, ht = (x.prm[:, k] for k in (PA, PB, PC, AMP, HGT))
    present, du, dv, rad, dist = _crowns(u, v, su, sv, r, miss)
    shu, shv = x.shadow_uv()
    p2, _, _, rad2, dist2 = _crowns(u - shu * ht, v - shv * ht, su, sv, r, miss)
    shadow = (p2 & (dist2 < rad2)).astype(np.float32)[:, None]
    strip = _ss(0.32 * sv, 0.25 * sv, np.abs(dv))[:, None]
    ground = x.col[:, 1] + (x.col[:, 2] - x.col[:, 1]) * strip
    ground = ground * x.shade(0.05, 0, 0.07, 0.07, 0) * (1 - 0.5 * shadow)
    sdu, sdv = x.rotate(x.spec.sun_dir()[:2])
    lit = (du * sdu + dv * sdv) / rad
    crown = x.col[:, 0] * ((0.85 + 0.3 * lit + 0.12 * x.q[4] + 0.08 * x.q[3]) * x.prm[:, BRI])[:, None]
    alpha = (present * np.clip((rad - dist) / max(x.gsd, 0.2), 0, 1))[:, None]
    return ground + (crown - ground) * alpha


def _panels(u, v, pitch, table, width):
    return (np.mod(v, pitch) < width) & (np.mod(u, table) > 0.6)


def _s_solar(x: _Px):
    u, v = x.uv()
    pitch, table, width, ht = (x.prm[:, k] for k in (PA, PB, PC, HGT))
    inside = _panels(u, v, pitch, table, width)
    shu, shv = x.shadow_uv()
    shadow = (_panels(u - shu * ht, v - shv * ht, pitch, table, width) & ~inside).astype(np.float32)[:, None]
    vm = np.mod(v, pitch)
    area = min(1.0, 0.06 / x.gsd)
    lines = np.maximum(_ss(max(x.gsd, 0.1), 0.0, 0.5 - np.abs(np.mod(u, 1.0) - 0.5)),
                       _ss(max(x.gsd, 0.1), 0.0, np.abs(vm - width / 2))) * area
    panel = x.col[:, 0] * (0.9 + 0.2 * vm / width)[:, None] * x.shade(0, 0, 0, 0.03, 0.03)
    panel = panel + (x.col[:, 2] - panel) * lines[:, None]
    ground = x.col[:, 1] * x.shade(0, 0.05, 0.06, 0.06, 0.04) * (1 - 0.55 * shadow)
    return np.where(inside[:, None], panel, ground)


def _s_forest(x: _Px):
    return x.col[:, 0] * x.shade(0, 0.1, 0.15, 0.12, 0.08)


def _s_paved(x: _Px):
    u, v = x.uv()
    a = np.maximum(x.prm[:, PA], 1.0)
    w = max(x.gsd, 0.08)
    joint = np.maximum(_ss(a / 2 - w, a / 2, np.abs(np.mod(u, a) - a / 2)),
                       _ss(a / 2 - w, a / 2, np.abs(np.mod(v, a) - a / 2))) * min(1.0, 0.08 / x.gsd)
    stain = 0.12 * np.clip(x.q[0] - 0.3, 0, 1)
    return x.col[:, 0] * (x.shade(0, 0.05, 0.04, 0.04, 0.03) - (stain + 0.15 * joint)[:, None])


def _s_asphalt(x: _Px):
    return x.col[:, 0] * x.shade(0, 0.04, 0.05, 0.05, 0.04)


def _s_dirt(x: _Px):
    return x.col[:, 0] * x.shade(0, 0.06, 0.08, 0.08, 0.06)


def _s_water(x: _Px):
    return x.col[:, 0] * x.shade(0.04)


_SURFACES = {Surface.ROWS: _s_rows, Surface.FURROWS: _s_furrows, Surface.STUBBLE: _s_stubble,
             Surface.GRASS: _s_grass, Surface.SCRUB: _s_scrub, Surface.ORCHARD: _s_orchard,
             Surface.SOLAR: _s_solar, Surface.FOREST_FLOOR: _s_forest, Surface.PAVED: _s_paved,
             Surface.ASPHALT: _s_asphalt, Surface.DIRT: _s_dirt, Surface.WATER: _s_water}

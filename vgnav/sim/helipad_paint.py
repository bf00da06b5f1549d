"""Procedural painting of the AFRC landing scene's ground layers (the builder behind :class:`LandingScene`).

:class:`_Builder` paints the coarse lakebed layer (noise, damp patches, cracks,
tyre tracks, a road, buildings, far vehicles) and the fine pad layer (the
lakebed resampled plus fine detail, the concrete slab square, the helipad paint
drawn through the landmark positions, near clutter: vehicles, sheds, fences), and
collects the distracting night lights (:class:`PointLights`). Clutter keeps
``clutter_clearance`` from every landmark.

Frames and units: world ENU [m] on the ground plane U = ``height``; the pad
frame is ENU rotated by the pad yaw [rad] about the pad centre; times [s];
light colours BGR in 0..1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vgnav.sim.helipad_canvas import _SUN, _Canvas, _dash_layout, _lakebed, _noise, _rect
from vgnav.vision.render import GroundTexture

__all__ = ["PointLights", "SLAB_SIZE_M"]

SLAB_SIZE_M = 6.1
"""Concrete slab size [m]: half the 12.2 m TLOF side, so TLOF corners/midpoints are joints."""


@dataclass(frozen=True, eq=False)
class PointLights:
    """Night lights on the ground (landmark lights first, then the distracting ones).

    Attributes:
        pos: (N, 3) ENU at t = 0 [m]. bgr: (N, 3) colour, 0..1. diameter: (N,) [m].
        gain: (N,) brightness (1 = saturated core). velocity: (N, 3) [m/s].
        t_stop: (N,) time a moving light stops [s].
    """

    pos: np.ndarray
    bgr: np.ndarray
    diameter: np.ndarray
    gain: np.ndarray
    velocity: np.ndarray  # (N, 3) [m/s]: moving lights are at pos + velocity * clip(t, 0, t_stop)
    t_stop: np.ndarray    # (N,) [s]

    def at(self, t: float) -> np.ndarray:
        """Positions (N, 3) at scene time ``t`` [s]."""
        return self.pos + self.velocity * np.clip(float(t), 0.0, self.t_stop)[:, None]


# --------------------------------------------------------------------------- procedural builder


class _Builder:
    """Builds the two ground layers and the distracting lights."""

    def __init__(self, cfg, rng, centre, yaw, landmarks_en, outlines, toward, height) -> None:
        self.cfg, self.rng, self.centre, self.yaw = cfg, rng, np.asarray(centre, float), yaw
        self.height = height
        self.lm = landmarks_en
        self.outlines = outlines
        self.toward = toward
        self.axes = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        self.half_concrete = 0.5 * cfg.concrete_slabs * SLAB_SIZE_M
        self.objects: list[tuple[np.ndarray, float]] = []   # (centre EN, radius) of placed clutter
        self.light_pos: list = []
        self.light_bgr: list = []
        self.light_d: list = []
        self.moving: list = []   # lights of the driving car: (EN, bgr, diameter, velocity EN, t_stop)

    def _pad_xy(self, en: np.ndarray) -> np.ndarray:
        return (np.asarray(en, float) - self.centre) @ self.axes.T

    def run(self) -> tuple[GroundTexture, GroundTexture, PointLights]:
        cfg, rng = self.cfg, self.rng
        n = int(round(cfg.coarse_size / cfg.coarse_gsd))
        cc = self.centre + self.toward * cfg.coarse_lookahead
        coarse = _Canvas(None, cc[0] - n * cfg.coarse_gsd / 2, cc[1] + n * cfg.coarse_gsd / 2, cfg.coarse_gsd)
        g = _noise((n, n), [600, 160, 40, 10, 3], [10, 7, 5, 3, 2.5], rng)
        m = max(n // 8, 4)   # darker (damper) patches, built at 1/8 resolution
        patches = _noise((m, m), [250 * m / n, 60 * m / n], [1.0, 0.6], rng)
        g -= cv2.resize(9.0 * np.clip(patches - 0.8, 0, 1.5), (n, n), interpolation=cv2.INTER_LINEAR)
        g += 188.0
        coarse.img = _lakebed(g)
        del g, patches
        self._cracks_and_tracks(coarse, cfg.n_cracks, cfg.n_tracks, scale=1.0)
        fine = self._fine_base(coarse)
        self._far_clutter(coarse)
        self._concrete(fine)
        self._near_clutter(fine)
        night_fine = fine.img.copy() if cfg.night else None
        self._paint(fine)
        lights = self._distractor_lights()
        if cfg.night:
            coarse.img = self._darken(coarse.img)
            fine.img = self._darken(night_fine)
        layers = [GroundTexture(c.img, c.east0, c.north0, c.gsd, height=self.height) for c in (coarse, fine)]
        return layers[0], layers[1], lights

    def _darken(self, img: np.ndarray) -> np.ndarray:
        tint = np.diag(np.array([1.25, 1.0, 0.8]) * self.cfg.night_brightness)
        return cv2.transform(img, tint)

    # -- lakebed ---------------------------------------------------------------------------
    def _cracks_and_tracks(self, cv: _Canvas, n_cracks: int, n_tracks: int, scale: float) -> None:
        rng = self.rng
        h, w = cv.img.shape[:2]
        ext = np.array([cv.east0, cv.north0 - h * cv.gsd, cv.east0 + w * cv.gsd, cv.north0])
        for _ in range(n_cracks):
            start = rng.uniform(ext[:2], ext[2:])
            steps = rng.normal(0, 1, (int(rng.integers(4, 14)), 2)) * scale * rng.uniform(2, 8)
            cv.polyline(start + np.cumsum(steps, axis=0), -rng.uniform(8, 18))
        for _ in range(n_tracks):
            start = rng.uniform(ext[:2], ext[2:])
            heading = rng.uniform(0, 2 * math.pi)
            length = rng.uniform(0.3, 1.0) * (ext[2] - ext[0]) * 0.5
            s = np.linspace(0, length, 200)
            hd = heading + rng.normal(0, 0.6) * np.sin(s / length * math.pi * rng.uniform(0.5, 2))
            path = start + np.column_stack([np.cumsum(np.cos(hd)), np.cumsum(np.sin(hd))]) * (length / 200)
            nrm = np.column_stack([-np.sin(hd), np.cos(hd)])
            delta = -rng.uniform(4, 9)
            for side in (-0.8, 0.8):
                cv.polyline(path + side * nrm, delta, max(1, int(round(0.25 / cv.gsd))) if scale < 1 else 1)

    def _fine_base(self, coarse: _Canvas) -> _Canvas:
        cfg, rng = self.cfg, self.rng
        n = int(round(cfg.fine_size / cfg.fine_gsd))
        fine = _Canvas(None, self.centre[0] - n * cfg.fine_gsd / 2, self.centre[1] + n * cfg.fine_gsd / 2,
                       cfg.fine_gsd)
        # Resample the lakebed (affine: fine texel -> coarse texel) so both layers match at the seam.
        ratio = cfg.fine_gsd / cfg.coarse_gsd
        ox = (fine.east0 - coarse.east0) / coarse.gsd - 0.5 + 0.5 * ratio
        oy = (coarse.north0 - fine.north0) / coarse.gsd - 0.5 + 0.5 * ratio
        M = np.array([[ratio, 0.0, ox], [0.0, ratio, oy]])
        base = cv2.warpAffine(coarse.img, M, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REFLECT)
        det = _noise((n, n), [25, 6, 2], [3.0, 2.5, 2.0], rng)
        fine.img = cv2.add(base, cv2.merge([det, det, det]), dtype=cv2.CV_8U)
        del det, base
        self._cracks_and_tracks(fine, 4 * self.cfg.n_cracks, 6, scale=0.08)
        return fine

    # -- concrete and paint ----------------------------------------------------------------------
    def _concrete(self, fine: _Canvas) -> None:
        """Concrete square of slabs, drawn axis-aligned in the pad frame and warped into the layer."""
        cfg, rng, gsd = self.cfg, self.rng, fine.gsd
        hc = self.half_concrete
        H = hc + 4 * gsd
        m = int(math.ceil(2 * H / gsd))
        xs = (-H + (np.arange(m, dtype=np.float32) + 0.5) * gsd)   # pad x of each column
        ys = (H - (np.arange(m, dtype=np.float32) + 0.5) * gsd)    # pad y of each row
        k = cfg.concrete_slabs
        shades = rng.normal(0.0, 4.0, (k + 2, k + 2)).astype(np.float32)
        ix = np.clip(np.floor(xs / SLAB_SIZE_M).astype(np.int32) + k // 2 + 1, 0, k + 1)
        iy = np.clip(np.floor(ys / SLAB_SIZE_M).astype(np.int32) + k // 2 + 1, 0, k + 1)
        g = shades[iy[:, None], ix[None, :]] + _noise((m, m), [12, 3, 1.2], [2.0, 2.0, 2.5], rng)

        def joint(v):  # 1 on a 3 cm joint line, anti-aliased
            return np.clip((0.015 - np.abs(v - SLAB_SIZE_M * np.round(v / SLAB_SIZE_M))) / gsd + 0.5, 0, 1)

        g -= 45.0 * np.maximum(joint(ys)[:, None], joint(xs)[None, :])
        g += 166.0
        colour = cv2.merge([cv2.convertScaleAbs(g, alpha=t) for t in (0.97, 0.98, 1.0)])
        inside = np.clip((hc - np.abs(xs)) / gsd + 0.5, 0, 1)
        alpha = np.minimum(np.clip((hc - np.abs(ys)) / gsd + 0.5, 0, 1)[:, None], inside[None, :])
        # Fine texel (c, r) -> pad image (j, i): affine, composed by hand.
        A = self.axes
        e0 = fine.east0 + 0.5 * gsd - self.centre[0]
        n0 = fine.north0 - 0.5 * gsd - self.centre[1]
        x0, y0 = A[0, 0] * e0 + A[0, 1] * n0, A[1, 0] * e0 + A[1, 1] * n0
        M = np.array([[A[0, 0], -A[0, 1], x0 / gsd + H / gsd - 0.5],
                      [-A[1, 0], A[1, 1], -y0 / gsd + H / gsd - 0.5]])
        size = (fine.img.shape[1], fine.img.shape[0])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        col = cv2.warpAffine(colour, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        a = cv2.warpAffine(alpha, M, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        rows, cols = np.flatnonzero(a.any(axis=1)), np.flatnonzero(a.any(axis=0))
        sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        aa = a[sl][..., None]
        fine.img[sl] = np.rint(fine.img[sl] * (1.0 - aa) + col[sl] * aa).astype(np.uint8)

    def _paint(self, fine: _Canvas) -> None:
        cfg = self.cfg
        white = (236.0, 238.0, 240.0)
        w = cfg.paint_width
        for key, quad in self.outlines.items():
            cen = quad.mean(axis=0)
            for j in range(4):
                a, b = quad[j], quad[(j + 1) % 4]
                d = b - a
                length = float(np.linalg.norm(d))
                d = d / length
                nrm = np.array([-d[1], d[0]])
                if np.dot(cen - a, nrm) < 0:
                    nrm = -nrm
                if key == "TLOF":
                    spans = [(0.0, length)]
                elif key == "FATO":
                    spans = _dash_layout(length, cfg.fato_corner_dash, cfg.fato_dash, cfg.fato_gap)
                else:
                    spans = _dash_layout(length, cfg.sa_corner_dash, cfg.sa_dash, cfg.sa_gap)
                for s0, s1 in spans:
                    fine.fill(np.array([a + s0 * d, a + s1 * d, a + s1 * d + w * nrm, a + s0 * d + w * nrm]),
                              white)
        # The "H": strokes along the approach axis (the pad axis closest to it).
        ax = self.axes
        along = 0 if abs(np.dot(ax[0], self.toward)) >= abs(np.dot(ax[1], self.toward)) else 1
        yaw = math.atan2(ax[along, 1], ax[along, 0])
        c = self.centre
        for x0, x1, y0, y1 in ((-1.5, 1.5, 0.5, 0.9), (-1.5, 1.5, -0.9, -0.5), (-0.2, 0.2, -0.5, 0.5)):
            fine.fill(_rect(c[0], c[1], 0, 0, yaw, x0, x1, y0, y1), white)

    # -- clutter ---------------------------------------------------------------------------
    def _free(self, en: np.ndarray, radius: float, near: bool) -> bool:
        """Can an object of ``radius`` go at ``en``? (clear of landmarks, concrete, other objects)."""
        cfg = self.cfg
        if np.min(np.hypot(*(self.lm - en).T)) < cfg.clutter_clearance + radius:
            return False
        xy = self._pad_xy(en)
        if near and np.max(np.abs(xy)) < self.half_concrete + radius + 1.0:
            return False
        if not near and np.max(np.abs(en - self.centre)) < 0.5 * cfg.fine_size + radius + 5.0:
            return False
        return all(np.hypot(*(c - en)) > r + radius + 0.5 for c, r in self.objects)

    def _place(self, radius: float, near: bool, sampler, tries: int = 200) -> np.ndarray | None:
        for _ in range(tries):
            en = sampler()
            if self._free(en, radius, near):
                self.objects.append((en, radius))
                return en
        return None

    def _vehicle(self, cv: _Canvas, en: np.ndarray, yaw: float, length: float, width: float,
                 truck: bool) -> None:
        rng = self.rng
        palette = [(235, 235, 235), (190, 190, 195), (35, 35, 40), (40, 40, 170), (150, 80, 30),
                   (60, 120, 60)]
        body = np.array(palette[int(rng.integers(len(palette)))], float)
        sh = _SUN * 1.6
        cv.shade(_rect(en[0] + sh[0], en[1] + sh[1], length, width, yaw), 0.55)
        if truck:
            cv.fill(_rect(en[0], en[1], length, width, yaw, -length / 2, 0.22 * length), (215, 218, 220))
            cv.fill(_rect(en[0], en[1], length, width * 0.95, yaw, 0.25 * length, length / 2), body)
            cv.fill(_rect(en[0], en[1], length, width * 0.8, yaw, 0.38 * length, 0.46 * length), (45, 40, 35))
            return
        cv.fill(_rect(en[0], en[1], length, width, yaw), body)
        dark = (45, 40, 35)
        cv.fill(_rect(en[0], en[1], length, width * 0.82, yaw, 0.12 * length, 0.3 * length), dark)
        cv.fill(_rect(en[0], en[1], length, width * 0.82, yaw, -0.36 * length, -0.24 * length), dark)
        cv.fill(_rect(en[0], en[1], length, width * 0.8, yaw, -0.24 * length, 0.12 * length),
                np.clip(body * 1.08 + 8, 0, 255))
        if len(self.light_pos) < 4 * self.cfg.n_distractor_lights:
            self._add_vehicle_lights(en, yaw, length, width)

    def _add_vehicle_lights(self, en, yaw, length, width, moving=None) -> None:
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, left = np.array([c, s]), np.array([-s, c])
        for side in (-0.35, 0.35):
            for p, bgr, dia in ((en + 0.5 * length * fwd + side * width * left, (0.9, 0.97, 1.0), 0.25),
                                (en - 0.5 * length * fwd + side * width * left, (0.15, 0.15, 1.0), 0.15)):
                if moving is None:
                    self._light(p, bgr, dia)
                else:
                    self.moving.append((p, bgr, dia) + moving)

    def _light(self, en, bgr, diameter) -> None:
        self.light_pos.append([en[0], en[1], self.height])
        self.light_bgr.append(bgr)
        self.light_d.append(diameter)

    def _near_clutter(self, fine: _Canvas) -> None:
        cfg, rng = self.cfg, self.rng
        half = 0.5 * cfg.fine_size - 6.0

        def sampler():
            return self.centre + rng.uniform(-half, half, 2)

        for i in range(cfg.n_vehicles):
            truck = i % 4 == 3
            length, width = (7.5, 2.5) if truck else (rng.uniform(4.2, 5.2), rng.uniform(1.75, 1.95))
            en = self._place(0.5 * math.hypot(length, width) + 1.0, True, sampler)
            if en is not None:
                self._vehicle(fine, en, rng.uniform(0, 2 * math.pi), length, width, truck)
        for _ in range(cfg.n_sheds):
            L, W = rng.uniform(5, 10), rng.uniform(3.5, 6)
            en = self._place(0.5 * math.hypot(L, W) + 2.0, True, sampler)
            if en is None:
                continue
            yaw = self.yaw + rng.choice([0, math.pi / 2]) + rng.normal(0, 0.05)
            sh = _SUN * 3.0
            fine.shade(_rect(en[0] + sh[0], en[1] + sh[1], L, W, yaw), 0.5)
            base = rng.uniform(120, 200)
            fine.fill(_rect(en[0], en[1], L, W, yaw, y0=-W / 2, y1=0.0), (base * 0.9, base * 0.92, base))
            fine.fill(_rect(en[0], en[1], L, W, yaw, y0=0.0, y1=W / 2),
                      (base * 0.6, base * 0.62, base * 0.66))
            fine.fill(_rect(en[0], en[1], L, 0.12, yaw), (base * 0.4,) * 3)
            self._light(en + _rect(0, 0, L, W, yaw)[0] * 0.98, (0.45, 0.85, 1.0), 0.3)
        for _ in range(cfg.n_fences):
            self._fence(fine)

    def _fence(self, fine: _Canvas) -> None:
        cfg, rng = self.cfg, self.rng
        half = 0.5 * cfg.fine_size - 3.0
        for _ in range(100):
            a = self.centre + rng.uniform(-half, half, 2)
            heading = self.yaw + rng.choice([0.0, 0.5, 1.0, 1.5]) * math.pi + rng.normal(0, 0.03)
            length = rng.uniform(15, 45)
            d = np.array([math.cos(heading), math.sin(heading)])
            b = a + length * d
            pts = a + np.linspace(0, 1, 40)[:, None] * (b - a)
            if np.max(np.abs(b - self.centre)) > half:
                continue
            if all(self._free(p, 0.5, True) for p in pts):
                break
        else:
            return
        s = 0.0
        while s < length:
            p = a + s * d
            fine.fill(_rect(p[0], p[1], 0.18, 0.18, heading), (45, 45, 50))
            fine.fill(_rect(p[0], p[1], 0, 0, heading, 0.3, min(1.1, length - s), -0.04, 0.04), (70, 72, 78))
            s += 1.4
        for p in pts[::4]:
            self.objects.append((p, 0.5))

    def _far_clutter(self, coarse: _Canvas) -> None:
        cfg, rng = self.cfg, self.rng
        back = -self.toward
        side = np.array([-back[1], back[0]])

        def behind():  # behind the pad as seen on the approach, 100-800 m away
            return self.centre + back * rng.uniform(90, 800) + side * rng.uniform(-500, 500)

        def anywhere():
            h = 0.5 * cfg.coarse_size - 20
            return self.centre + self.toward * cfg.coarse_lookahead + rng.uniform(-h, h, 2)

        # A road toward the pad, with a dashed centre line and street lamps.
        start = self.centre + back * 0.5 * cfg.fine_size * 1.6 + side * 25.0
        end = start + back * 900.0 + side * 120.0
        d = (end - start) / np.linalg.norm(end - start)
        yaw = math.atan2(d[1], d[0])
        length = float(np.linalg.norm(end - start))
        for s0 in np.arange(0.0, length, 40.0):   # in pieces (small bounding boxes), overlapping
            p = start + s0 * d
            coarse.fill(_rect(p[0], p[1], 0, 0, yaw, 0.0, min(41.0, length - s0), -4.0, 4.0), (75, 75, 80))
        for s in np.arange(0, length, 12.0):
            p = start + s * d
            coarse.fill(_rect(p[0], p[1], 0, 0, yaw, 0, 3.0, -0.1, 0.1), (40, 190, 220))
        for s in np.arange(20, length, 60.0):
            self._light(start + s * d + 5.0 * np.array([-d[1], d[0]]), (0.2, 0.6, 1.0), 0.5)
        self.objects += [(start + s0 * d, 7.0) for s0 in np.arange(0.0, length, 8.0)]
        # The driving car (only its lights show, at night): 6 m/s toward the pad, stops at the road's end.
        speed = 6.0
        self._add_vehicle_lights(end - 2.0 * np.array([-d[1], d[0]]), yaw + math.pi, 4.5, 1.8,
                                 moving=(-speed * d, (length - 10.0) / speed))
        for i in range(cfg.n_buildings):
            L, W = rng.uniform(12, 70), rng.uniform(10, 40)
            en = self._place(0.5 * math.hypot(L, W) + 3.0, False, behind)
            if en is None:
                continue
            byaw = self.yaw + rng.choice([0, math.pi / 2]) + rng.normal(0, 0.03)
            sh = _SUN * rng.uniform(5, 12)
            coarse.shade(_rect(en[0] + sh[0], en[1] + sh[1], L, W, byaw), 0.5)
            roof = np.array([rng.uniform(150, 235)] * 3) * np.array([1.0, 0.99, rng.uniform(0.95, 1.02)])
            coarse.fill(_rect(en[0], en[1], L, W, byaw), roof * 0.7)
            coarse.fill(_rect(en[0], en[1], L - 1.2, W - 1.2, byaw), roof)
            for _ in range(int(rng.integers(0, 5))):
                off = rng.uniform(-0.35, 0.35, 2) * np.array([L, W])
                c = en + _rect(0, 0, 0, 0, byaw, off[0], off[0], off[1], off[1])[0]
                coarse.fill(_rect(c[0], c[1], rng.uniform(2, 5), rng.uniform(2, 4), byaw), roof * 0.55)
            if i % 3 == 0:
                corner = _rect(en[0], en[1], L + 3, W + 3, byaw)
                for t in np.linspace(0.1, 0.9, 4):
                    self._light(corner[0] + t * (corner[1] - corner[0]), (0.4, 0.8, 1.0), 0.6)
        for _ in range(cfg.n_far_vehicles):
            truck = rng.random() < 0.2
            length, width = (8.0, 2.5) if truck else (4.6, 1.85)
            en = self._place(0.5 * length + 0.5, False, anywhere if rng.random() < 0.4 else behind)
            if en is not None:
                self._vehicle(coarse, en, rng.uniform(0, 2 * math.pi), length, width, truck)

    def _distractor_lights(self) -> PointLights:
        """``n_distractor_lights`` static lights chosen at random, plus the driving car's."""
        allpos = np.asarray(self.light_pos, float).reshape(-1, 3)
        near = np.flatnonzero(np.max(np.abs(allpos[:, :2] - self.centre), axis=1) < 0.5 * self.cfg.fine_size)
        far = np.setdiff1d(np.arange(allpos.shape[0]), near)
        want = self.cfg.n_distractor_lights
        k_near = min(near.size, (want + 1) // 2)          # half of them around the pad (in view)
        k_far = min(far.size, want - k_near)
        keep = np.sort(np.concatenate([self.rng.choice(near, k_near, replace=False),
                                       self.rng.choice(far, k_far, replace=False)]).astype(int))
        pos = allpos[keep]
        bgr = np.asarray(self.light_bgr, float).reshape(-1, 3)[keep]
        dia = np.asarray(self.light_d, float)[keep]
        vel, stop = np.zeros((keep.size, 3)), np.zeros(keep.size)
        if self.moving:
            m = self.moving
            pos = np.vstack([pos, [[p[0], p[1], self.height] for p, *_ in m]])
            bgr = np.vstack([bgr, [b for _, b, *_ in m]])
            dia = np.concatenate([dia, [x[2] for x in m]])
            vel = np.vstack([vel, [[x[3][0], x[3][1], 0.0] for x in m]])
            stop = np.concatenate([stop, [x[4] for x in m]])
        return PointLights(pos, bgr, dia, self.rng.uniform(0.5, 1.0, dia.size), vel, stop)

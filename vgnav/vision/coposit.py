"""Coplanar POSIT: camera pose from N >= 4 coplanar points (Oberkampf, DeMenthon & Davis 1996).

Model. The object points lie on a plane; they are expressed in plane
coordinates ``P_i = (a_i, b_i, 0)`` about their centroid (plane and in-plane
axes from an SVD of the centred points, so any plane works, not only z = 0).
A pose is the rotation with rows ``i, j, k`` (camera axes in plane coordinates)
and ``T``, the camera-frame position of the centroid. With normalised image
coordinates ``(x_i, y_i)`` (distortion removed, focal length 1) perspective
projection is exactly

    x_i w_i = I . P_i + x_0,    y_i w_i = J . P_i + y_0,    w_i = 1 + (k . P_i) / T_z,
    I = i / T_z,  J = j / T_z,  x_0 = T_x / T_z,  y_0 = T_y / T_z.

POS (pose from orthography and scaling) fixes the weights ``w_i`` and solves
these equations in least squares. For a planar object only the in-plane parts
``I0 = (I_1, I_2)``, ``J0`` are determined (with the centroid as reference,
``x_0`` is the mean); the out-of-plane parts ``lambda``, ``mu`` follow from
``|I| = |J|`` and ``I . J = 0``:

    (lambda + i mu)^2 = |J0|^2 - |I0|^2 - 2 i (I0 . J0),

whose two roots ``+-(lambda, mu)`` are the two mirror poses (the plane tilted
one way or the other). POSIT recomputes ``w_i`` from the new pose and repeats.
The weights depend on the pose only through ``p = (alpha, beta) =
(k_1, k_2) / T_z`` (``w_i = 1 + alpha a_i + beta b_i``), so POSIT is the
fixed-point iteration ``p <- G(p)`` of a map of two numbers.

Two iteration schemes (:class:`CopositIteration`):

* ``CLASSIC`` -- the paper: the first POS step is orthographic (``w = 1``) and
  opens two branches, one per root; at every later step each branch computes
  both roots again and keeps the one with the smaller image error; plain
  substitution until the weights stop changing.
* ``NEWTON`` (default) -- the same two branches and the same fixed point
  ``G(p) = p``, solved by Newton's method (2x2, finite-difference Jacobian),
  each branch keeping the root continuous with its own ``p``. The first weights
  come from the linear perspective fit of the same equations (``alpha``,
  ``beta`` free: a plane homography normalised at the centroid); the second
  branch starts from its mirror ``-p``. Why: on this project's geometry (80 m
  helipad seen from 10-400 m) the true fixed point of the substitution is
  unstable when the plane is seen nearly face-on or from close range (an
  eigenvalue of dG of 1.7 was measured at 100 m, 85 deg elevation): CLASSIC then
  converges to a wrong pose (6 deg off there) or not at all. NEWTON found the
  true pose in every one of ~400 random noise-free views from 10 to 400 m in 2-6
  steps; CLASSIC in ~85 %.

Both branches are returned with their exact reprojection errors, best first, so
that a caller can choose between them (e.g. by the gravity direction).

Speed. Every quantity a POS step needs is linear in ``w``, so a step needs only
moments of the data (sums of ``x, x a, x b, x a^2, x a b, x b^2`` and of ``x^2 a,
x^2 b`` -- likewise for ``y``), computed once per solve by two small matrix
products; the iteration is then O(1) scalar arithmetic per branch,
independent of N, and the root choice uses the exact change of
``sum_i (w_i x_i - I . P_i - x_0)^2`` (the image error weighted by ``w_i``),
also from moments. Only the final reprojection errors touch the points again.

Frames and units: object points in any metric frame ("world", e.g. ENU [m]);
image points normalised (x = X_c / Z_c, y = Y_c / Z_c; OpenCV camera axes
x right, y down, z forward). The result is ``cam_T_world`` (R, t).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

__all__ = ["CopositIteration", "CopositOptions", "CopositSolution", "PlaneFrame", "coposit",
           "coposit_on_plane", "plane_frame"]


class CopositIteration(Enum):
    """How the POSIT fixed point is found (see the module docstring)."""

    NEWTON = "newton"
    CLASSIC = "classic"


@dataclass(frozen=True)
class CopositOptions:
    """Settings of :func:`coposit`.

    Attributes:
        iteration: NEWTON (default) or the paper's CLASSIC substitution.
        max_iter: most POS steps per branch.
        tol: convergence threshold on the largest change of the weights
            ``w_i = 1 + eps_i`` between two steps (dimensionless; 1e-9 moves an
            image point by ~1e-9 of its normalised coordinate).
        max_out_of_plane: largest distance of a point from the fitted plane,
            relative to the largest in-plane distance from the centroid;
            beyond it the points are not coplanar and ``ValueError`` is raised.
        min_conditioning: smallest ratio of the second to the first singular
            value of the centred points (below it the points are collinear and
            ``ValueError`` is raised).
    """

    iteration: CopositIteration = CopositIteration.NEWTON
    max_iter: int = 100
    tol: float = 1e-9
    max_out_of_plane: float = 1e-2
    min_conditioning: float = 1e-6


@dataclass(frozen=True)
class CopositSolution:
    """One COPOSIT branch.

    Attributes:
        R: (3, 3) rotation world -> camera (``cam_T_world``'s rotation).
        t: (3,) translation world -> camera [object units]: ``X_c = R X_w + t``.
        rms: RMS reprojection error in normalised image units (multiply by the
            focal length for pixels), over the 2-D distances.
        iterations: POS steps taken by this branch.
        converged: the weights changed by less than ``tol`` before ``max_iter``.
    """

    R: np.ndarray
    t: np.ndarray
    rms: float
    iterations: int
    converged: bool

    @property
    def cam_T_world(self) -> np.ndarray:
        """(4, 4) rigid transform world -> camera."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T


@dataclass(frozen=True)
class PlaneFrame:
    """Plane fitted to a point set by SVD.

    Attributes:
        centroid: (3,) mean of the points.
        basis: (3, 3) rows = in-plane axis 1, in-plane axis 2, normal (right-handed).
        singular_values: (3,) singular values of the centred points, descending.
        coords: (N, 2) in-plane coordinates of the points about the centroid.
        out_of_plane: (N,) signed distances from the plane.
    """

    centroid: np.ndarray
    basis: np.ndarray
    singular_values: np.ndarray
    coords: np.ndarray
    out_of_plane: np.ndarray

    @property
    def conditioning(self) -> float:
        """Second over first singular value (0: collinear, 1: isotropic in the plane)."""
        s = self.singular_values
        return float(s[1] / s[0]) if s[0] > 0 else 0.0


def plane_frame(points: np.ndarray) -> PlaneFrame:
    """Fit a plane to ``points`` (N, 3) by an eigen-decomposition of their scatter matrix.

    Raises:
        ValueError: if ``points`` is not an (N, 3) finite array with N >= 3.
    """
    X = np.asarray(points, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3 or X.shape[0] < 3:
        raise ValueError(f"points must be (N, 3) with N >= 3, got shape {X.shape}")
    c = X.sum(axis=0) / X.shape[0]
    if not np.isfinite(c).all():
        raise ValueError("points must be finite")
    D = X - c
    ev, vec = np.linalg.eigh(D.T @ D)                   # ascending eigenvalues
    (e1x, e2x, nx), (e1y, e2y, ny), (e1z, e2z, nz) = vec[:, ::-1].tolist()
    # Right-handed: normal = e1 x e2.
    basis = np.array([[e1x, e1y, e1z], [e2x, e2y, e2z],
                      [e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x]])
    local = D @ basis.T
    s = np.sqrt(np.maximum(ev[::-1], 0.0))
    return PlaneFrame(centroid=c, basis=basis, singular_values=s,
                      coords=local[:, :2], out_of_plane=local[:, 2])


def coposit(object_pts: np.ndarray, image_pts: np.ndarray,
            options: CopositOptions = CopositOptions()) -> tuple[CopositSolution, ...]:
    """Coplanar POSIT pose candidates, best first.

    Args:
        object_pts: (N, 3) coplanar points in the world frame (any plane), N >= 4.
        image_pts: (N, 2) their normalised, undistorted image coordinates
            (``x = X_c / Z_c``, ``y = Y_c / Z_c``).
        options: iteration settings.

    Returns:
        The distinct branch solutions with every point in front of the camera
        (one or two), sorted by ``rms``; empty if none is valid. A branch that
        did not converge is included with ``converged=False``.

    Raises:
        ValueError: on bad shapes, N < 4, non-finite values, collinear or
            non-coplanar object points (RMS distance from the fitted plane over
            the RMS in-plane spread above ``options.max_out_of_plane``).
    """
    X = np.asarray(object_pts, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"object_pts must be (N, 3), got shape {X.shape}")
    if X.shape[0] < 4:
        raise ValueError(f"COPOSIT needs at least 4 points, got {X.shape[0]}")
    return coposit_on_plane(plane_frame(X), image_pts, options)


def coposit_on_plane(pf: PlaneFrame, image_pts: np.ndarray,
                     options: CopositOptions = CopositOptions()) -> tuple[CopositSolution, ...]:
    """:func:`coposit` for points already fitted by :func:`plane_frame` (saves the fit).

    Args:
        pf: ``plane_frame(object_pts)``.
        image_pts: (N, 2) normalised, undistorted image coordinates, in the order of the points.
        options: iteration settings.
    """
    uv = np.asarray(image_pts, dtype=float)
    n = pf.coords.shape[0]
    if uv.shape != (n, 2):
        raise ValueError(f"image_pts must be (N, 2) with N = {n}, got shape {uv.shape}")
    if n < 4:
        raise ValueError(f"COPOSIT needs at least 4 points, got {n}")
    if not math.isfinite(float(uv.sum())):
        raise ValueError("image_pts must be finite")
    s0, s1, s2 = pf.singular_values.tolist()
    if s0 <= 0 or s1 < options.min_conditioning * s0:
        raise ValueError(f"object points are collinear (singular value ratio "
                         f"{s1 / s0 if s0 > 0 else 0.0:.3g})")
    spread = math.sqrt(s0 * s0 + s1 * s1)
    if s2 > options.max_out_of_plane * spread:
        raise ValueError(f"object points are not coplanar: RMS distance from their plane is "
                         f"{s2 / spread:.3g} of their spread (> {options.max_out_of_plane})")
    rscale = spread / math.sqrt(n)   # RMS distance from the centroid: scales dw from dp

    P = pf.coords
    quad = (P[:, :, None] * P[:, None, :]).reshape(n, 4)          # aa, ab, ba, bb
    F = np.concatenate([np.ones((n, 1)), P, quad], axis=1)        # 1, a, b, aa, ab, ba, bb
    L = np.concatenate([uv, uv * uv], axis=1)                      # x, y, x^2, y^2
    m = (L.T @ F).tolist()
    mom = _Moments(m, 1.0 / (s0 * s0), 1.0 / (s1 * s1), 1.0 / n)

    branches = []
    if options.iteration is CopositIteration.CLASSIC:
        for sign in (1.0, -1.0):
            br = _classic_branch(mom, sign, rscale, options.max_iter, options.tol)
            if br is not None:
                branches.append(br)
    else:
        pa, pb = _perspective_start(mom, s0 * s0, s1 * s1, n)
        # The linear fit can put points behind the camera (few points, close range):
        # then start from the orthographic roots instead, as CLASSIC does.
        use_persp = float(np.abs(P @ np.array([pa, pb])).max()) < 0.9
        ortho = None
        for sign in (1.0, -1.0):
            br = None
            if use_persp:
                br = _newton_branch(mom, sign * pa, sign * pb, rscale, options.max_iter, options.tol)
            if br is None or not br[3]:
                if ortho is None:
                    ortho = mom.pos(0.0, 0.0)
                if ortho is not None:
                    alt = _newton_branch(mom, sign * ortho[0], sign * ortho[1], rscale,
                                         options.max_iter, options.tol)
                    if alt is not None and (br is None or alt[3]):
                        br = alt
            if br is not None:
                branches.append(br)
    # Both branches may reach the same fixed point (to within tol): keep one.
    if len(branches) == 2:
        (R0, T0, _, _), (R1, T1, _, _) = branches
        dR = max(abs(u - v) for r0, r1 in zip(R0, R1) for u, v in zip(r0, r1))
        dT = max(abs(u - v) for u, v in zip(T0, T1))
        if dR < 1e-6 and dT < 1e-6 * abs(T0[2]):
            branches.pop()
    if not branches:
        return ()

    # Exact reprojection errors of the branches (true perspective), and validity.
    Rcp = np.array([br[0] for br in branches])            # (nb, 3, 3) camera <- plane
    Tc = np.array([br[1] for br in branches])             # (nb, 3)
    Xc = Rcp[:, :, :2] @ P.T + Tc[:, :, None]             # (nb, 3, N)
    Z = Xc[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        res = Xc[:, :2] / Z - uv.T
        stats = np.concatenate([(res * res).sum(axis=(1, 2))[:, None], Z.min(axis=2)], axis=1).tolist()
    Rcw = Rcp @ pf.basis                                  # camera <- world
    tcw = Tc - Rcw @ pf.centroid
    Rcw.setflags(write=False)
    tcw.setflags(write=False)

    out: list[CopositSolution] = []
    for k, br in enumerate(branches):
        sse, zmin = stats[k]
        if not (zmin > 0 and math.isfinite(sse)):
            continue
        out.append(CopositSolution(R=Rcw[k], t=tcw[k], rms=math.sqrt(sse / n),
                                   iterations=br[2], converged=br[3]))
    out.sort(key=lambda sol: sol.rms)
    return tuple(out)


# --------------------------------------------------------------------------- iteration (scalar)


class _Moments:
    """Moments of one solve and the POS step on them (plain floats: no per-step numpy calls).

    Built from ``m`` = rows x, y, x^2, y^2 times columns 1, a, b, aa, ab, ba, bb,
    each summed over the points; ``inv0``/``inv1`` = 1 / sum(a^2), 1 / sum(b^2)
    (the pseudo-inverse of the centred plane coordinates), ``invn`` = 1 / N.
    """

    __slots__ = ("lin", "cross", "quad", "invn")

    def __init__(self, m: list[list[float]], inv0: float, inv1: float, invn: float):
        (Sx, Sax, Sbx, Saax, Sabx, _, Sbbx), (Sy, Say, Sby, Saay, Saby, _, Sbby) = m[0], m[1]
        self.lin = (inv0, inv1, invn, Sx, Sax, Sbx, Saax, Sabx, Sbbx, Sy, Say, Sby, Saay, Saby, Sbby)
        self.cross = (m[2][1], m[2][2], m[3][1], m[3][2])           # x^2 a, x^2 b, y^2 a, y^2 b
        self.quad = (m[2][3], m[2][4], m[2][6], m[3][3], m[3][4], m[3][6])  # x^2 aa, ab, bb; y^2 ...
        self.invn = invn

    def pos(self, alpha: float, beta: float, jac: bool = False):
        """One POS step with weights ``1 + alpha a + beta b``, the "+" root.

        Returns ``(na, nb, I1, I2, J1, J2, lam, mu, x0, y0, s, c3, dG)``: the
        new ``(alpha, beta)`` of the "+" root (the "-" root has ``(-na, -nb)``
        and ``(-lam, -mu)``), the POS vectors, the scale ``s = |I| = 1 / T_z``,
        ``c3 = (I x J)_3`` and, if ``jac``, ``dG = (dna/dalpha, dna/dbeta,
        dnb/dalpha, dnb/dbeta)`` (None where the root is singular). Returns
        None if the step degenerates.
        """
        inv0, inv1, invn, Sx, Sax, Sbx, Saax, Sabx, Sbbx, Sy, Say, Sby, Saay, Saby, Sbby = self.lin
        I1 = (Sax + alpha * Saax + beta * Sabx) * inv0
        I2 = (Sbx + alpha * Sabx + beta * Sbbx) * inv1
        J1 = (Say + alpha * Saay + beta * Saby) * inv0
        J2 = (Sby + alpha * Saby + beta * Sbby) * inv1
        # (lam + i mu)^2 = |J0|^2 - |I0|^2 - 2 i I0.J0
        z = cmath.sqrt(complex(J1 * J1 + J2 * J2 - I1 * I1 - I2 * I2, -2.0 * (I1 * J1 + I2 * J2)))
        lam = z.real
        mu = z.imag
        s = math.sqrt(I1 * I1 + I2 * I2 + lam * lam)
        if not s > 0.0:
            return None
        x0 = (Sx + alpha * Sax + beta * Sbx) * invn
        y0 = (Sy + alpha * Say + beta * Sby) * invn
        # k = (I x J) / s^2; alpha' = k_1 / T_z = (I x J)_1 / s.
        u = I2 * mu - lam * J2
        v = lam * J1 - I1 * mu
        dG = None
        if jac and z != 0:
            dG = []
            inv2z = 0.5 / z
            for dI1, dI2, dJ1, dJ2 in ((Saax * inv0, Sabx * inv1, Saay * inv0, Saby * inv1),
                                       (Sabx * inv0, Sbbx * inv1, Saby * inv0, Sbby * inv1)):
                dA = 2.0 * (J1 * dJ1 + J2 * dJ2 - I1 * dI1 - I2 * dI2)
                dB = -2.0 * (dI1 * J1 + I1 * dJ1 + dI2 * J2 + I2 * dJ2)
                dz = complex(dA, dB) * inv2z
                dlam = dz.real
                dmu = dz.imag
                ds = (I1 * dI1 + I2 * dI2 + lam * dlam) / s
                du = dI2 * mu + I2 * dmu - dlam * J2 - lam * dJ2
                dv = dlam * J1 + lam * dJ1 - dI1 * mu - I1 * dmu
                dG.append(((du - u * ds / s) / s, (dv - v * ds / s) / s))
            dG = (dG[0][0], dG[1][0], dG[0][1], dG[1][1])
        return u / s, v / s, I1, I2, J1, J2, lam, mu, x0, y0, s, I1 * J2 - I2 * J1, dG

    def error_cross(self, st) -> float:
        """Sign-dependent half of the weighted image error of the "+" root of step ``st``.

        ``sum_i (w_i x_i - I.P_i - x0)^2 + (same in y)`` with ``w = 1 + na a + nb b``
        is ``base + 2 C`` for the "+" root and ``base - 2 C`` for the "-" root.
        """
        na, nb, I1, I2, J1, J2, _, _, x0, y0 = st[:10]
        _, _, _, _, Sax, Sbx, Saax, Sabx, Sbbx, _, Say, Sby, Saay, Saby, Sbby = self.lin
        Sxxa, Sxxb, Syya, Syyb = self.cross
        return (na * (Sxxa - I1 * Saax - I2 * Sabx - x0 * Sax)
                + nb * (Sxxb - I1 * Sabx - I2 * Sbbx - x0 * Sbx)
                + na * (Syya - J1 * Saay - J2 * Saby - y0 * Say)
                + nb * (Syyb - J1 * Saby - J2 * Sbby - y0 * Sby))


def _perspective_start(mom: _Moments, saa: float, sbb: float, n: int) -> tuple[float, float]:
    """``(alpha, beta)`` of the linear perspective fit (I, J, x0, y0, alpha, beta all free).

    Minimises ``sum_i (w_i x_i - I.P_i - x0)^2 + (same in y)`` over everything:
    with I, x0 eliminated (their optimum is the POS step) this is a 2x2 linear
    system in ``(alpha, beta)`` (an algebraic plane homography normalised at the
    centroid). Returns (0, 0) (orthographic) if it is singular.
    """
    _, _, _, Sx, Sax, Sbx, Saax, Sabx, Sbbx, Sy, Say, Sby, Saay, Saby, Sbby = mom.lin
    Sxxa, Sxxb, Syya, Syyb = mom.cross
    qx_aa, qx_ab, qx_bb, qy_aa, qy_ab, qy_bb = mom.quad
    h11, h12, h22 = qx_aa + qy_aa, qx_ab + qy_ab, qx_bb + qy_bb
    g1, g2 = Sxxa + Syya, Sxxb + Syyb
    nf = float(n)
    for mv, n1, n2, norm in ((Sax, Saax, Sabx, saa), (Sbx, Sabx, Sbbx, sbb), (Sx, Sax, Sbx, nf),
                             (Say, Saay, Saby, saa), (Sby, Saby, Sbby, sbb), (Sy, Say, Sby, nf)):
        h11 -= n1 * n1 / norm
        h12 -= n1 * n2 / norm
        h22 -= n2 * n2 / norm
        g1 -= mv * n1 / norm
        g2 -= mv * n2 / norm
    det = h11 * h22 - h12 * h12
    if not (math.isfinite(det) and det > 1e-12 * abs(h11 * h22)):
        return 0.0, 0.0
    return (-(h22 * g1 - h12 * g2) / det, -(h11 * g2 - h12 * g1) / det)


def _flip(st):
    """The "-" root of a POS step tuple."""
    na, nb, I1, I2, J1, J2, lam, mu, x0, y0, s, c3, dG = st
    if dG is not None:
        dG = (-dG[0], -dG[1], -dG[2], -dG[3])
    return -na, -nb, I1, I2, J1, J2, -lam, -mu, x0, y0, s, c3, dG


def _newton_branch(mom: _Moments, alpha: float, beta: float, rscale: float, max_iter: int,
                   tol: float):
    """Newton's method on ``G(p) - p = 0`` from ``p = (alpha, beta)``; each step keeps the root
    whose ``G(p)`` is closest in direction to the previous one (the branch stays on its side)."""
    ra, rb = alpha, beta
    st = None
    it = 0
    converged = False
    for it in range(1, max_iter + 1):
        st = mom.pos(alpha, beta, jac=True)
        if st is None:
            return None
        if ra == 0.0 and rb == 0.0:
            ra, rb = st[0], st[1]
        if st[0] * ra + st[1] * rb < 0.0:
            st = _flip(st)
        ga, gb, dG = st[0], st[1], st[12]
        na, nb = ga, gb                                   # fallback: plain substitution
        if dG is not None:
            j11, j12, j21, j22 = dG[0] - 1.0, dG[1], dG[2], dG[3] - 1.0
            det = j11 * j22 - j12 * j21
            fa, fb = ga - alpha, gb - beta
            if det != 0.0:
                da = (j22 * fa - j12 * fb) / det
                db = (j11 * fb - j21 * fa) / det
                if math.isfinite(da) and math.isfinite(db):
                    na, nb = alpha - da, beta - db
        step = math.hypot(na - alpha, nb - beta) * rscale
        if not math.isfinite(step):
            return None
        ra, rb = ga, gb
        alpha, beta = na, nb
        if step < tol:
            converged = True
            break
    return _pose_of(st) + (it, converged)


def _classic_branch(mom: _Moments, sign: float, rscale: float, max_iter: int, tol: float):
    """The paper's iteration: orthographic first step (root ``sign``), then substitution
    keeping the root with the smaller weighted image error at each step."""
    alpha = beta = 0.0
    st = None
    it = 0
    converged = False
    for it in range(1, max_iter + 1):
        st = mom.pos(alpha, beta)
        if st is None:
            return None
        g = sign if it == 1 else (1.0 if mom.error_cross(st) <= 0.0 else -1.0)
        if g < 0:
            st = _flip(st)
        step = math.hypot(st[0] - alpha, st[1] - beta) * rscale
        if not math.isfinite(step):
            return None
        alpha, beta = st[0], st[1]
        if step < tol:
            converged = True
            break
    return _pose_of(st) + (it, converged)


def _pose_of(st) -> tuple:
    """Rotation camera <- plane (rows i, j, k) and centroid position T from a POS step."""
    _, _, I1, I2, J1, J2, lam, mu, x0, y0, s, c3, _ = st
    inv_s = 1.0 / s
    inv_s2 = inv_s * inv_s
    R = ((I1 * inv_s, I2 * inv_s, lam * inv_s),
         (J1 * inv_s, J2 * inv_s, mu * inv_s),
         ((I2 * mu - lam * J2) * inv_s2, (lam * J1 - I1 * mu) * inv_s2, c3 * inv_s2))
    T = (x0 * inv_s, y0 * inv_s, inv_s)
    return R, T

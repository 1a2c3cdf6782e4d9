"""Curve parameters, forward kinematics, backbone and Jacobian of the
force-based model (eqs. (5)-(16) of the paper), vectorised over batches.

Sign convention: every argument and result here uses *positive* tensions in
newtons.  The paper's joint variable is ``f = -t``; eq. (5)'s ``-f`` therefore
reads ``+t`` below.

Per section ``i`` (base = 0 here, 1 in names and files) the model computes

* arc length, eq. (6) with ``3K``:  ``s_i = L_i - (sum of every tendon
  tension passing through section i) / (3 K_i)``.  (The paper's recursion start
  writes ``F_N / K_N``; we use ``3K`` throughout, which is what eq. (6) says for
  three springs in parallel.)
* the *bending vector* ``b_i = B_i * phi_i * (cos theta_i, sin theta_i)``,
  eqs. (9)-(15): the own tendons' moment ``r t`` summed as planar vectors at the
  tendon angles, times ``s_i``, plus the distal section's term rotated into this
  section's frame by ``Rz(-beta_{i+1})`` (eqs. (13)-(14)).  The ``paper``
  variant adds ``B_{i+1} phi_{i+1}`` literally (eq. (12)); the ``consistent``
  variant sums moments as curvatures, scaling the distal term by
  ``s_i / s_{i+1}``, which is exactly a Cosserat rod without gravity.
* ``phi_i = |b_i| / B_i``, ``theta_i = atan2(b_i)``.

The arc of a section is written in terms of the rotation vector ``w = phi *
(cos theta, sin theta)``, with even series for ``sin x / x`` and ``(1 - cos x)
/ x^2``: the straight limit ``phi -> 0`` is exact and smooth, never nudged.
All functions accept complex input, which the Jacobian uses (complex-step
differentiation: derivatives exact to rounding, no truncation error).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from .params import TENDONS_PER_SECTION, ArmParams

TENDON_ANGLES = np.arange(TENDONS_PER_SECTION) * (2.0 * np.pi / TENDONS_PER_SECTION)
_SERIES_X2 = 1e-6  # below this x^2 the 4-term series is exact to double precision
_COMPLEX_STEP = 1e-30


class TensionError(ValueError):
    """Tensions of the wrong shape, non-finite or negative."""


@dataclass(frozen=True)
class CurveParameters:
    """Per-section curve parameters, arrays of shape (M, n)."""

    arc_length: np.ndarray
    bending_angle: np.ndarray
    plane_angle: np.ndarray
    bending_vector: np.ndarray  # (M, n, 2): B * phi * (cos theta, sin theta)


@dataclass(frozen=True)
class Pose:
    """Positions (M, 3) and rotation matrices (M, 3, 3) in ``tendon_arm_base``."""

    position: np.ndarray
    rotation: np.ndarray

    def quaternion(self) -> np.ndarray:
        """(M, 4) quaternions ``(x, y, z, w)`` with ``w >= 0``."""
        return rotation_to_quaternion(self.rotation)


@dataclass(frozen=True)
class Backbone:
    """Backbone stations: ``position`` (M, S, 3), ``rotation`` (M, S, 3, 3),
    ``section`` (S,) section index (0-based, -1 for the base point),
    ``fraction`` (S,) fraction of that section, ``arc`` (M, S) arc length from the base."""

    position: np.ndarray
    rotation: np.ndarray
    section: np.ndarray
    fraction: np.ndarray
    arc: np.ndarray


def check_tensions(arm: ArmParams, tensions: np.ndarray | list[float], *,
                   allow_negative: bool = False) -> np.ndarray:
    """Validate and reshape tensions to (M, n, 3).  Accepts (9,), (M, 9), (n, 3), (M, n, 3)."""
    t = np.asarray(tensions)
    if not np.issubdtype(t.dtype, np.number):
        raise TensionError(f"tensions must be numbers, got dtype {t.dtype}")
    n = arm.n_sections
    if t.ndim == 1:
        if t.shape[0] != arm.n_tendons:
            raise TensionError(f"expected {arm.n_tendons} tensions, got {t.shape[0]}")
        t = t.reshape(1, n, TENDONS_PER_SECTION)
    elif t.ndim == 2 and t.shape == (n, TENDONS_PER_SECTION) and t.shape[1] != arm.n_tendons:
        t = t.reshape(1, n, TENDONS_PER_SECTION)
    elif t.ndim == 2:
        if t.shape[1] != arm.n_tendons:
            raise TensionError(f"expected {arm.n_tendons} tensions per row, got {t.shape[1]}")
        t = t.reshape(t.shape[0], n, TENDONS_PER_SECTION)
    elif t.ndim == 3:
        if t.shape[1:] != (n, TENDONS_PER_SECTION):
            raise TensionError(f"expected shape (M, {n}, 3), got {t.shape}")
    else:
        raise TensionError(f"tensions must have 1 to 3 dimensions, got shape {t.shape}")
    if not np.iscomplexobj(t):
        t = t.astype(float, copy=False)
        flat = t.reshape(t.shape[0], -1)
        where = "" if t.shape[0] == 1 else " in row {}"
        bad = ~np.isfinite(flat)
        if bad.any():
            row, k = (int(v) for v in np.argwhere(bad)[0])
            raise TensionError(f"tension {arm.joint_names[k]}{where.format(row)} is not finite")
        if not allow_negative and (flat < 0).any():
            row, k = (int(v) for v in np.argwhere(flat < 0)[0])
            raise TensionError(
                f"tension {arm.joint_names[k]}{where.format(row)} is negative "
                f"({float(flat[row, k])!r} N); tensions are positive newtons"
            )
    return t


def arc_lengths(arm: ArmParams, t: np.ndarray) -> np.ndarray:
    """Eq. (6) with 3K: (M, n) arc lengths from (M, n, 3) tensions."""
    per_section = t.sum(axis=2)
    through = np.flip(np.cumsum(np.flip(per_section, axis=1), axis=1), axis=1)
    return arm.lengths - through / (3.0 * arm.axial_stiffness)


def _rot2(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def bending_vectors(arm: ArmParams, t: np.ndarray, s: np.ndarray,
                    variant: str | None = None) -> np.ndarray:
    """Eqs. (9)-(15): (M, n, 2) bending vectors ``B phi (cos theta, sin theta)``."""
    variant = variant or arm.variant
    angles = TENDON_ANGLES[None, :] - arm.plane_offsets[:, None]  # (n, 3)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (n, 3, 2)
    own = np.einsum("mij,ij,ijk->mik", t, arm.tendon_radii, directions)  # moment r t, (M, n, 2)
    n = arm.n_sections
    b = [None] * n
    for i in range(n - 1, -1, -1):
        bi = s[:, i, None] * own[:, i]
        if i < n - 1:
            distal = _rot2(b[i + 1], -arm.joint_offsets[i + 1])  # eqs. (13)-(14)
            if variant == "consistent":
                distal = distal * (s[:, i] / s[:, i + 1])[:, None]
            elif variant != "paper":
                raise ValueError(f"unknown variant {variant!r}")
            bi = bi + distal
        b[i] = bi
    return np.stack(b, axis=1)


def curve_parameters(arm: ArmParams, tensions: np.ndarray | list[float],
                     variant: str | None = None) -> CurveParameters:
    """Arc length, bending angle and plane angle per section (eqs. (5)-(15))."""
    t = check_tensions(arm, tensions)
    s = arc_lengths(arm, t)
    b = bending_vectors(arm, t, s, variant)
    norm = np.sqrt(b[..., 0] ** 2 + b[..., 1] ** 2)
    phi = norm / arm.effective_bending_stiffness
    theta = np.where(norm > 0, np.arctan2(b[..., 1], b[..., 0]), 0.0)
    return CurveParameters(arc_length=s, bending_angle=phi, plane_angle=theta, bending_vector=b)


def _sinc_g1(x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin x / x`` and ``(1 - cos x) / x^2`` as functions of ``x^2`` (complex-safe).

    Below ``_SERIES_X2`` the even Taylor series is used (exact to double precision), so
    the straight limit is smooth; the series is evaluated only where it is needed."""
    small = np.real(x2) < _SERIES_X2
    any_small = bool(small.any())
    x2s = np.where(small, 1.0, x2) if any_small else x2
    x = np.sqrt(x2s)
    sinc = np.sin(x) / x
    g1 = (1.0 - np.cos(x)) / x2s
    if any_small:
        z = x2[small]
        sinc[small] = 1.0 - z / 6.0 + z * z / 120.0 - z ** 3 / 5040.0
        g1[small] = 0.5 - z / 24.0 + z * z / 720.0 - z ** 3 / 40320.0
    return sinc, g1


def arc_transform(length: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (..., 3) and rotation (..., 3, 3) of the end of a constant-curvature
    arc of ``length`` whose rotation vector in the plane is ``w = phi (cos theta,
    sin theta)``.  ``p = (lambda (1 - cos phi) cos theta, lambda (1 - cos phi) sin theta,
    -lambda sin phi)`` and ``R = Rz(theta) Ry(-phi) Rz(-theta)`` (docs/design.md §3)."""
    wx, wy = w[..., 0], w[..., 1]
    x2 = wx * wx + wy * wy
    sinc, g1 = _sinc_g1(x2)
    p = np.stack([length * g1 * wx, length * g1 * wy, -length * sinc], axis=-1)
    # Rodrigues with rotation vector k = (wy, -wx, 0)
    kx, ky = wy, -wx
    zero = np.zeros_like(kx)
    one = np.ones_like(kx)
    R = np.empty((*kx.shape, 3, 3), dtype=np.result_type(kx, float))
    R[..., 0, 0] = one - g1 * ky * ky
    R[..., 0, 1] = g1 * kx * ky
    R[..., 0, 2] = sinc * ky
    R[..., 1, 0] = g1 * kx * ky
    R[..., 1, 1] = one - g1 * kx * kx
    R[..., 1, 2] = -sinc * kx
    R[..., 2, 0] = -sinc * ky
    R[..., 2, 1] = sinc * kx
    R[..., 2, 2] = one - g1 * (kx * kx + ky * ky) + zero
    return p, R


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _section_pieces(arm: ArmParams, s: np.ndarray, b: np.ndarray, i: int):
    """Yield (start fraction, fraction, arc length (M,), rotation vector (M, 2)) per segment."""
    start = 0.0
    for frac, bk in zip(arm.segment_fractions[i], arm.segment_stiffness[i], strict=True):
        yield start, frac, s[:, i] * frac, b[:, i] * (frac / bk)
        start += frac


def _shape_inputs(arm: ArmParams, tensions, variant):
    t = check_tensions(arm, tensions, allow_negative=np.iscomplexobj(tensions))
    s = arc_lengths(arm, t)
    b = bending_vectors(arm, t, s, variant)
    return s, b


class _UniformKernel:
    """FK of arms whose sections are single constant-curvature segments, laid out
    section-major ((n, M) arrays) so that one call costs the same few dozen numpy
    operations for M = 1 or M = 10^5; plus a pure-Python path for one
    configuration, where numpy's per-call overhead would dominate."""

    def __init__(self, arm: ArmParams, variant: str) -> None:
        if variant not in ("paper", "consistent"):
            raise ValueError(f"unknown variant {variant!r}")
        n = arm.n_sections
        angles = TENDON_ANGLES[None, :] - arm.plane_offsets[:, None]
        W = np.zeros((2 * n, 3 * n))
        S = np.zeros((n, 3 * n))
        for i in range(n):
            W[i, 3 * i:3 * i + 3] = arm.tendon_radii[i] * np.cos(angles[i])
            W[n + i, 3 * i:3 * i + 3] = arm.tendon_radii[i] * np.sin(angles[i])
            S[i, 3 * i:] = 1.0 / (3.0 * arm.axial_stiffness[i])  # eq. (6) with 3K
        self.n = n
        self.W, self.S = W, S
        self.L = arm.lengths[:, None].copy()
        self.cos_beta = np.cos(arm.joint_offsets)
        self.sin_beta = np.sin(arm.joint_offsets)
        self.B_inv = (1.0 / arm.effective_bending_stiffness)[:, None]
        self.Rz_beta = np.stack([_rz(-b) for b in arm.joint_offsets])[:, None]
        self.consistent = variant == "consistent"
        # scalar copies for the pure-Python path
        self._rc = [[float(v) for v in W[i, 3 * i:3 * i + 3]] for i in range(n)]
        self._rs = [[float(v) for v in W[n + i, 3 * i:3 * i + 3]] for i in range(n)]
        self._inv3k = [float(1.0 / (3.0 * k)) for k in arm.axial_stiffness]
        self._len = [float(v) for v in arm.lengths]
        self._binv = [float(v) for v in self.B_inv[:, 0]]
        self._cb = [float(v) for v in self.cos_beta]
        self._sb = [float(v) for v in self.sin_beta]

    def bending(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc lengths s and rotation vectors (wx, wy), each (n, M), from (M, 9) tensions."""
        n = self.n
        tT = t.T
        s = self.L - self.S @ tT
        own = self.W @ tT
        bx = np.empty_like(s)
        by = np.empty_like(s)
        bx[n - 1] = s[n - 1] * own[n - 1]
        by[n - 1] = s[n - 1] * own[2 * n - 1]
        for i in range(n - 2, -1, -1):
            c, sn = self.cos_beta[i + 1], self.sin_beta[i + 1]
            dx = c * bx[i + 1] + sn * by[i + 1]  # Rz(-beta_{i+1}), eqs. (13)-(14)
            dy = c * by[i + 1] - sn * bx[i + 1]
            if self.consistent:
                ratio = s[i] / s[i + 1]
                dx, dy = dx * ratio, dy * ratio
            bx[i] = s[i] * own[i] + dx
            by[i] = s[i] * own[n + i] + dy
        return s, bx * self.B_inv, by * self.B_inv

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, M = self.n, t.shape[0]
        s, wx, wy = self.bending(t)
        x2 = wx * wx + wy * wy
        sinc, g1 = _sinc_g1(x2)
        sg = s * g1
        gxy, swx, swy = g1 * wx * wy, sinc * wx, sinc * wy
        px, py, pz = sg * wx, sg * wy, -s * sinc
        r00, r01, r02 = 1.0 - g1 * wx * wx, -gxy, -swx
        r10, r11, r12 = -gxy, 1.0 - g1 * wy * wy, -swy
        # A_i = Rz(-beta_i) R_i and Rz(-beta_i) p_i, with the joint rotation applied row-wise
        c, sn = self.cos_beta[:, None], self.sin_beta[:, None]
        A = np.empty((n, M, 3, 3), dtype=s.dtype)
        A[..., 0, 0], A[..., 0, 1], A[..., 0, 2] = c * r00 + sn * r10, c * r01 + sn * r11, \
            c * r02 + sn * r12
        A[..., 1, 0], A[..., 1, 1], A[..., 1, 2] = c * r10 - sn * r00, c * r11 - sn * r01, \
            c * r12 - sn * r02
        A[..., 2, 0], A[..., 2, 1], A[..., 2, 2] = swx, swy, 1.0 - g1 * x2
        Pb = np.empty((n, M, 3), dtype=s.dtype)
        Pb[..., 0], Pb[..., 1], Pb[..., 2] = c * px + sn * py, c * py - sn * px, pz
        # tip = A_1 (A_2 (... p_n) + p_2) + p_1, accumulated from the tip inward so that
        # the straight arm's tip is the exact sum of its arc lengths
        pos, Rc = Pb[n - 1], A[0]
        for i in range(n - 2, -1, -1):
            pos = Pb[i] + (A[i] @ pos[..., None])[..., 0]
        for i in range(1, n):
            Rc = Rc @ A[i]
        return pos, Rc

    def single(self, t: list[float]) -> tuple[list[float], list[list[float]]]:
        """The same FK for one configuration in plain floats (about 10x less overhead)."""
        n = self.n
        frames = self.local_frames(t)
        # position from the tip inward (exact sums for the straight arm), then the rotation
        px = py = pz = 0.0
        for i in range(n - 1, -1, -1):
            qx, qy, qz, a00, a01, a02, a10, a11, a12, a20, a21, a22 = frames[i]
            px, py, pz = (qx + a00 * px + a01 * py + a02 * pz,
                          qy + a10 * px + a11 * py + a12 * pz,
                          qz + a20 * px + a21 * py + a22 * pz)
            c, sn = self._cb[i], self._sb[i]
            if sn != 0.0:  # Rz(-beta_i)
                px, py = c * px + sn * py, c * py - sn * px
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        for i in range(n):
            c, sn = self._cb[i], self._sb[i]
            if sn != 0.0:  # R <- R Rz(-beta_i)
                r00, r01 = r00 * c - r01 * sn, r00 * sn + r01 * c
                r10, r11 = r10 * c - r11 * sn, r10 * sn + r11 * c
                r20, r21 = r20 * c - r21 * sn, r20 * sn + r21 * c
            _, _, _, a00, a01, a02, a10, a11, a12, a20, a21, a22 = frames[i]
            r00, r01, r02 = (r00 * a00 + r01 * a10 + r02 * a20, r00 * a01 + r01 * a11 + r02 * a21,
                             r00 * a02 + r01 * a12 + r02 * a22)
            r10, r11, r12 = (r10 * a00 + r11 * a10 + r12 * a20, r10 * a01 + r11 * a11 + r12 * a21,
                             r10 * a02 + r11 * a12 + r12 * a22)
            r20, r21, r22 = (r20 * a00 + r21 * a10 + r22 * a20, r20 * a01 + r21 * a11 + r22 * a21,
                             r20 * a02 + r21 * a12 + r22 * a22)
        return [px, py, pz], [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]


    def local_frames(self, t: list[float]) -> list[tuple[float, ...]]:
        """Each section's own transform for one configuration, in plain floats: the
        12-tuple (position x, y, z, then the rotation row by row) of its end in its start
        frame (before the joint offset Rz(-beta_i))."""
        n = self.n
        through = 0.0
        s = [0.0] * n
        ox = [0.0] * n
        oy = [0.0] * n
        for i in range(n - 1, -1, -1):
            a, b, c = t[3 * i], t[3 * i + 1], t[3 * i + 2]
            through += a + b + c
            s[i] = self._len[i] - through * self._inv3k[i]
            rc, rs = self._rc[i], self._rs[i]
            ox[i] = rc[0] * a + rc[1] * b + rc[2] * c
            oy[i] = rs[0] * a + rs[1] * b + rs[2] * c
        bx = s[n - 1] * ox[n - 1]
        by = s[n - 1] * oy[n - 1]
        wx = [0.0] * n
        wy = [0.0] * n
        wx[n - 1], wy[n - 1] = bx * self._binv[n - 1], by * self._binv[n - 1]
        for i in range(n - 2, -1, -1):
            c, sn = self._cb[i + 1], self._sb[i + 1]
            dx, dy = c * bx + sn * by, c * by - sn * bx
            if self.consistent:
                ratio = s[i] / s[i + 1]
                dx, dy = dx * ratio, dy * ratio
            bx, by = s[i] * ox[i] + dx, s[i] * oy[i] + dy
            wx[i], wy[i] = bx * self._binv[i], by * self._binv[i]
        frames = []
        for i in range(n):
            x, y = wx[i], wy[i]
            xx2 = x * x + y * y
            if xx2 < _SERIES_X2:
                sinc = 1.0 - xx2 / 6.0 + xx2 * xx2 / 120.0
                g1 = 0.5 - xx2 / 24.0 + xx2 * xx2 / 720.0
            else:
                ang = math.sqrt(xx2)
                sinc = math.sin(ang) / ang
                g1 = (1.0 - math.cos(ang)) / xx2
            si = s[i]
            gxy, swx, swy = g1 * x * y, sinc * x, sinc * y
            frames.append((si * g1 * x, si * g1 * y, -si * sinc,
                           1.0 - g1 * x * x, -gxy, -swx,
                           -gxy, 1.0 - g1 * y * y, -swy,
                           swx, swy, 1.0 - g1 * xx2))
        return frames

    def section_ends(self, t: list[float]) -> list[tuple[list[float], list[list[float]]]]:
        """Position and rotation of the end of every section in the base frame, for one
        configuration in plain floats (the frames ``backbone`` gives at fraction 1)."""
        ends = []
        px = py = pz = 0.0
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        for i, frame in enumerate(self.local_frames(t)):
            c, sn = self._cb[i], self._sb[i]
            if sn != 0.0:  # R <- R Rz(-beta_i)
                r00, r01 = r00 * c - r01 * sn, r00 * sn + r01 * c
                r10, r11 = r10 * c - r11 * sn, r10 * sn + r11 * c
                r20, r21 = r20 * c - r21 * sn, r20 * sn + r21 * c
            qx, qy, qz, a00, a01, a02, a10, a11, a12, a20, a21, a22 = frame
            px, py, pz = (px + r00 * qx + r01 * qy + r02 * qz,
                          py + r10 * qx + r11 * qy + r12 * qz,
                          pz + r20 * qx + r21 * qy + r22 * qz)
            r00, r01, r02 = (r00 * a00 + r01 * a10 + r02 * a20, r00 * a01 + r01 * a11 + r02 * a21,
                             r00 * a02 + r01 * a12 + r02 * a22)
            r10, r11, r12 = (r10 * a00 + r11 * a10 + r12 * a20, r10 * a01 + r11 * a11 + r12 * a21,
                             r10 * a02 + r11 * a12 + r12 * a22)
            r20, r21, r22 = (r20 * a00 + r21 * a10 + r22 * a20, r20 * a01 + r21 * a11 + r22 * a21,
                             r20 * a02 + r21 * a12 + r22 * a22)
            ends.append(([px, py, pz], [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]))
        return ends

_kernels: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _kernel(arm: ArmParams, variant: str | None) -> _UniformKernel | None:
    """The cached fast kernel of this arm and variant, or None for segmented sections."""
    if any(len(f) > 1 for f in arm.segment_fractions):
        return None
    per_arm = _kernels.setdefault(arm, {})
    v = variant or arm.variant
    if v not in per_arm:
        per_arm[v] = _UniformKernel(arm, v)
    return per_arm[v]


def forward_kinematics_single(arm: ArmParams, tensions) -> tuple[list[float], list[list[float]]]:
    """Tip position and rotation of one tension set as plain lists (the fastest path)."""
    k = _kernel(arm, None)
    t = [float(v) for v in tensions]
    if len(t) != arm.n_tendons or not all(math.isfinite(v) and v >= 0 for v in t):
        check_tensions(arm, np.asarray(t))  # raises with the precise reason
    if k is None:
        pose = forward_kinematics(arm, t)
        return pose.position[0].tolist(), pose.rotation[0].tolist()
    return k.single(t)


def forward_kinematics(arm: ArmParams, tensions: np.ndarray | list[float],
                       variant: str | None = None) -> Pose:
    """Tip pose for one tension set (9,) or a batch (M, 9): eq. (16), the product
    of the section transforms joined through ``Rz(-beta_i)``."""
    kernel = _kernel(arm, variant)
    if kernel is not None:
        t = check_tensions(arm, tensions, allow_negative=np.iscomplexobj(tensions))
        if t.shape[0] == 1 and not np.iscomplexobj(t):
            p1, R1 = kernel.single(t.reshape(-1).tolist())
            return Pose(position=np.array([p1]), rotation=np.array([R1]))
        p, R = kernel(t.reshape(t.shape[0], -1))
        return Pose(position=p, rotation=R)
    s, b = _shape_inputs(arm, tensions, variant)
    M = s.shape[0]
    dtype = np.result_type(s, float)
    R = np.broadcast_to(np.eye(3, dtype=dtype), (M, 3, 3)).copy()
    p = np.zeros((M, 3), dtype=dtype)
    for i in range(arm.n_sections):
        if arm.joint_offsets[i] != 0.0:
            R = R @ _rz(-arm.joint_offsets[i])
        for _start, _frac, length, w in _section_pieces(arm, s, b, i):
            dp, dR = arc_transform(length, w)
            p = p + np.einsum("mij,mj->mi", R, dp)
            R = R @ dR
    return Pose(position=p, rotation=R)


def section_end_frames(arm: ArmParams, tensions, variant: str | None = None) -> Pose:
    """Frames at the end of every section: position (M, n, 3), rotation (M, n, 3, 3)."""
    kernel = _kernel(arm, variant)
    if kernel is not None and not np.iscomplexobj(tensions):
        t = check_tensions(arm, tensions)
        if t.shape[0] == 1:  # one configuration: the plain-float path
            ends = kernel.section_ends(t.reshape(-1).tolist())
            return Pose(position=np.array([[p for p, _ in ends]]),
                        rotation=np.array([[R for _, R in ends]]))
    bb = backbone(arm, tensions, variant=variant, stations=[1.0])
    return Pose(position=bb.position[:, 1:], rotation=bb.rotation[:, 1:])


def station_fractions(stations_per_section: int = 20,
                      stations: list[float] | np.ndarray | None = None) -> np.ndarray:
    """The arc stations (fractions in (0, 1] of every section) a backbone is evaluated at:
    ``stations`` as given, or ``stations_per_section`` evenly spaced ending at 1."""
    if stations is None:
        if stations_per_section < 1:
            raise ValueError("stations_per_section must be >= 1")
        return np.arange(1, stations_per_section + 1) / stations_per_section
    fr = np.asarray(stations, dtype=float)
    if fr.ndim != 1 or fr.size == 0 or np.any((fr <= 0) | (fr > 1)):
        raise ValueError("stations must be a non-empty list of fractions in (0, 1]")
    return fr


def backbone(arm: ArmParams, tensions, variant: str | None = None,
             stations_per_section: int = 20,
             stations: list[float] | np.ndarray | None = None) -> Backbone:
    """Backbone frames at arc stations of every section (plus the base point).

    ``stations`` are fractions in (0, 1] applied to every section; by default
    ``stations_per_section`` evenly spaced fractions ending at 1.
    """
    fr = station_fractions(stations_per_section, stations)
    s, b = _shape_inputs(arm, tensions, variant)
    M, n, K = s.shape[0], arm.n_sections, fr.size
    dtype = np.result_type(s, float)
    pos = np.zeros((M, 1 + n * K, 3), dtype=dtype)
    rot = np.empty((M, 1 + n * K, 3, 3), dtype=dtype)
    rot[:, 0] = np.eye(3)
    arc = np.zeros((M, 1 + n * K), dtype=dtype)
    R = np.broadcast_to(np.eye(3, dtype=dtype), (M, 3, 3)).copy()
    p = np.zeros((M, 3), dtype=dtype)
    arc0 = np.zeros(M, dtype=dtype)
    for i in range(n):
        if arm.joint_offsets[i] != 0.0:
            R = R @ _rz(-arm.joint_offsets[i])
        sl = slice(1 + i * K, 1 + (i + 1) * K)
        st_pos = np.zeros((M, K, 3), dtype=dtype)
        st_rot = np.empty((M, K, 3, 3), dtype=dtype)
        Rs, ps = R, p
        done = np.zeros(K, dtype=bool)
        for start, frac, length, w in _section_pieces(arm, s, b, i):
            end = start + frac
            inside = (~done) & (fr <= end + 1e-12)
            if inside.any():
                tau = (fr[inside] - start) / frac  # fraction of this segment, (k,)
                dp, dR = arc_transform(length[:, None] * tau, w[:, None, :] * tau[None, :, None])
                st_pos[:, inside] = ps[:, None, :] + np.einsum("mij,mkj->mki", Rs, dp)
                st_rot[:, inside] = np.einsum("mij,mkjl->mkil", Rs, dR)
                done |= inside
            dp, dR = arc_transform(length, w)
            ps = ps + np.einsum("mij,mj->mi", Rs, dp)
            Rs = Rs @ dR
        pos[:, sl], rot[:, sl] = st_pos, st_rot
        arc[:, sl] = arc0[:, None] + s[:, i, None] * fr[None, :]
        R, p = Rs, ps
        arc0 = arc0 + s[:, i]
    section = np.concatenate([[-1], np.repeat(np.arange(n), K)])
    fraction = np.concatenate([[0.0], np.tile(fr, n)])
    return Backbone(position=pos, rotation=rot, section=section, fraction=fraction, arc=arc)


def jacobian(arm: ArmParams, tensions, variant: str | None = None,
             orientation: bool = False) -> np.ndarray:
    """Exact Jacobian of the tip position (and, with ``orientation``, the tip's
    angular velocity in the base frame) with respect to the nine tensions.

    Returns (3, 9) or (6, 9) for one tension set, (M, 3|6, 9) for a batch.  Uses
    complex-step differentiation (one batched FK call with the nine perturbed
    tension sets): exact to rounding error, unlike finite differences.
    """
    t = check_tensions(arm, tensions)
    single = np.ndim(tensions) == 1
    M, nt = t.shape[0], arm.n_tendons
    flat = t.reshape(M, nt)
    perturbed = flat[:, None, :] + 1j * _COMPLEX_STEP * np.eye(nt)[None]  # (M, 9, 9)
    pose = forward_kinematics(arm, perturbed.reshape(M * nt, nt), variant)
    dp = (pose.position.imag / _COMPLEX_STEP).reshape(M, nt, 3)
    J = np.transpose(dp, (0, 2, 1))
    if orientation:
        R = pose.rotation.real.reshape(M, nt, 3, 3)
        dR = (pose.rotation.imag / _COMPLEX_STEP).reshape(M, nt, 3, 3)
        W = np.einsum("mkij,mklj->mkil", dR, R)  # dR R^T, skew
        omega = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)  # (M, 9, 3)
        J = np.concatenate([J, np.transpose(omega, (0, 2, 1))], axis=1)
    return J[0] if single else J


def central_difference_jacobian(arm: ArmParams, tensions, step: float = 1e-3,
                                variant: str | None = None) -> np.ndarray:
    """The paper's Jacobian (Section IV): central differences with step 1e-3 N."""
    t = np.asarray(tensions, dtype=float).reshape(-1)
    E = np.eye(t.size) * step
    plus = forward_kinematics(arm, t[None] + E, variant).position
    minus = forward_kinematics(arm, t[None] - E, variant).position
    return ((plus - minus) / (2 * step)).T


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → (..., 4) quaternions (x, y, z, w), w >= 0.

    The one converter of the package: scipy's ``Rotation`` for batches; a single (3, 3)
    matrix by Shepperd's method in Python floats, the same numbers without scipy's
    per-call overhead (about 5 µs instead of 60 µs, which would be most of the fk
    node's latency for one pose).
    """
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3):
        return _quaternion_one(R.tolist())
    from scipy.spatial.transform import Rotation

    shape = R.shape[:-2]
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(*shape, 4)


def _quaternion_one(m: list[list[float]]) -> np.ndarray:
    """Shepperd's method for one matrix, in Python floats (a few microseconds)."""
    tr = m[0][0] + m[1][1] + m[2][2]
    diag = (m[0][0], m[1][1], m[2][2], tr)
    case = max(range(4), key=diag.__getitem__)
    q = [0.0, 0.0, 0.0, 0.0]
    if case == 3:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
    else:
        i, j, k = case, (case + 1) % 3, (case + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i][i] - m[j][j] - m[k][k])
        q[i] = 0.25 * s
        q[j] = (m[j][i] + m[i][j]) / s
        q[k] = (m[k][i] + m[i][k]) / s
        q[3] = (m[k][j] - m[j][k]) / s
    norm = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[3] < 0 else 1.0
    return np.array([sign * v / norm for v in q])


def tendon_lengths(arm: ArmParams, tensions, variant: str | None = None) -> np.ndarray:
    """Path length of every tendon from the base to its termination, (M, 9).

    Tendon (i, j) runs through sections 1..i at its own radius ``r_ij`` and
    angle; in a constant-curvature section of arc length ``s_k`` and bending
    angle ``phi_k`` an offset ``d`` toward the bending direction shortens the path
    by ``phi_k d`` (exact for a circular arc).  In section k the tendon's angle is
    its angle in its own section minus the joint offsets ``beta_{k+1} .. beta_i``.
    """
    t = check_tensions(arm, tensions)
    s = arc_lengths(arm, t)
    b = bending_vectors(arm, t, s, variant)
    u = b / arm.effective_bending_stiffness[None, :, None]  # phi (cos theta, sin theta)
    n = arm.n_sections
    out = np.zeros((t.shape[0], n, TENDONS_PER_SECTION))
    for i in range(n):
        angle = TENDON_ANGLES - arm.plane_offsets[i]
        for k in range(i, -1, -1):
            d = arm.tendon_radii[i][None, :, None] * np.stack(
                [np.cos(angle), np.sin(angle)], axis=-1)[None]  # (1, 3, 2)
            out[:, i] += s[:, k, None] - np.einsum("mc,mjc->mj", u[:, k], np.broadcast_to(
                d, (t.shape[0], TENDONS_PER_SECTION, 2)))
            angle = angle - arm.joint_offsets[k]
    return out.reshape(t.shape[0], -1)

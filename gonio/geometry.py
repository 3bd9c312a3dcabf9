"""Directions, tangent frames, mirror and refraction directions, and BRDF coordinates.

Everything in gonio that turns angles into vectors or back goes through this module:
the planner (light and camera directions), the BRDF models (half vectors, Fresnel
angles) and the data model (MERL table indices). It imports only numpy.

Conventions
-----------
* Angles are in radians. A direction is a unit 3-vector in the sample frame, whose
  normal is +z; every direction points *away* from the surface (incident ones too).
* theta is the polar angle from +z, in [0, pi]; phi is the azimuth from +x toward +y,
  in [0, 2 pi).
* Every function is vectorised: vectors are ``(..., 3)`` float64 arrays, angles are
  arrays broadcastable against each other, leading axes broadcast.

Decisions
---------
* Inputs are assumed to be unit vectors and are not renormalised (that would hide
  bugs and cost time); call :func:`normalize` once where vectors are built.
* Angles come from ``arctan2(hypot(x, y), z)``, never ``arccos`` of a dot product,
  so they stay accurate near the normal and at grazing. No finite input yields NaN.
* :func:`refract` reports total internal reflection with an explicit flag and a zero
  direction, at *and* beyond the critical angle (sin theta_t >= 1). Exact grazing
  incidence with eta <= 1 is therefore TIR.
* Half/difference coordinates (Rusinkiewicz 1998) are computed from ``wi + wo`` and
  ``wi - wo``. Swapping ``wi`` and ``wo`` then negates the difference vector's x and
  y components *exactly*, so reciprocity holds bit for bit in :func:`merl_index`.
  For ``wi = -wo`` (no half vector) h is taken to be +z.
* MERL bins are defined by their tabulation points (:func:`merl_angles`): the bin of an
  angle is the last tabulation point not above it. The floor is computed against
  those same floating-point positions, so ``merl_indices(*merl_angles(i)) == i``
  exactly. phi_d is reduced modulo pi (reciprocity); reduced values within
  ``1e-10`` rad below pi count as 0, so in-plane configurations (phi_d = 0 or pi up
  to rounding) land in bin 0 rather than flip between bins 0 and 179.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MERL_SHAPE",
    "Refraction",
    "cartesian_to_spherical",
    "cos_theta",
    "critical_angle",
    "directions_from_half_diff",
    "dot",
    "frame_from_normal",
    "half_diff_from_directions",
    "merl_angles",
    "merl_index",
    "merl_indices",
    "normalize",
    "reflect",
    "refract",
    "spherical_to_cartesian",
    "to_local",
    "to_world",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

MERL_SHAPE: tuple[int, int, int] = (90, 90, 180)
"""MERL table shape (theta_h, theta_d, phi_d), Matusik et al. 2003."""

_TWO_PI = 2.0 * np.pi
_HALF_PI = 0.5 * np.pi
_PHI_WRAP = 1e-10  # rad; reduced phi_d this close below pi counts as 0


def _vectors(v: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    return a


def _norm(v: FloatArray) -> FloatArray:
    """Euclidean length along the last axis, scaled so it cannot overflow."""
    m = np.max(np.abs(v), axis=-1)
    safe = np.where(m > 0.0, m, 1.0)
    return m * np.sqrt(np.sum(np.square(v / safe[..., None]), axis=-1))


def _check_eta(eta: FloatArray) -> None:
    if not np.all(eta > 0.0):  # also rejects NaN
        bad = eta[~(eta > 0.0)] if eta.ndim else eta
        raise ValueError(f"eta (far index / near index) must be > 0, got {bad}")


def dot(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Dot product along the last axis.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)
        Vectors (any unit); leading axes broadcast.

    Returns
    -------
    ndarray, shape (...)
        ``sum(a * b, axis=-1)``, in the product of the inputs' units.
    """
    return np.sum(_vectors(a, "a") * _vectors(b, "b"), axis=-1)


def cos_theta(w: ArrayLike) -> FloatArray:
    """Cosine of the polar angle of unit directions, i.e. their z component.

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Unit directions in the sample frame.

    Returns
    -------
    ndarray, shape (...)
        cos theta (dimensionless), negative below the surface.
    """
    return _vectors(w, "w")[..., 2]


def spherical_to_cartesian(theta: ArrayLike, phi: ArrayLike) -> FloatArray:
    """Unit direction from polar and azimuthal angles.

    Parameters
    ----------
    theta : array_like
        Polar angle from +z, rad.
    phi : array_like
        Azimuth from +x toward +y, rad. Broadcasts against ``theta``.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(sin theta cos phi, sin theta sin phi, cos theta)``.
    """
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    s = np.sin(theta)
    parts = np.broadcast_arrays(s * np.cos(phi), s * np.sin(phi), np.cos(theta))
    return np.stack(parts, axis=-1)


def cartesian_to_spherical(w: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Polar and azimuthal angles of directions.

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Directions; their length does not matter.

    Returns
    -------
    theta : ndarray, shape (...)
        Polar angle in [0, pi], rad, as ``arctan2(hypot(x, y), z)``.
    phi : ndarray, shape (...)
        Azimuth in [0, 2 pi), rad; 0 where x = y = 0.
    """
    w = _vectors(w, "w")
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    rho = np.hypot(x, y)
    theta = np.arctan2(rho, z)
    phi = np.arctan2(y, x)
    phi = np.where(phi < 0.0, phi + _TWO_PI, phi)
    # phi + 2 pi can round up to 2 pi; "+ 0.0" turns -0.0 into 0.0.
    phi = np.where((rho == 0.0) | (phi >= _TWO_PI), 0.0, phi) + 0.0
    return theta, phi


def normalize(v: ArrayLike) -> FloatArray:
    """Scale vectors to unit length.

    Parameters
    ----------
    v : array_like, shape (..., 3)
        Finite vectors (any unit, any magnitude: the computation is scaled and
        neither overflows nor underflows).

    Returns
    -------
    ndarray, shape (..., 3)
        Unit vectors (dimensionless).

    Raises
    ------
    ValueError
        If any vector is zero or not finite.
    """
    v = _vectors(v, "v")
    m = np.max(np.abs(v), axis=-1, keepdims=True)
    if np.any(m == 0.0):
        raise ValueError("cannot normalize a zero vector")
    if not np.all(np.isfinite(m)):
        raise ValueError("cannot normalize a vector with a non-finite component")
    s = v / m
    return s / np.sqrt(np.sum(s * s, axis=-1, keepdims=True))


def frame_from_normal(n: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Orthonormal tangent frame around a unit normal.

    Branchless construction of Duff et al. 2017, "Building an orthonormal basis,
    revisited"; valid for every unit ``n`` including -z.

    Parameters
    ----------
    n : array_like, shape (..., 3)
        Unit normals.

    Returns
    -------
    t, b : ndarray, shape (..., 3)
        Unit tangent and bitangent with ``t . n = b . n = t . b = 0`` and
        ``t x b = n`` (right-handed). For n = +z they are +x and +y.
    """
    n = _vectors(n, "n")
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.copysign(1.0, z)
    a = -1.0 / (sign + z)  # |sign + z| >= 1
    c = x * y * a
    t = np.stack((1.0 + sign * x * x * a, sign * c, -sign * x), axis=-1)
    b = np.stack((c, sign + y * y * a, -y), axis=-1)
    return t, b


def to_local(v: ArrayLike, n: ArrayLike) -> FloatArray:
    """Express world vectors in the frame (t, b, n) of :func:`frame_from_normal`.

    Parameters
    ----------
    v : array_like, shape (..., 3)
        Vectors in the world (sample) frame.
    n : array_like, shape (..., 3)
        Unit normals; n becomes +z of the local frame.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(v . t, v . b, v . n)``, same units as ``v``.
    """
    v = _vectors(v, "v")
    n = _vectors(n, "n")
    t, b = frame_from_normal(n)
    return np.stack((dot(v, t), dot(v, b), dot(v, n)), axis=-1)


def to_world(v: ArrayLike, n: ArrayLike) -> FloatArray:
    """Inverse of :func:`to_local`.

    Parameters
    ----------
    v : array_like, shape (..., 3)
        Vectors in the local frame whose +z is ``n``.
    n : array_like, shape (..., 3)
        Unit normals.

    Returns
    -------
    ndarray, shape (..., 3)
        ``v_x t + v_y b + v_z n``, same units as ``v``.
    """
    v = _vectors(v, "v")
    n = _vectors(n, "n")
    t, b = frame_from_normal(n)
    return v[..., 0:1] * t + v[..., 1:2] * b + v[..., 2:3] * n


def reflect(w: ArrayLike, n: ArrayLike) -> FloatArray:
    """Mirror direction: ``w_o = 2 (w . n) n - w``.

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Unit directions pointing away from the surface.
    n : array_like, shape (..., 3)
        Unit normals.

    Returns
    -------
    ndarray, shape (..., 3)
        Unit mirror directions, on the same side of the surface as ``w``.
    """
    w = _vectors(w, "w")
    n = _vectors(n, "n")
    return 2.0 * dot(w, n)[..., None] * n - w


class Refraction(NamedTuple):
    """Result of :func:`refract`."""

    direction: FloatArray
    """Unit transmitted directions, shape (..., 3); the zero vector where ``tir``."""
    tir: NDArray[np.bool_]
    """True where there is no transmitted ray (total internal reflection), shape (...)."""


def refract(w: ArrayLike, n: ArrayLike, eta: ArrayLike) -> Refraction:
    """Transmitted direction through a smooth interface (Snell's law).

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Unit directions pointing away from the surface on the near side. If
        ``w . n < 0`` the near side is the one ``-n`` points into, and ``-n`` is used.
    n : array_like, shape (..., 3)
        Unit normals.
    eta : array_like
        Refractive index of the far side over that of the near side (dimensionless,
        > 0); broadcasts against the leading axes.

    Returns
    -------
    Refraction
        ``direction``: unit vectors pointing away from the surface into the far side,
        ``wt = -w / eta + (cos_i / eta - cos_t) n_eff`` with sin_t = sin_i / eta;
        computed as ``-(w - cos_i n_eff) / eta - cos_t n_eff``, which never overflows.
        ``tir``: True where sin_t >= 1 (at and beyond the critical angle), where
        ``direction`` is the zero vector.

    Raises
    ------
    ValueError
        If any ``eta <= 0`` or NaN.
    """
    w = _vectors(w, "w")
    n = _vectors(n, "n")
    eta = np.asarray(eta, dtype=np.float64)
    _check_eta(eta)
    cos_i = dot(w, n)
    n_eff = np.where((cos_i < 0.0)[..., None], -n, n)
    cos_i = np.abs(cos_i)
    w_perp = w - cos_i[..., None] * n_eff
    sin_i = _norm(w_perp)
    tir = sin_i >= eta  # sin_t = sin_i / eta >= 1, compared without dividing
    eta_ok = np.where(tir, 1.0, eta)
    sin_t = np.minimum(sin_i, eta_ok) / eta_ok
    cos_t = np.sqrt(np.maximum(0.0, (1.0 - sin_t) * (1.0 + sin_t)))
    wt = -w_perp / eta_ok[..., None] - cos_t[..., None] * n_eff
    return Refraction(np.where(tir[..., None], 0.0, wt), tir)


def critical_angle(eta: ArrayLike) -> FloatArray:
    """Angle of incidence at which total internal reflection begins.

    Parameters
    ----------
    eta : array_like
        Far index over near index (dimensionless, > 0).

    Returns
    -------
    ndarray
        ``arcsin(eta)`` in rad for eta < 1 (going from dense to thin); pi/2 for
        eta >= 1, where TIR cannot occur.

    Raises
    ------
    ValueError
        If any ``eta <= 0`` or NaN.
    """
    eta = np.asarray(eta, dtype=np.float64)
    _check_eta(eta)
    return np.where(eta < 1.0, np.arcsin(np.minimum(eta, 1.0)), _HALF_PI)


def _half_diff_parts(
    wi: ArrayLike, wo: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """theta_h, phi_h and the difference vector d = R_y(-theta_h) R_z(-phi_h) wi.

    d's x, y come from rotating u = (wi - wo) / 2 (the part of wi across h), which is
    exactly antisymmetric under swapping wi and wo; d_z = |wi + wo| / 2 = wi . h for
    unit inputs. Where wi + wo = 0, h = +z, the rotation is the identity and d = wi.
    """
    wi = _vectors(wi, "wi")
    wo = _vectors(wo, "wo")
    s = wi + wo
    u = 0.5 * (wi - wo)
    degenerate = np.all(s == 0.0, axis=-1)
    theta_h, phi_h = cartesian_to_spherical(s)
    theta_h = np.where(degenerate, 0.0, theta_h)  # s = (0, 0, -0.0) would give pi
    ct, st, cp, sp = np.cos(theta_h), np.sin(theta_h), np.cos(phi_h), np.sin(phi_h)
    x1 = cp * u[..., 0] + sp * u[..., 1]
    dy = cp * u[..., 1] - sp * u[..., 0]
    dx = ct * x1 - st * u[..., 2]
    dz = np.where(degenerate, u[..., 2], 0.5 * _norm(s))
    return theta_h, phi_h, dx, dy, dz


def half_diff_from_directions(
    wi: ArrayLike, wo: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Rusinkiewicz half/difference angles of direction pairs.

    Parameters
    ----------
    wi, wo : array_like, shape (..., 3)
        Unit incident and outgoing directions, both pointing away from the surface.

    Returns
    -------
    theta_h, phi_h : ndarray, shape (...)
        Spherical angles of h = normalize(wi + wo), rad; h = +z where wi + wo = 0.
    theta_d, phi_d : ndarray, shape (...)
        Spherical angles of d = R_y(-theta_h) R_z(-phi_h) wi, rad;
        theta_d in [0, pi/2] unless wi = -wo, phi_d in [0, 2 pi). Swapping wi and
        wo leaves theta_h, phi_h, theta_d unchanged and adds pi to phi_d.

    Notes
    -----
    As wi -> -wo the half vector is ill-conditioned: rounding in the inputs moves
    it by about 1e-16 / |wi + wo| rad, and the round trip through
    :func:`directions_from_half_diff` is only that accurate. To bin pairs into the
    MERL table use :func:`merl_index`, which is exactly reciprocal; composing this
    function with :func:`merl_indices` can split (wi, wo) and (wo, wi) across a
    phi_d bin edge by rounding.
    """
    theta_h, phi_h, dx, dy, dz = _half_diff_parts(wi, wo)
    theta_d, phi_d = cartesian_to_spherical(np.stack((dx, dy, dz), axis=-1))
    return theta_h, phi_h, theta_d, phi_d


def _from_half_frame(
    v: FloatArray, ct: FloatArray, st: FloatArray, cp: FloatArray, sp: FloatArray
) -> FloatArray:
    """Apply R_z(phi_h) R_y(theta_h) to v, given the angles' cosines and sines."""
    x1 = ct * v[..., 0] + st * v[..., 2]
    z1 = ct * v[..., 2] - st * v[..., 0]
    y1 = v[..., 1]
    return np.stack(np.broadcast_arrays(cp * x1 - sp * y1, sp * x1 + cp * y1, z1), axis=-1)


def directions_from_half_diff(
    theta_h: ArrayLike, phi_h: ArrayLike, theta_d: ArrayLike, phi_d: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`half_diff_from_directions`.

    Parameters
    ----------
    theta_h, phi_h, theta_d, phi_d : array_like
        Half and difference angles, rad; broadcast against each other.

    Returns
    -------
    wi, wo : ndarray, shape (..., 3)
        ``wi = R_z(phi_h) R_y(theta_h) d`` and ``wo`` the same for
        ``d' = (-d_x, -d_y, d_z)``, d the unit vector at (theta_d, phi_d). Either
        may lie below the surface; the caller decides whether that is allowed.
    """
    theta_h = np.asarray(theta_h, dtype=np.float64)
    phi_h = np.asarray(phi_h, dtype=np.float64)
    d = spherical_to_cartesian(theta_d, phi_d)
    trig = (np.cos(theta_h), np.sin(theta_h), np.cos(phi_h), np.sin(phi_h))
    wi = _from_half_frame(d, *trig)
    wo = _from_half_frame(d * np.array([-1.0, -1.0, 1.0]), *trig)
    return wi, wo


def _merl_theta_h(i: FloatArray) -> FloatArray:
    return np.square(i / 90.0) * _HALF_PI


def _merl_theta_d(i: FloatArray) -> FloatArray:
    return i / 90.0 * _HALF_PI


def _merl_phi_d(i: FloatArray) -> FloatArray:
    return i / 180.0 * np.pi


def _bin(
    value: FloatArray, estimate: FloatArray, count: int, position: Callable[..., FloatArray]
) -> IntArray:
    """Largest k in [0, count) with position(k) <= value (estimate = floor guess)."""
    k = np.clip(np.floor(estimate), 0.0, count - 1.0)
    k = np.where((k + 1.0 < count) & (position(k + 1.0) <= value), k + 1.0, k)
    k = np.where((k > 0.0) & (position(k) > value), k - 1.0, k)
    return k.astype(np.intp)


def merl_indices(
    theta_h: ArrayLike, theta_d: ArrayLike, phi_d: ArrayLike
) -> tuple[IntArray, IntArray, IntArray]:
    """MERL table bin of half/difference angles (Matusik et al. 2003 layout).

    Parameters
    ----------
    theta_h, theta_d, phi_d : array_like
        Finite half and difference angles, rad; broadcast against each other.

    Returns
    -------
    i_h, i_d, i_p : ndarray of intp, shape (...)
        ``floor(90 sqrt(theta_h / (pi/2)))``, ``floor(theta_d / (pi/2) 90)`` and
        ``floor((phi_d mod pi) / pi 180)``, clipped to [0, 89], [0, 89], [0, 179]
        (angles outside the table go to its edge; theta_h < 0 to 0). The floors are
        taken against the tabulation points of :func:`merl_angles`, so those map
        exactly to their own bin; phi_d mod pi within 1e-10 rad of pi counts as 0.

    Raises
    ------
    ValueError
        If any angle is not finite.
    """
    th, td, pd = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (theta_h, theta_d, phi_d))
    )
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(td)) and np.all(np.isfinite(pd))):
        raise ValueError("MERL angles must be finite")
    th = np.clip(th, 0.0, _HALF_PI)
    td = np.clip(td, 0.0, _HALF_PI)
    pd = np.mod(pd, np.pi)
    pd = np.where(pd > np.pi - _PHI_WRAP, 0.0, pd)
    n_h, n_d, n_p = MERL_SHAPE
    i_h = _bin(th, n_h * np.sqrt(th / _HALF_PI), n_h, _merl_theta_h)
    i_d = _bin(td, td / _HALF_PI * n_d, n_d, _merl_theta_d)
    i_p = _bin(pd, pd / np.pi * n_p, n_p, _merl_phi_d)
    return i_h, i_d, i_p


def merl_angles(
    i_h: ArrayLike, i_d: ArrayLike, i_p: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Tabulation points of MERL bins: the angles at which the table was sampled.

    Parameters
    ----------
    i_h, i_d, i_p : array_like of int
        Bin indices in [0, 89], [0, 89], [0, 179]; broadcast against each other.

    Returns
    -------
    theta_h, theta_d, phi_d : ndarray, shape (...)
        ``(i_h / 90)^2 pi/2``, ``i_d / 90 pi/2`` and ``i_p / 180 pi``, rad. These are
        the lower edges of the bins, so ``merl_indices(*merl_angles(i)) == i``.
    """
    i_h, i_d, i_p = np.broadcast_arrays(*(np.asarray(i, dtype=np.float64) for i in (i_h, i_d, i_p)))
    return _merl_theta_h(i_h), _merl_theta_d(i_d), _merl_phi_d(i_p)


def merl_index(wi: ArrayLike, wo: ArrayLike) -> IntArray:
    """Flat MERL table index of direction pairs.

    Parameters
    ----------
    wi, wo : array_like, shape (..., 3)
        Unit incident and outgoing directions, pointing away from the surface.

    Returns
    -------
    ndarray of intp, shape (...)
        ``i_p + 180 (i_d + 90 i_h)`` for the bins of
        :func:`half_diff_from_directions`'s angles. phi_d modulo pi is taken from
        the half plane d_y >= 0 of the difference vector, so the index is exactly
        the same for (wi, wo) and (wo, wi).
    """
    theta_h, _, dx, dy, dz = _half_diff_parts(wi, wo)
    theta_d = np.arctan2(np.hypot(dx, dy), dz)
    phi_d = np.arctan2(np.abs(dy), np.where(dy < 0.0, -dx, dx))  # in [0, pi]
    i_h, i_d, i_p = merl_indices(theta_h, theta_d, phi_d)
    return i_p + MERL_SHAPE[2] * (i_d + MERL_SHAPE[1] * i_h)

"""Textbook forms of every model, written independently of gonio.brdf.

They work in angles (arccos, tan, complex Snell's law) the way the papers write
them, so they are only used at moderate angles, where those forms are accurate.
Each returns f_r with shape (N, C).
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf


def _chan(x) -> np.ndarray:
    return np.atleast_1d(np.asarray(x, dtype=float))[None, :]


def _theta(w):
    return np.arccos(np.clip(w[:, 2], -1, 1))


def _phi(w):
    return np.arctan2(w[:, 1], w[:, 0])


def cos_alpha(wi, wo):
    """cos of the angle between w_o and the mirror direction (theta_i, phi_i + pi)."""
    ti, pi_, to, po = _theta(wi), _phi(wi), _theta(wo), _phi(wo)
    return np.maximum(
        np.sin(ti) * np.sin(to) * np.cos(po - pi_ - np.pi) + np.cos(ti) * np.cos(to), 0
    )


def half(wi, wo):
    h = wi + wo
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def schlick(c, f0):
    return _chan(f0) + (1 - _chan(f0)) * (1 - c[:, None]) ** 5


def fresnel_complex(c, eta, k):
    """Unpolarised reflectance from the complex Fresnel amplitudes (outside index 1)."""
    n = _chan(eta) + 1j * _chan(k)
    c = c[:, None].astype(complex)
    sin2 = 1 - c * c
    cos_t = np.sqrt(1 - sin2 / (n * n))
    rs = (c - n * cos_t) / (c + n * cos_t)
    rp = (n * c - cos_t) / (n * c + cos_t)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def lambert(wi, wo, rho):
    return np.ones((len(wi), 1)) * _chan(rho) / np.pi


def phong_original(wi, wo, k_d, k_s, n):
    return _chan(k_d) + _chan(k_s) * (cos_alpha(wi, wo) ** n / np.cos(_theta(wi)))[:, None]


def phong_reciprocal(wi, wo, k_d, k_s, n):
    return _chan(k_d) + _chan(k_s) * (cos_alpha(wi, wo) ** n)[:, None]


def phong(wi, wo, rho_d, rho_s, n):
    lobe = (n + 2) / (2 * np.pi) * cos_alpha(wi, wo) ** n
    return _chan(rho_d) / np.pi + _chan(rho_s) * lobe[:, None]


def blinn_phong(wi, wo, rho_d, rho_s, n):
    th = np.arccos(half(wi, wo)[:, 2])
    norm = (n + 2) * (n + 4) / (8 * np.pi * (2 ** (-n / 2) + n))
    return _chan(rho_d) / np.pi + _chan(rho_s) * (norm * np.cos(th) ** n)[:, None]


def _tan2(w):
    return np.tan(_theta(w)) ** 2


def ggx_d(th, a):
    return a**2 / (np.pi * np.cos(th) ** 4 * (a**2 + np.tan(th) ** 2) ** 2)


def beckmann_d(th, a):
    return np.exp(-(np.tan(th) ** 2) / a**2) / (np.pi * a**2 * np.cos(th) ** 4)


def ggx_g1(w, a):
    return 2 / (1 + np.sqrt(1 + a**2 * _tan2(w)))


def beckmann_g1(w, a, walter=False):
    with np.errstate(divide="ignore"):
        b = 1 / (a * np.tan(_theta(w)))
    if walter:
        return np.where(b < 1.6, (3.535 * b + 2.181 * b**2) / (1 + 2.276 * b + 2.577 * b**2), 1.0)
    return 2 / (1 + erf(b) + np.exp(-(b**2)) / (b * np.sqrt(np.pi)))


def microfacet(wi, wo, params, distribution, fresnel="schlick", g1="walter"):
    a = params["alpha"]
    h = half(wi, wo)
    th = np.arccos(h[:, 2])
    if distribution == "ggx":
        d, g = ggx_d(th, a), ggx_g1(wi, a) * ggx_g1(wo, a)
    else:
        walter = g1 == "walter"
        d, g = beckmann_d(th, a), beckmann_g1(wi, a, walter) * beckmann_g1(wo, a, walter)
    c = np.sum(wi * h, axis=1)
    if fresnel == "schlick":
        f = schlick(c, params["f0"])
    elif fresnel == "conductor":
        f = fresnel_complex(c, params["eta"], params["k"])
    else:
        f = fresnel_complex(c, params["eta"], 0.0)
    return (d * g / (4 * wi[:, 2] * wo[:, 2]))[:, None] * f


def cook_torrance(wi, wo, m, f0):
    h = half(wi, wo)
    ch, ci, co = h[:, 2], wi[:, 2], wo[:, 2]
    vh = np.sum(wo * h, axis=1)
    g = np.minimum(1, np.minimum(2 * ch * co / vh, 2 * ch * ci / vh))
    d = beckmann_d(np.arccos(ch), m)
    return (d * g / (4 * ci * co))[:, None] * schlick(vh, f0)


def ward(wi, wo, rho_s, alpha_x, alpha_y=None):
    ay = alpha_x if alpha_y is None else alpha_y
    h = wi + wo
    hn = half(wi, wo)
    th, ph = np.arccos(hn[:, 2]), np.arctan2(hn[:, 1], hn[:, 0])
    expo = -(np.tan(th) ** 2) * (np.cos(ph) ** 2 / alpha_x**2 + np.sin(ph) ** 2 / ay**2)
    lobe = np.sum(h * h, axis=1) / (np.pi * alpha_x * ay * h[:, 2] ** 4) * np.exp(expo)
    return lobe[:, None] * _chan(rho_s)


def oren_nayar(wi, wo, rho, roughness):
    s2 = roughness**2
    a = 1 - 0.5 * s2 / (s2 + 0.33)
    b = 0.45 * s2 / (s2 + 0.09)
    ti, to = _theta(wi), _theta(wo)
    dphi = _phi(wi) - _phi(wo)
    al, be = np.maximum(ti, to), np.minimum(ti, to)
    term = a + b * np.maximum(0, np.cos(dphi)) * np.sin(al) * np.tan(be)
    return _chan(rho) / np.pi * term[:, None]


def retro(wi, wo, rho_r, n):
    d = np.maximum(np.sum(wi * wo, axis=1), 0)
    return _chan(rho_r) * ((n + 2) / (2 * np.pi) * d**n)[:, None]


def reference(name, options, params, wi, wo):
    """The textbook value of a registered model (sums term by term are not needed)."""
    simple = {
        "lambert": lambert,
        "phong-original": phong_original,
        "phong-reciprocal": phong_reciprocal,
        "phong": phong,
        "blinn-phong": blinn_phong,
        "cook-torrance": cook_torrance,
        "ward": ward,
        "oren-nayar": oren_nayar,
        "retro": retro,
    }
    if name in simple:
        return simple[name](wi, wo, **params)
    return microfacet(wi, wo, params, name, **options)

"""The GDI/AGDI attitude law's equations in plain numpy, one state at a time: eqs (15)-(17)
(``F`` and ``G``), (36)-(42) (the particular torque with the Moore-Penrose and the scaled
inverse), for the tests, ``quad-gym reproduce`` and plots. The compiled controller is
:mod:`baselines.agdi`; these are its reference, not its implementation."""

from __future__ import annotations

import math

import numpy as np

from quad_gym.vehicle import X4_FLYER, Vehicle

from .agdi import AGDIGains

__all__ = ["scaled_inverse", "null_projector", "particular_torques", "attitude_F_G"]



def scaled_inverse(A, nu) -> np.ndarray:
    """Dynamically scaled generalised inverse of a row vector, eq (41):
    ``A* = A^T (A A^T + nu)^-1``. ``A`` (3,) or (1, 3); returns (3,). ``nu = 0`` gives the
    Moore-Penrose inverse ``A+`` (0 for ``A = 0``)."""
    a = np.asarray(A, dtype=np.float64).reshape(-1)
    aa = float(a @ a)
    if aa + nu == 0.0:
        return np.zeros_like(a)
    return a / (aa + float(nu))


def null_projector(A, A_inv) -> np.ndarray:
    """Null projector ``P = I - A_inv A`` (eq 39 with ``A_inv = A+``; the scaled version
    with ``A_inv = A*``). Returns (3, 3)."""
    a = np.asarray(A, dtype=np.float64).reshape(-1)
    ai = np.asarray(A_inv, dtype=np.float64).reshape(-1)
    return np.eye(a.size) - np.outer(ai, a)


def _gamma(phi, theta):
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([[1.0, sf * st / ct, cf * st / ct], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def attitude_F_G(att, rates, vehicle: Vehicle = X4_FLYER):
    """``F`` and ``G`` of eqs (15)-(17) at Euler angles ``att`` and body rates ``rates``:
    ``theta'' = F + G tau`` with ``F = Gamma' Omega - Gamma J^-1 (Omega x J Omega)``,
    ``G = Gamma J^-1``. Returns (F (3,), G (3, 3)); the Euler rates are ``Gamma Omega``."""
    phi, theta = float(att[0]), float(att[1])
    om = np.asarray(rates, dtype=np.float64)
    J = vehicle.inertia
    Jinv = np.linalg.inv(J)
    gam = _gamma(phi, theta)
    dphi, dtheta = (gam @ om)[:2]
    # Gamma' along the Euler rates (dphi, dtheta), analytic.
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    tt, sec = st / ct, 1.0 / ct
    gdot = np.array([
        [0.0, cf * tt * dphi + sf * sec**2 * dtheta, -sf * tt * dphi + cf * sec**2 * dtheta],
        [0.0, -sf * dphi, -cf * dphi],
        [0.0, cf * sec * dphi + sf * sec * tt * dtheta, -sf * sec * dphi + cf * sec * tt * dtheta],
    ])
    F = gdot @ om - gam @ Jinv @ np.cross(om, J @ om)
    G = gam @ Jinv
    return F, G


def particular_torques(att, rates, att_d, att_d_dot, att_d_ddot, gains: AGDIGains | None = None,
                       vehicle: Vehicle = X4_FLYER, nu: float = 1.0) -> dict:
    """The GDI particular torque on one state, plain Moore-Penrose next to scaled.

    ``att``, ``rates``: measured Euler angles and body rates; ``att_d``, ``att_d_dot``,
    ``att_d_ddot``: desired attitude and its derivatives. Returns a dict with ``A`` (3,)
    and ``B`` of eqs (36)-(37), ``tau_pinv = A+ B`` (eq 38, blows up as e_a -> 0 with
    e_a' != 0) and ``tau_scaled = A* B`` (eq 42, bounded), ``chi``, ``chi_dot``.
    """
    g = AGDIGains() if gains is None else gains
    att = np.asarray(att, dtype=np.float64)
    att_d = np.asarray(att_d, dtype=np.float64)
    e = att - att_d
    e[2] = (e[2] + math.pi) % (2.0 * math.pi) - math.pi
    F, G = attitude_F_G(att, rates, vehicle)
    edot = _gamma(att[0], att[1]) @ np.asarray(rates, dtype=np.float64) - np.asarray(att_d_dot, dtype=np.float64)
    Dm = np.diag([g.kappa1, g.kappa2, g.kappa3])
    chi = float(e @ Dm @ e)
    chi_dot = float(2.0 * e @ Dm @ edot)
    A = 2.0 * e @ Dm @ G
    B = float(-2.0 * edot @ Dm @ edot - g.a1 * chi_dot - g.a2 * chi - 2.0 * e @ Dm @ F
              + 2.0 * e @ Dm @ np.asarray(att_d_ddot, dtype=np.float64))
    return {
        "A": A,
        "B": B,
        "chi": chi,
        "chi_dot": chi_dot,
        "tau_pinv": scaled_inverse(A, 0.0) * B,
        "tau_scaled": scaled_inverse(A, nu) * B,
    }

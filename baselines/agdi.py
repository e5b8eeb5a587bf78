"""AGDI and GDI: the paper's two-loop controller (sections IV-VI), written z-up.

``AGDI`` is the paper's Adaptive Generalized Dynamic Inversion controller; ``GDI`` is the
same controller without the adaptive sliding-mode term of eq (53) (the paper's own
ablation). Both are batched: ``compute(measured (N, 12), reference (N, 12)) -> omega
(N, 4)`` evaluates the whole batch in one ``@njit`` kernel (:func:`_agdi_kernel`), a
loop over envs with scalar arithmetic and no allocation; every internal state (command
filter, nu, C_hat, int chi, previous projector, mass estimate) lives in ``self._state`` (N, 22).
Frames and layouts: ``docs/conventions.md``. Design notes, every paper ambiguity and what
was chosen, and the measured behaviour: ``docs/agdi.md`` (summarised below).

Structure, one control step (equation numbers of the paper)
------------------------------------------------------------

1. **Outer PD loop, eqs (18), (19), (26).** Commanded accelerations
   ``a_cmd = a_ref - c1 (v - v_ref) - c2 (p - p_ref)`` (x; c3, c4 for y; c5, c6 for z).
   The horizontal part is scaled to ``|a_xy| <= acc_xy_max`` (direction kept).
2. **Thrust, eqs (27)-(28) z-up**, without the printed leading minus (which asks for
   negative thrust in hover): ``T = m (a_cmd,z + g) / (c(theta) c(phi))`` with the
   measured angles (``c(theta)c(phi)`` floored at 0.5), clamped to
   ``[thrust_min_ratio m g, thrust_max_ratio 4 b omega_max^2]`` so the mixer keeps
   roll/pitch margin. Two deviations, on in ``agdi``, off (0) in ``agdi_nominal``, ``agdi_paper``
   and ``gdi``: an online mass estimate ``m_hat = m (1 + rho)``,
   ``rho' = -(ki_z / g)(z - z_ref)``, ``|rho| <= mass_est_max``, frozen after a thrust-limit
   or mixer saturation, replaces m here and in step 3; beyond 60 deg tilt the thrust is
   scaled by ``1 - w (1 - 2 c(theta)c(phi))`` (``w = tilt_thrust_taper``), so that it no
   longer pushes towards the ground when inverted (docs/agdi.md, "Model error").
3. **Desired roll/pitch, eqs (20)-(23) z-up.** ``f(theta, phi) = T/m [c(psi)s(theta)c(phi)
   + s(psi)s(phi), s(psi)s(theta)c(phi) - c(psi)s(phi)]`` (the horizontal part of
   ``R e_z T/m``, eq 20 with its z-down sign flipped). Linearised about the measured
   (theta, phi): ``f ~ N + M [dtheta, dphi]`` with ``N = f(theta, phi)`` and
   ``M = df/d(theta, phi)`` (derived here; the printed M has rows/columns swapped and N
   a typo). The 2x2 system ``M [dtheta, dphi] = a_cmd,xy - N`` is solved directly
   (``det M = -(T/m)^2 c(theta) c(phi)^2``) instead of the coupled eqs (24)-(25); this is
   one Newton step towards the exact inversion, exact at its fixed point. Beyond 60 deg
   measured tilt the linearisation point is level attitude. ``theta_d = theta + dtheta``,
   ``phi_d = phi + dphi``, each clamped to ``+-tilt_max_deg``.
4. **Command filter** (not in the paper, which needs but never defines the desired
   attitude's derivatives, eqs 34, 37): a second-order low-pass per axis on
   (phi_d, theta_d), ``x'' = wn^2 (u - x) - 2 zeta wn x'``, discretised exactly (ZOH),
   gives the filtered phi_d, theta_d with their first and second derivatives. Yaw comes
   from the reference: ``psi_d, psi_d', psi_d''`` = reference yaw, yaw rate, yaw
   acceleration. The yaw error is wrapped to (-pi, pi].
5. **Attitude constraint, eqs (15)-(17), (29)-(37).** ``e_a = theta - theta_d``,
   ``chi = e_a^T D e_a`` with ``D = diag(kappa1, kappa2, kappa3)`` (eq 31 prints kappa1
   twice; the yaw weight is kappa3). ``F = Gamma' Omega - Gamma J^-1 (Omega x J Omega)``,
   ``G = Gamma J^-1`` (eqs 16-17, nominal J), ``A = 2 e_a^T D G`` (eq 36), and B of
   eq (37). The constraint ``chi'' + a1 chi' + a2 chi = 0`` (eq 32) reads ``A tau = B``.
6. **Dynamically scaled inverse, eqs (40)-(42).** ``A* = A^T / (A A^T + nu)``; nu follows
   ``nu' = -nu + gamma |e_r|^2 / max(|e_a|^2, ea_guard)``, integrated exactly over the
   control step (input held), so nu stays positive; ``e_r = Omega - Omega_d``,
   ``Omega_d = Gamma^-1 theta_d'`` (the paper's undefined x_rd).
7. **Null-space control, eqs (43)-(52).** ``Pz = -P J Pbar^-1 P (Pbar Delta_r + 0.5 w_P
   P' e_r + 0.5 Q e_r)`` with ``Pbar = P + eps I``, ``Q = diag(q_rp, q_rp, q_yaw)``,
   ``Delta_r = J^-1 (A* B - Omega x J Omega) - Omega_d'`` (the body-rate error dynamics
   without the null term: our reading of the undefined Delta of eqs 43/46), and the
   leading P added so the term stays in the null space (the printed eq 52 does not,
   unless J is a multiple of I). P is the scaled projector ``I - A* A`` (default,
   ``projector="scaled"``, continuous: it tends to I as the error vanishes) or the exact
   ``I - A+ A`` (``projector="exact"``). P' is a backward difference of P, low-passed
   with time constant ``pdot_tau`` and weighted by ``pdot_weight`` (0 drops it).
8. **Sliding-mode term (AGDI only), eqs (53)-(56).** ``u_eq = A* B + Pz``,
   ``C = |u_eq| C_hat + eta``, ``C_hat' = -g1 C_hat + g2 eps0 |u_eq| |s|`` (exact over the
   step, then projected onto ``[0, chat_max]``: not in the paper; unbounded, C_hat and
   the torque feed each other through ``|u_eq|`` and diverged under rotor lag),
   ``s = chi' + a1 chi + a2 int chi dt`` and ``tau* = u_eq - C A* sat(s / Phi)``
   (boundary layer ``phi_bl`` instead of sign(s), which chatters). Note: chi >= 0, so
   int chi only grows and s stays positive after the first transient; the "sliding" term
   is then a continuous extra gain ``-C A*``, which near zero error is a proportional
   attitude feedback ``-2 C G^T D e_a / nu`` (see docs/agdi.md).
9. **Mixer.** ``[T, tau*]`` -> rotor speeds through :func:`baselines.mixer.mix_one` with
   the nominal parameters (thrust first, roll/pitch together, yaw last).

The returned array is ``self.omega``, overwritten by the next call (copy it to keep it).
Diagnostics per env are kept in ``self.diag`` (see :class:`D` for the columns) and
exposed as properties (``nu``, ``c_hat``, ``s``, ``chi``, ``att_des`` ...), limit flags in
``self.flags`` (mixer, acceleration, tilt, thrust); ``self.saturated`` is the mixer flag
and ``self.attitude_desired`` (the base class's attitude for the attitude RMSE) is the
attitude the *position loop* commands: the outer loop's (phi_d, theta_d) after the tilt
limit and before the command filter, with the reference yaw. This is what PID and SE(3)
report too, so attitude RMSEs compare like with like; the inner loop's own tracking
error against the filtered command is ``diag[:, D.E_A]`` (far smaller, since the filter
makes the command trackable).

The default gains come from the tuner (then ``baselines/tune_agdi.py``, now ``python -m baselines.tuning.agdi``) (objective and protocol
documented there), stored in ``baselines/tuned/agdi.json``; the dataclass defaults are a
copy of that file's ``"gains"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from quad_gym._jit import inlined
from quad_gym.envs import layout as L
from quad_gym.vehicle import P_B, P_OMEGA_MAX, X4_FLYER, Vehicle, make_vehicle

from .base import TUNED_DIR, Controller, Gains, validate_gains
from .common import vehicle_terms, wrap_pi
from .mixer import command_wrench

__all__ = [
    "AGDI",
    "AGDIPaper",
    "AGDINominal",
    "GDI",
    "MODEL_ERROR_OFF",
    "paper_gains",
    "sampled_stiffness_limit",
    "nu_floor_for_stability",
    "inertia_scale",
    "gains_for_vehicle",
    "AGDIGains",
    "D",
]



@dataclass(frozen=True)
class AGDIGains(Gains):
    """Gains of :class:`AGDI` / :class:`GDI` (SI units, angles in rad unless ``_deg``).

    Every field must be finite; fields in ``_nonneg`` may be 0, all others must be > 0.
    An invalid value raises ``ValueError`` naming the field. The paper gives none of
    these values; the defaults are a copy of ``baselines/tuned/agdi.json`` (the tuner's output).
    """

    # Outer PD loop, eqs (18), (19), (26): acceleration per unit velocity / position error.
    c1: float = 5.0  # 1/s, x velocity
    c2: float = 14.42630094517008  # 1/s^2, x position
    c3: float = 5.0  # 1/s, y velocity
    c4: float = 14.42630094517008  # 1/s^2, y position
    c5: float = 9.20795969853506  # 1/s, z velocity
    c6: float = 40.0  # 1/s^2, z position
    # Limits (not in the paper).
    acc_xy_max: float = 6.0  # m/s^2, horizontal commanded acceleration
    tilt_max_deg: float = 30.0  # deg, on phi_d and theta_d each
    thrust_min_ratio: float = 0.2  # fraction of m g
    thrust_max_ratio: float = 0.85  # fraction of the four rotors' maximum thrust
    # Second-order command filter on (phi_d, theta_d).
    filt_wn: float = 17.0  # rad/s
    filt_zeta: float = 1.0
    # Attitude constraint, eqs (31)-(32).
    kappa1: float = 1.0  # roll weight
    kappa2: float = 1.0  # pitch weight
    kappa3: float = 0.12263599040134157  # yaw weight (eq 31 prints kappa1 twice)
    a1: float = 26.93703287854076  # 1/s
    a2: float = 182.4091975876691  # 1/s^2
    # Dynamic scaling, eqs (40)-(41).
    gamma: float = 0.004570282298537772
    nu0: float = 2.057363866299445  # nu(0) > 0
    ea_guard: float = 1.4369988656769178e-06  # rad^2, floor of |e_a|^2 in eq (40)
    # Floor of nu (not in the paper; 0 = the paper's law). Keeps the near-zero-error
    # stiffness of the sliding term below the sampled loop's limit: nu_floor_for_stability().
    nu_min: float = 0.3084463221063573
    # Null-space control, eqs (43)-(52).
    q_rp: float = 62.48111255387901  # 1/s, Q for roll/pitch rates
    q_yaw: float = 8.213020865733062  # 1/s, Q for the yaw rate
    eps: float = 0.07985603306733038  # Pbar = P + eps I
    pdot_weight: float = 0.0  # weight of the 0.5 P' e_r term (1 = paper, 0 = dropped)
    pdot_tau: float = 0.05  # s, low-pass of the finite-difference P' (0 = raw)
    # Adaptive sliding-mode term, eqs (53)-(56) (unused by GDI).
    eta: float = 0.13225640406032596  # rad^2/s^2 (the units of B, eq 37: C A* B is N m), constant part of C
    g1: float = 1.887773761933331  # 1/s, C_hat leakage
    g2: float = 0.011080460124107835  # C_hat adaptation gain
    eps0: float = 1.0  # C_hat adaptation gain factor (eq 55 uses g2 eps0 together)
    phi_bl: float = 0.043287293939859674  # boundary layer Phi of sat(s / Phi)
    chat0: float = 0.0  # C_hat(0)
    chat_max: float = 0.02628535650664078  # projection bound: C_hat is kept in [0, chat_max] (not in the paper)
    # Online mass estimate in the thrust law (not in the paper; docs/agdi.md "The mass estimate"):
    # m_hat = m (1 + rho), rho' = -(ki_z / g) (z - z_ref), |rho| <= mass_est_max, frozen while the
    # thrust or the mixer saturated at the previous step. ki_z = 0: rho stays 0, the law as printed.
    # 20: set by design (docs/agdi.md "The mass estimate": the integral's pole near ki_z / c6 = 0.5 1/s).
    ki_z: float = 20.0  # 1/s^3, the altitude integral's gain at hover
    mass_est_max: float = 0.5  # bound of |m_hat / m - 1| (anti-windup), < 1
    # Beyond 60 deg tilt (c(theta)c(phi) < 0.5) the thrust is scaled by 1 - w + 2 w c(theta)c(phi):
    # w = 1 projects it onto the body axis as SE(3) does (no thrust towards the ground when
    # inverted); w = 0 keeps the printed law with its 0.5 floor (full thrust when inverted).
    tilt_thrust_taper: float = 1.0
    # Yaw deferral (docs/agdi.md "The yaw deferral"): beyond this roll/pitch error (deg) the yaw
    # weight kappa3 falls linearly to 0 at twice it, so a large yaw error does not take the
    # torque that brakes a flip recovery; 0 = eq (31) as printed.
    yaw_defer_deg: float = 15.0

    _tuned_file = "agdi.json"
    _nonneg = ("gamma", "pdot_weight", "pdot_tau", "eta", "g2", "chat0", "kappa3", "nu_min", "ki_z", "tilt_thrust_taper",
               "yaw_defer_deg")
    _below = {"tilt_max_deg": 80.0, "thrust_min_ratio": 1.0, "mass_est_max": 1.0}

    def __post_init__(self) -> None:
        validate_gains(self)
        if not self.chat0 <= self.chat_max:
            raise ValueError(f"AGDIGains.chat0 must be <= chat_max={self.chat_max!r}, got {self.chat0!r}")
        if not self.thrust_max_ratio <= 1.0:
            raise ValueError(f"AGDIGains.thrust_max_ratio must be <= 1, got {self.thrust_max_ratio!r}")
        if not self.tilt_thrust_taper <= 1.0:
            raise ValueError(f"AGDIGains.tilt_thrust_taper must be in [0, 1], got {self.tilt_thrust_taper!r}")


_NAMES = tuple(f.name for f in fields(AGDIGains))
(C1, C2, C3, C4, C5, C6, ACC_XY_MAX, TILT_MAX_DEG, THRUST_MIN_RATIO, THRUST_MAX_RATIO, FILT_WN,
 FILT_ZETA, KAPPA1, KAPPA2, KAPPA3, GA1, GA2, GAMMA, NU0, EA_GUARD, NU_MIN, Q_RP, Q_YAW, EPS, PDOT_WEIGHT,
 PDOT_TAU, ETA, G1, G2, EPS0, PHI_BL, CHAT0, CHAT_MAX, KI_Z, MASS_EST_MAX, TILT_THRUST_TAPER,
 YAW_DEFER_DEG) = range(len(_NAMES))
assert _NAMES[CHAT0] == "chat0" and _NAMES[Q_RP] == "q_rp" and _NAMES[ETA] == "eta" and _NAMES[NU_MIN] == "nu_min"
assert _NAMES[KI_Z] == "ki_z" and _NAMES[MASS_EST_MAX] == "mass_est_max"
# Derived per-env constants appended to the gains row (computed once in Python).
_NG = len(_NAMES)
(F00, F01, F10, F11, H0, H1, E_NU, E_C, A_PDOT, TILT_RAD, YAW_DEFER_RAD) = range(_NG, _NG + 11)
GAINS_SIZE = _NG + 11

# Controller state columns, self._state (N, STATE_SIZE).
_ST_INIT = 0  # 1 once the env has run a step since reset
_ST_FPHI = 1  # 1-2: filtered phi_d and its rate
_ST_FTHETA = 3  # 3-4: filtered theta_d and its rate
_ST_NU = 5
_ST_CHAT = 6
_ST_ICHI = 7  # int chi dt
_ST_PPREV = 8  # 8-13: previous projector, symmetric entries (00, 11, 22, 01, 02, 12)
_ST_PDOT = 14  # 14-19: filtered P'
_ST_RHO = 20  # relative mass error of the estimate, m_hat = m (1 + rho)
_ST_HELD = 21  # 1 if the thrust limit or the mixer saturated at the previous step (rho frozen)
STATE_SIZE = 22


class D:
    """Columns of ``AGDI.diag`` (N, D.SIZE): per-env diagnostics of the last step."""

    NU = 0  # dynamic scale factor nu (eq 40)
    CHAT = 1  # adaptive gain C_hat (eq 55)
    S = 2  # sliding variable s (eq 56)
    CHI = 3  # chi (eq 31), rad^2
    CHI_DOT = 4  # chi' (eq 33)
    INT_CHI = 5  # int chi dt
    C = 6  # modulation gain C (eq 54)
    RHO = 7  # rho_A = A A* (eq 60), in [0, 1)
    ATT_DES = slice(8, 11)  # filtered (phi_d, theta_d), psi_d (rad)
    ATT_DES_DOT = slice(11, 14)
    ATT_DES_DDOT = slice(14, 17)
    ATT_CMD = slice(17, 19)  # outer-loop (phi_d, theta_d) before the filter, after the tilt limit
    E_A = slice(19, 22)  # attitude error (rad), yaw wrapped
    E_R = slice(22, 25)  # body-rate error Omega - Omega_d (rad/s)
    TAU_GDI = slice(25, 28)  # A* B (N m)
    TAU_NULL = slice(28, 31)  # P zeta (N m)
    TAU_SM = slice(31, 34)  # -C A* sat(s/Phi) (N m), 0 for GDI
    A_CMD = slice(34, 37)  # commanded acceleration after the limits (m/s^2)
    SIZE = 37


_D_ATT_DES, _D_ATT_DES_DOT, _D_ATT_DES_DDOT, _D_ATT_CMD = 8, 11, 14, 17
_D_EA, _D_ER, _D_TG, _D_TN, _D_TS, _D_ACMD = 19, 22, 25, 28, 31, 34

# Flag columns, self.flags (N, 4) bool.
FLAG_MIXER, FLAG_ACC, FLAG_TILT, FLAG_THRUST = 0, 1, 2, 3

# Mode bits of the kernel.
MODE_SLIDING = 1
MODE_EXACT_P = 2
MODE_NO_NULL = 4  # ablation: drop the null-space control (P zeta = 0)


# --------------------------------------------------------------------------------------
# Kernel
# --------------------------------------------------------------------------------------


@inlined
def _wrap_pi(a):
    """Angle wrapped to (-pi, pi] (:func:`baselines.common.wrap_pi`, with -pi itself mapped to pi)."""
    w = wrap_pi(a)
    if w == -math.pi:
        w = math.pi
    return w


@njit(cache=True)
def _agdi_kernel(meas, ref, params, gains, st, diag, wrench, omega, flags, dt, mode):
    sliding = (mode & MODE_SLIDING) != 0
    exact_p = (mode & MODE_EXACT_P) != 0
    no_null = (mode & MODE_NO_NULL) != 0
    for n in range(meas.shape[0]):
        m_, r_, p_, g_, s_, d_ = meas[n], ref[n], params[n], gains[n], st[n], diag[n]
        mass, grav, jx, jy, jz = vehicle_terms(p_)
        phi, theta, psi = m_[6], m_[7], m_[8]
        pr, qr, rr = m_[9], m_[10], m_[11]
        first = s_[_ST_INIT] == 0.0

        # ---------------- outer PD loop, eqs (18), (19), (26)
        ax = r_[6] - g_[C1] * (m_[3] - r_[3]) - g_[C2] * (m_[0] - r_[0])
        ay = r_[7] - g_[C3] * (m_[4] - r_[4]) - g_[C4] * (m_[1] - r_[1])
        az = r_[8] - g_[C5] * (m_[5] - r_[5]) - g_[C6] * (m_[2] - r_[2])
        acc_lim = False
        h = math.sqrt(ax * ax + ay * ay)
        hmax = g_[ACC_XY_MAX]
        if h > hmax:
            sc = hmax / h
            ax *= sc
            ay *= sc
            acc_lim = True

        cf, sf = math.cos(phi), math.sin(phi)
        ct, stt = math.cos(theta), math.sin(theta)
        cps, sps = math.cos(psi), math.sin(psi)

        # ---------------- mass estimate (deviation, ki_z = 0: rho = 0 and m_hat = m exactly)
        kiz = g_[KI_Z]
        if kiz > 0.0 and s_[_ST_HELD] == 0.0:
            rho = s_[_ST_RHO] - kiz / grav * (m_[2] - r_[2]) * dt
            rmax = g_[MASS_EST_MAX]
            s_[_ST_RHO] = rmax if rho > rmax else (-rmax if rho < -rmax else rho)
        mhat = mass * (1.0 + s_[_ST_RHO])

        # ---------------- thrust, eq (28) z-up without its spurious minus
        ctcf = ct * cf
        taper = 1.0
        if ctcf < 0.5:
            taper = 1.0 - g_[TILT_THRUST_TAPER] * (1.0 - 2.0 * ctcf)
            ctcf = 0.5
        thrust = mhat * (az + grav) / ctcf
        if taper != 1.0:  # beyond 60 deg tilt, with tilt_thrust_taper > 0
            thrust *= taper
        tmin = g_[THRUST_MIN_RATIO] * mass * grav
        tmax = g_[THRUST_MAX_RATIO] * 4.0 * p_[P_B] * p_[P_OMEGA_MAX] * p_[P_OMEGA_MAX]
        thr_lim = False
        if thrust < tmin:
            thrust, thr_lim = tmin, True
        elif thrust > tmax:
            thrust, thr_lim = tmax, True

        # ---------------- desired roll/pitch, eqs (20)-(23) z-up, 2x2 solve (not 24-25)
        if ct * cf >= 0.5:
            th0, ph0 = theta, phi
            c0t, s0t, c0f, s0f = ct, stt, cf, sf
        else:  # far from level: linearise about level attitude instead
            th0, ph0 = 0.0, 0.0
            c0t, s0t, c0f, s0f = 1.0, 0.0, 1.0, 0.0
        tm = thrust / mhat
        n1 = tm * (cps * s0t * c0f + sps * s0f)
        n2 = tm * (sps * s0t * c0f - cps * s0f)
        m11 = tm * cps * c0t * c0f
        m12 = tm * (sps * c0f - cps * s0t * s0f)
        m21 = tm * sps * c0t * c0f
        m22 = tm * (-sps * s0t * s0f - cps * c0f)
        det = m11 * m22 - m12 * m21  # = -(T/m)^2 c(theta) c(phi)^2
        r1 = ax - n1
        r2 = ay - n2
        dth = (m22 * r1 - m12 * r2) / det
        dph = (-m21 * r1 + m11 * r2) / det
        theta_c = th0 + dth
        phi_c = ph0 + dph
        tilt = g_[TILT_RAD]
        tilt_lim = False
        if theta_c > tilt:
            theta_c, tilt_lim = tilt, True
        elif theta_c < -tilt:
            theta_c, tilt_lim = -tilt, True
        if phi_c > tilt:
            phi_c, tilt_lim = tilt, True
        elif phi_c < -tilt:
            phi_c, tilt_lim = -tilt, True

        # ---------------- second-order command filter (exact ZOH), desired yaw from ref
        wn = g_[FILT_WN]
        wn2 = wn * wn
        zw2 = 2.0 * g_[FILT_ZETA] * wn
        if first:
            s_[_ST_FPHI] = phi_c
            s_[_ST_FPHI + 1] = 0.0
            s_[_ST_FTHETA] = theta_c
            s_[_ST_FTHETA + 1] = 0.0
        else:
            x0, v0 = s_[_ST_FPHI], s_[_ST_FPHI + 1]
            s_[_ST_FPHI] = g_[F00] * x0 + g_[F01] * v0 + g_[H0] * phi_c
            s_[_ST_FPHI + 1] = g_[F10] * x0 + g_[F11] * v0 + g_[H1] * phi_c
            x0, v0 = s_[_ST_FTHETA], s_[_ST_FTHETA + 1]
            s_[_ST_FTHETA] = g_[F00] * x0 + g_[F01] * v0 + g_[H0] * theta_c
            s_[_ST_FTHETA + 1] = g_[F10] * x0 + g_[F11] * v0 + g_[H1] * theta_c
        phd, phd_d = s_[_ST_FPHI], s_[_ST_FPHI + 1]
        thd, thd_d = s_[_ST_FTHETA], s_[_ST_FTHETA + 1]
        phd_dd = wn2 * (phi_c - phd) - zw2 * phd_d
        thd_dd = wn2 * (theta_c - thd) - zw2 * thd_d
        psd, psd_d, psd_dd = r_[9], r_[10], r_[11]

        # ---------------- attitude kinematics, eqs (9)-(10), (14)-(17)
        if ct < 1e-3:
            ct = 1e-3
        sec = 1.0 / ct
        tt = stt * sec
        g01, g02 = sf * tt, cf * tt
        g11, g12 = cf, -sf
        g21, g22 = sf * sec, cf * sec
        phi_dot = pr + g01 * qr + g02 * rr
        theta_dot = g11 * qr + g12 * rr
        psi_dot = g21 * qr + g22 * rr
        # Gamma' (only columns 1, 2 are non-zero).
        sec2 = sec * sec
        k01 = cf * tt * phi_dot + sf * sec2 * theta_dot
        k02 = -sf * tt * phi_dot + cf * sec2 * theta_dot
        k11 = -sf * phi_dot
        k12 = -cf * phi_dot
        k21 = cf * sec * phi_dot + sf * sec * tt * theta_dot
        k22 = -sf * sec * phi_dot + cf * sec * tt * theta_dot
        # J^-1 (Omega x J Omega)
        w0 = (jz - jy) * qr * rr / jx
        w1 = (jx - jz) * rr * pr / jy
        w2 = (jy - jx) * pr * qr / jz
        # F = Gamma' Omega - Gamma J^-1 (Omega x J Omega), eq (16)
        f0 = k01 * qr + k02 * rr - (w0 + g01 * w1 + g02 * w2)
        f1 = k11 * qr + k12 * rr - (g11 * w1 + g12 * w2)
        f2 = k21 * qr + k22 * rr - (g21 * w1 + g22 * w2)

        # ---------------- errors, eq (31), (33)
        e0 = phi - phd
        e1 = theta - thd
        e2 = _wrap_pi(psi - psd)
        ed0 = phi_dot - phd_d
        ed1 = theta_dot - thd_d
        ed2 = psi_dot - psd_d
        k1, k2, k3 = g_[KAPPA1], g_[KAPPA2], g_[KAPPA3]
        if g_[YAW_DEFER_RAD] > 0.0:  # the yaw deferral (0: the printed weight)
            e_defer = math.sqrt(e0 * e0 + e1 * e1) / g_[YAW_DEFER_RAD]
            if e_defer > 1.0:
                k3 *= 2.0 - e_defer if e_defer < 2.0 else 0.0
        de0, de1, de2 = k1 * e0, k2 * e1, k3 * e2
        chi = de0 * e0 + de1 * e1 + de2 * e2
        chi_dot = 2.0 * (de0 * ed0 + de1 * ed1 + de2 * ed2)
        # A = 2 e^T D G, G = Gamma J^-1 (eqs 17, 36)
        A0 = 2.0 * de0 / jx
        A1 = 2.0 * (de0 * g01 + de1 * g11 + de2 * g21) / jy
        A2 = 2.0 * (de0 * g02 + de1 * g12 + de2 * g22) / jz
        a1, a2 = g_[GA1], g_[GA2]
        # B, eq (37)
        B = (-2.0 * (k1 * ed0 * ed0 + k2 * ed1 * ed1 + k3 * ed2 * ed2) - a1 * chi_dot - a2 * chi
             - 2.0 * (de0 * f0 + de1 * f1 + de2 * f2)
             + 2.0 * (de0 * phd_dd + de1 * thd_dd + de2 * psd_dd))

        # ---------------- desired body rates Omega_d = Gamma^-1 theta_d' and its rate
        pd = phd_d - stt * psd_d
        qd = cf * thd_d + sf * ct * psd_d
        rd = -sf * thd_d + cf * ct * psd_d
        y0 = phd_dd - (k01 * qd + k02 * rd)
        y1 = thd_dd - (k11 * qd + k12 * rd)
        y2 = psd_dd - (k21 * qd + k22 * rd)
        pdd = y0 - stt * y2
        qdd = cf * y1 + sf * ct * y2
        rdd = -sf * y1 + cf * ct * y2
        er0, er1, er2 = pr - pd, qr - qd, rr - rd
        er2n = er0 * er0 + er1 * er1 + er2 * er2
        ea2n = e0 * e0 + e1 * e1 + e2 * e2

        # ---------------- dynamic scale factor, eq (40), exact over the step
        den = ea2n if ea2n > g_[EA_GUARD] else g_[EA_GUARD]
        en = g_[E_NU]
        nu = en * s_[_ST_NU] + (1.0 - en) * g_[GAMMA] * er2n / den
        if nu < g_[NU_MIN]:  # projection onto [nu_min, inf) (nu_min = 0: the paper's law)
            nu = g_[NU_MIN]
        s_[_ST_NU] = nu

        # ---------------- scaled inverse, eq (41), and the particular torque A* B (eq 42)
        AA = A0 * A0 + A1 * A1 + A2 * A2
        bs = 1.0 / (AA + nu)
        tp0, tp1, tp2 = bs * B * A0, bs * B * A1, bs * B * A2
        rho = AA * bs

        # ---------------- null-space control, eqs (43)-(52)
        if exact_p:
            beta = 1.0 / AA if AA > 1e-300 else 0.0
        else:
            beta = bs
        P00 = 1.0 - beta * A0 * A0
        P11 = 1.0 - beta * A1 * A1
        P22 = 1.0 - beta * A2 * A2
        P01 = -beta * A0 * A1
        P02 = -beta * A0 * A2
        P12 = -beta * A1 * A2
        if first:
            for j in range(6):
                s_[_ST_PDOT + j] = 0.0
        else:
            ap = g_[A_PDOT]
            inv_dt = 1.0 / dt
            s_[_ST_PDOT + 0] += ap * ((P00 - s_[_ST_PPREV + 0]) * inv_dt - s_[_ST_PDOT + 0])
            s_[_ST_PDOT + 1] += ap * ((P11 - s_[_ST_PPREV + 1]) * inv_dt - s_[_ST_PDOT + 1])
            s_[_ST_PDOT + 2] += ap * ((P22 - s_[_ST_PPREV + 2]) * inv_dt - s_[_ST_PDOT + 2])
            s_[_ST_PDOT + 3] += ap * ((P01 - s_[_ST_PPREV + 3]) * inv_dt - s_[_ST_PDOT + 3])
            s_[_ST_PDOT + 4] += ap * ((P02 - s_[_ST_PPREV + 4]) * inv_dt - s_[_ST_PDOT + 4])
            s_[_ST_PDOT + 5] += ap * ((P12 - s_[_ST_PPREV + 5]) * inv_dt - s_[_ST_PDOT + 5])
        s_[_ST_PPREV + 0] = P00
        s_[_ST_PPREV + 1] = P11
        s_[_ST_PPREV + 2] = P22
        s_[_ST_PPREV + 3] = P01
        s_[_ST_PPREV + 4] = P02
        s_[_ST_PPREV + 5] = P12
        # Delta_r: rate-error dynamics without the null term.
        dr0 = (tp0 / jx - w0) - pdd
        dr1 = (tp1 / jy - w1) - qdd
        dr2 = (tp2 / jz - w2) - rdd
        c = 1.0 + g_[EPS]
        # Pbar Delta_r = c Delta_r - beta A (A . Delta_r)
        ad = beta * (A0 * dr0 + A1 * dr1 + A2 * dr2)
        v0 = c * dr0 - ad * A0
        v1 = c * dr1 - ad * A1
        v2 = c * dr2 - ad * A2
        # + 0.5 w P' e_r + 0.5 Q e_r
        hw = 0.5 * g_[PDOT_WEIGHT]
        if hw != 0.0:
            q00, q11, q22 = s_[_ST_PDOT + 0], s_[_ST_PDOT + 1], s_[_ST_PDOT + 2]
            q01, q02, q12 = s_[_ST_PDOT + 3], s_[_ST_PDOT + 4], s_[_ST_PDOT + 5]
            v0 += hw * (q00 * er0 + q01 * er1 + q02 * er2)
            v1 += hw * (q01 * er0 + q11 * er1 + q12 * er2)
            v2 += hw * (q02 * er0 + q12 * er1 + q22 * er2)
        v0 += 0.5 * g_[Q_RP] * er0
        v1 += 0.5 * g_[Q_RP] * er1
        v2 += 0.5 * g_[Q_YAW] * er2
        # P v
        ad = beta * (A0 * v0 + A1 * v1 + A2 * v2)
        v0 -= ad * A0
        v1 -= ad * A1
        v2 -= ad * A2
        # Pbar^-1 v = v / c + beta / (c (c - beta AA)) A (A . v)   (Sherman-Morrison)
        ad = beta / (c * (c - beta * AA)) * (A0 * v0 + A1 * v1 + A2 * v2)
        v0 = v0 / c + ad * A0
        v1 = v1 / c + ad * A1
        v2 = v2 / c + ad * A2
        # J v, then -P (J v)
        v0 *= jx
        v1 *= jy
        v2 *= jz
        ad = beta * (A0 * v0 + A1 * v1 + A2 * v2)
        tn0 = -(v0 - ad * A0)
        tn1 = -(v1 - ad * A1)
        tn2 = -(v2 - ad * A2)
        if no_null:
            tn0, tn1, tn2 = 0.0, 0.0, 0.0
        u0, u1, u2 = tp0 + tn0, tp1 + tn1, tp2 + tn2

        # ---------------- adaptive sliding-mode term, eqs (53)-(56)
        s_[_ST_ICHI] += chi * dt
        sv = chi_dot + a1 * chi + a2 * s_[_ST_ICHI]
        ts0, ts1, ts2 = 0.0, 0.0, 0.0
        cgain = 0.0
        if sliding:
            un = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            ec = g_[E_C]
            chat = ec * s_[_ST_CHAT] + (1.0 - ec) * g_[G2] * g_[EPS0] * un * abs(sv) / g_[G1]
            if chat > g_[CHAT_MAX]:
                chat = g_[CHAT_MAX]
            s_[_ST_CHAT] = chat
            cgain = un * chat + g_[ETA]
            sat = sv / g_[PHI_BL]
            sat = 1.0 if sat > 1.0 else (-1.0 if sat < -1.0 else sat)
            k = -cgain * bs * sat
            ts0, ts1, ts2 = k * A0, k * A1, k * A2
            u0 += ts0
            u1 += ts1
            u2 += ts2

        # ---------------- mixer (nominal parameters)
        flags[n, 0] = command_wrench(n, thrust, u0, u1, u2, p_, wrench, omega)
        flags[n, 1] = acc_lim
        flags[n, 2] = tilt_lim
        flags[n, 3] = thr_lim
        s_[_ST_HELD] = 1.0 if (thr_lim or flags[n, 0]) else 0.0
        s_[_ST_INIT] = 1.0

        # ---------------- diagnostics
        d_[0] = nu
        d_[1] = s_[_ST_CHAT]
        d_[2] = sv
        d_[3] = chi
        d_[4] = chi_dot
        d_[5] = s_[_ST_ICHI]
        d_[6] = cgain
        d_[7] = rho
        d_[_D_ATT_DES + 0] = phd
        d_[_D_ATT_DES + 1] = thd
        d_[_D_ATT_DES + 2] = psd
        d_[_D_ATT_DES_DOT + 0] = phd_d
        d_[_D_ATT_DES_DOT + 1] = thd_d
        d_[_D_ATT_DES_DOT + 2] = psd_d
        d_[_D_ATT_DES_DDOT + 0] = phd_dd
        d_[_D_ATT_DES_DDOT + 1] = thd_dd
        d_[_D_ATT_DES_DDOT + 2] = psd_dd
        d_[_D_ATT_CMD + 0] = phi_c
        d_[_D_ATT_CMD + 1] = theta_c
        d_[_D_EA + 0] = e0
        d_[_D_EA + 1] = e1
        d_[_D_EA + 2] = e2
        d_[_D_ER + 0] = er0
        d_[_D_ER + 1] = er1
        d_[_D_ER + 2] = er2
        d_[_D_TG + 0] = tp0
        d_[_D_TG + 1] = tp1
        d_[_D_TG + 2] = tp2
        d_[_D_TN + 0] = tn0
        d_[_D_TN + 1] = tn1
        d_[_D_TN + 2] = tn2
        d_[_D_TS + 0] = ts0
        d_[_D_TS + 1] = ts1
        d_[_D_TS + 2] = ts2
        d_[_D_ACMD + 0] = ax
        d_[_D_ACMD + 1] = ay
        d_[_D_ACMD + 2] = az


# --------------------------------------------------------------------------------------
# Python side
# --------------------------------------------------------------------------------------


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential (scaling and squaring with a Taylor series; small matrices)."""
    norm = np.abs(a).sum(axis=1).max()
    k = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    x = a / (2.0**k)
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for i in range(1, 25):
        term = term @ x / i
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


# The vehicle whose inertia the gains' units refer to: every shipped AGDI/GDI gain set was
# tuned on the X-4 Flyer. The gains that carry the inertia in their units are converted to
# the nominal vehicle at construction (:func:`gains_for_vehicle`, docs/agdi.md "Scaling with
# the vehicle"); all the others are kinematic (per unit inertia already).
GAINS_VEHICLE = "x4_flyer"
# nu has the units of A A^T (A = 2 e^T D Gamma J^-1, so ~ J^-2); gamma and nu(0) those of
# nu; g2 those of C_hat / (|u_eq| |s|) with C_hat ~ J^-1 and u_eq a torque (~ J).
NU_UNIT_GAINS = ("gamma", "nu0", "nu_min", "g2")
# C = |u_eq| C_hat + eta is kinematic (the units of B), u_eq a torque: C_hat ~ J^-1.
CHAT_UNIT_GAINS = ("chat0", "chat_max")


def inertia_scale(gains: AGDIGains, vehicle: Vehicle, reference: Vehicle, dt: float = 0.01) -> float:
    """The factor that converts nu-like gains tuned on ``reference`` to ``vehicle``:
    ``nu_lim(vehicle) / nu_lim(reference)`` (:func:`nu_floor_for_stability`), so a floor
    stays the same multiple of the sampled loop's limit and the near-zero-error stiffness
    ``2 kappa eta / (J^2 nu)`` is the same in s^-2 on both (``(J_ref / J)^2`` for a vehicle
    whose inertia is a multiple of the reference's; dt and eta cancel). Exactly 1.0 when
    the two have the same inertia."""
    k_lim = sampled_stiffness_limit(gains, dt)
    kappa = np.array([gains.kappa1, gains.kappa2, gains.kappa3])

    def worst(v):
        J = np.array([v.Jx, v.Jy, v.Jz])
        return float(np.max(kappa / (J * J * k_lim)))

    return worst(vehicle) / worst(reference)


#: Each second-order loop of the law (eq 33's attitude constraint chi'' + a1 chi' + a2 chi = 0,
#: and the outer loop's axes, eqs (18)-(19), (26): e'' + c1 e' + c2 e = 0 ...) keeps its natural
#: frequency at most this many times the motors' bandwidth 1 / tau (docs/agdi.md "Lagging
#: motors"). Measured on the Crazyflie's 64.7 ms motors: the tuned attitude constraint
#: (sqrt(a2) = 13.5 rad/s) diverges from sqrt(a2) tau ~0.65 on, and the vertical loop
#: (sqrt(c6) = 6.3 rad/s, 0.41) drives the collective from its ceiling to its floor, where the
#: attitude loses its authority; 0.3 keeps both with a margin.
LAG_BANDWIDTH = 0.3
#: (velocity-like, position-like) gain pairs of the loops :func:`lag_scales` slows.
LAG_LOOPS = (("c1", "c2"), ("c3", "c4"), ("c5", "c6"), ("a1", "a2"))


def lag_scales(gains: AGDIGains, vehicle: Vehicle) -> dict:
    """For each loop of :data:`LAG_LOOPS`, the factor on its frequency (the first gain times
    it, the second times its square) that keeps ``sqrt(second) <= LAG_BANDWIDTH / tau`` for
    the vehicle's slower motor time constant ``tau`` (spin-up or spin-down): 1.0 with ideal
    motors or a loop already slower."""
    tau = max(vehicle.motor_tau, vehicle.spin_down_tau)
    return {pair: 1.0 if tau <= 0.0 else min(1.0, LAG_BANDWIDTH / (tau * math.sqrt(getattr(gains, pair[1]))))
            for pair in LAG_LOOPS}


def gains_for_vehicle(gains: AGDIGains, vehicle: Vehicle, dt: float = 0.01,
                      reference=GAINS_VEHICLE) -> AGDIGains:
    """``gains`` (in the units of ``reference``, a :class:`Vehicle` or preset name)
    converted to ``vehicle``: :data:`NU_UNIT_GAINS` times :func:`inertia_scale`,
    :data:`CHAT_UNIT_GAINS` times its square root, and the loops slowed to the
    vehicle's motors (:func:`lag_scales`: the motor lag it states, not one a plant override
    adds unknown to it). Returns ``gains`` itself when the inertias agree and the motors are
    fast enough (the X-4 Flyer's numbers stay bit-identical)."""
    ref = make_vehicle(reference)
    scale, lag = inertia_scale(gains, vehicle, ref, dt), lag_scales(gains, vehicle)
    if scale == 1.0 and all(f == 1.0 for f in lag.values()):
        return gains
    root = math.sqrt(scale)
    changes = {n: getattr(gains, n) * scale for n in NU_UNIT_GAINS}
    changes.update({n: getattr(gains, n) * root for n in CHAT_UNIT_GAINS})
    for (rate, stiffness), f in lag.items():
        changes.update({rate: getattr(gains, rate) * f, stiffness: getattr(gains, stiffness) * f * f})
    return replace(gains, **changes)


def _pack_gains(g: AGDIGains, dt: float) -> np.ndarray:
    """Gains row for the kernel: the dataclass fields, then derived constants."""
    row = np.empty(GAINS_SIZE)
    row[:_NG] = g.to_array()
    wn, z = g.filt_wn, g.filt_zeta
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -wn * wn
    aug[1, 1] = -2.0 * z * wn
    aug[1, 2] = wn * wn
    e = _expm(aug * dt)
    row[F00], row[F01], row[F10], row[F11] = e[0, 0], e[0, 1], e[1, 0], e[1, 1]
    row[H0], row[H1] = e[0, 2], e[1, 2]
    row[E_NU] = math.exp(-dt)  # eq (40) has unit rate
    row[E_C] = math.exp(-g.g1 * dt)
    row[A_PDOT] = 1.0 if g.pdot_tau == 0.0 else -math.expm1(-dt / g.pdot_tau)
    row[TILT_RAD] = math.radians(g.tilt_max_deg)  # limit on the angle itself
    row[YAW_DEFER_RAD] = math.radians(g.yaw_defer_deg)
    return row


_PROJECTORS = ("scaled", "exact")


def _diag_view(column, doc: str) -> property:
    """A read-only property viewing ``self.diag[:, column]``."""
    return property(lambda self: self.diag[:, column], doc=doc)


class AGDI(Controller):
    """Adaptive Generalized Dynamic Inversion (paper sections IV-VI), batched.

    ``AGDI(vehicle=X4_FLYER, dt=0.01, num_envs=1, gains=None, projector="scaled")``.
    ``vehicle`` is the *nominal* model (never the perturbed plant). ``gains`` defaults to
    ``AGDIGains()`` (the tuned values). ``projector``: ``"scaled"`` uses
    ``P = I - A* A`` with the dynamically scaled inverse (continuous, the default),
    ``"exact"`` the Moore-Penrose projector ``I - A+ A`` of eq (39). ``null_space=False``
    drops the null-space control (ablation only: the body rates are then undamped).

    ``compute(measured (N, 12), reference (N, 12)) -> omega (N, 4)`` rad/s; the returned
    array is ``self.omega`` and is overwritten by the next call. ``reset(mask)``
    re-initialises the envs where ``mask`` is True (all when None).
    ``set_env_gains(gains, envs)`` gives some envs other gains (batched gain search).
    """

    name = "agdi"
    detail = "adaptive generalized dynamic inversion, nu floored (docs/agdi.md)"
    # The command filter's bandwidth is a filter constant (the review: perturbing it as a
    # "feedback gain" caused all of the old 3/64 divergences; PID's and SE(3)'s filters were
    # not perturbed). nu_min is the nu law's floor, a gain like gamma.
    feedback_gains = ("c1", "c2", "c3", "c4", "c5", "c6", "kappa1", "kappa2", "kappa3", "a1", "a2",
                      "gamma", "nu_min", "q_rp", "q_yaw", "eps", "eta", "g1", "g2", "ki_z")
    filter_constants = ("filt_wn", "filt_zeta", "chat_max", "mass_est_max")
    Gains = AGDIGains
    _sliding = True

    def __init__(self, vehicle: Vehicle = X4_FLYER, dt: float = 0.01, num_envs: int = 1,
                 gains: AGDIGains | None = None, projector: str = "scaled", null_space: bool = True):
        super().__init__(vehicle, dt, num_envs)
        if gains is None:
            gains = self.default_gains()
        if not isinstance(gains, AGDIGains):
            raise TypeError(f"gains must be AGDIGains, got {type(gains).__name__}")
        if projector not in _PROJECTORS:
            raise ValueError(f"projector must be one of {_PROJECTORS}, got {projector!r}")
        self.gains = gains
        # What the kernel flies: the gains in the nominal vehicle's units (GAINS_VEHICLE's
        # numbers converted by their dimensions; the same object on the X-4 Flyer).
        self.vehicle_gains = gains_for_vehicle(gains, self.vehicle, self.dt)
        self.projector = projector
        self.null_space = bool(null_space)
        self._mode = ((MODE_SLIDING if self._sliding else 0) | (MODE_EXACT_P if projector == "exact" else 0)
                      | (0 if self.null_space else MODE_NO_NULL))
        n = self.num_envs
        self._gains = np.repeat(_pack_gains(self.vehicle_gains, self.dt)[None], n, axis=0)
        self._state = np.zeros((n, STATE_SIZE))
        self.diag = np.zeros((n, D.SIZE))
        self.flags = np.zeros((n, 4), dtype=np.bool_)
        self.saturated = self.flags[:, FLAG_MIXER]
        # The position loop's attitude command (before the filter) and the reference yaw.
        self.attitude_desired = np.zeros((n, 3))
        # What the inner loop tracks: the command filter's output (a view into diag).
        self.attitude_command = self.diag[:, D.ATT_DES]
        self._shape = (n, 12)
        self.reset()

    @classmethod
    def default_gains(cls) -> AGDIGains:
        return AGDIGains()

    def nu_floor_for_stability(self, margin: float = 1.0) -> float:
        """:func:`nu_floor_for_stability` for this controller's gains (in its vehicle's
        units, ``vehicle_gains``), vehicle and dt."""
        return nu_floor_for_stability(self.vehicle_gains, self.vehicle, self.dt, margin)

    def set_env_gains(self, gains: AGDIGains, envs=None) -> None:
        """Use ``gains`` for the envs ``envs`` (index array or mask; all when None) and
        reset them."""
        if not isinstance(gains, AGDIGains):
            raise TypeError(f"gains must be AGDIGains, got {type(gains).__name__}")
        idx = np.arange(self.num_envs) if envs is None else envs
        converted = gains_for_vehicle(gains, self.vehicle, self.dt)
        self._gains[idx] = _pack_gains(converted, self.dt)
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[idx] = True
        if envs is None:
            self.gains, self.vehicle_gains = gains, converted
        self.reset(mask)

    def reset(self, mask=None) -> None:
        mask = self._mask(mask, self.num_envs)
        self._state[mask] = 0.0
        nu0 = np.maximum(self._gains[mask, NU0], self._gains[mask, NU_MIN])
        self._state[mask, _ST_NU] = nu0
        self._state[mask, _ST_CHAT] = self._gains[mask, CHAT0] if self._sliding else 0.0
        self.diag[mask] = 0.0
        self.diag[mask, D.NU] = nu0
        self.flags[mask] = False
        self.wrench[mask] = 0.0
        self.omega[mask] = 0.0

    def compute(self, measured: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if measured.shape != self._shape or reference.shape != self._shape:
            self._check_inputs(measured, reference)
        _agdi_kernel(measured, reference, self.params, self._gains, self._state, self.diag,
                     self.wrench, self.omega, self.flags, self.dt, self._mode)
        self.attitude_desired[:, L.EULER_ROLL_PITCH] = self.diag[:, _D_ATT_CMD:_D_ATT_CMD + 2]
        self.attitude_desired[:, 2] = self.diag[:, _D_ATT_DES + 2]
        return self.omega

    # Diagnostics: views into self.diag.
    nu = _diag_view(D.NU, "Dynamic scale factor nu of eq 40 (N,).")
    c_hat = _diag_view(D.CHAT, "Adaptive gain C_hat of eq 55 (N,).")
    s = _diag_view(D.S, "Sliding variable s of eq 56 (N,).")
    chi = _diag_view(D.CHI, "chi of eq 31, rad^2 (N,).")
    att_des = _diag_view(D.ATT_DES, "Filtered desired attitude (phi_d, theta_d, psi_d), rad, (N, 3).")
    att_cmd = _diag_view(D.ATT_CMD, "Outer-loop (phi_d, theta_d) before the command filter, (N, 2).")

    @property
    def mass_ratio(self) -> np.ndarray:
        """The mass estimate over the nominal mass, ``m_hat / m = 1 + rho`` (N,); 1 with ``ki_z = 0``."""
        return 1.0 + self._state[:, _ST_RHO]


PAPER_GAINS_FILE = "agdi_paper.json"


def paper_gains() -> AGDIGains:
    """The gains of the paper-exact variant (``baselines/tuned/agdi_paper.json``): the first
    tuning, with ``nu_min = 0`` (eq 40 as printed, only the 0/0 guard)."""
    return AGDIGains.from_json(TUNED_DIR / PAPER_GAINS_FILE)


class AGDIPaper(AGDI):
    """AGDI exactly as the paper's eq (40) has it (``nu_min = 0``, the first tuning's gains,
    ``baselines/tuned/agdi_paper.json``): the ablation of the nu floor. On smooth flight its
    nu sinks until the sliding term's stiffness reaches the sampled loop's stability limit
    and the loop sits on a ~15 Hz limit cycle (docs/agdi.md, "The nu floor")."""

    name = "agdi_paper"
    detail = "AGDI with eq (40) as printed (no nu floor), first tuning"
    feedback_gains = AGDI.feedback_gains[:-1]  # without ki_z (0 here): the gain-error draws of the law as printed
    filter_constants = AGDI.filter_constants[:-1]

    @classmethod
    def default_gains(cls) -> AGDIGains:
        return paper_gains()


#: The model-error deviations switched off (docs/agdi.md, "Model error"): the law without them.
MODEL_ERROR_OFF = {"ki_z": 0.0, "tilt_thrust_taper": 0.0, "yaw_defer_deg": 0.0}


class AGDINominal(AGDI):
    """:class:`AGDI` trusting its nominal model: its gains with the three model-error deviations
    off (:data:`MODEL_ERROR_OFF`: no mass estimate, no thrust taper beyond 60 deg, no yaw
    deferral). The registered ``agdi`` until 2026-12-25, when the deviations became its default;
    the base the shipped residual set was trained on, and the ablation of the deviations."""

    name = "agdi_nominal"
    detail = "AGDI without its model-error terms (no mass estimate, tilt taper or yaw deferral)"
    # the gain lists of the law without the terms: its gain-error draws are agdi's before the change
    feedback_gains = AGDI.feedback_gains[:-1]
    filter_constants = AGDI.filter_constants[:-1]

    @classmethod
    def default_gains(cls) -> AGDIGains:
        return AGDIGains().replace(**MODEL_ERROR_OFF)


class GDI(AGDI):
    """AGDI without the adaptive sliding-mode term of eq (53): ``tau* = A* B + P zeta``
    (eq 42 with the null control of eq 52). Same gains dataclass (the sliding gains are
    ignored); its defaults are :func:`paper_gains`, so that GDI is the paper's own ablation
    of :class:`AGDIPaper` (without the sliding term GDI has no limit cycle to floor)."""

    name = "gdi"
    detail = "generalized dynamic inversion (AGDI without adaptation)"
    feedback_gains = AGDI.feedback_gains[:-1]  # as agdi_paper's
    filter_constants = AGDI.filter_constants[:-1]
    _sliding = False

    @classmethod
    def default_gains(cls) -> AGDIGains:
        return paper_gains()


# --------------------------------------------------------------------------------------
# Sampled-loop stability of the near-zero-error attitude loop (the nu floor)
# --------------------------------------------------------------------------------------


def sampled_stiffness_limit(gains: AGDIGains, dt: float) -> np.ndarray:
    """Largest attitude stiffness K (1/s^2) per axis (roll, pitch, yaw) that the sampled
    inner loop tolerates near zero error.

    Near zero error (A A^T << nu, P ~ I) the null term is a body-rate damper
    ``c = q / (2 (1 + eps))`` (1/s) and the sliding term a proportional attitude feedback of
    stiffness K; with the torque held over the control period ``dt`` (ZOH) each axis is the
    sampled double integrator ``x+ = [[1, dt], [0, 1]] x - [dt^2/2, dt] (K x0 + c x1)``,
    whose characteristic polynomial is ``z^2 - (2 - K dt^2/2 - c dt) z + 1 - c dt + K dt^2/2``.
    Its Jury conditions reduce to ``K < 2 c / dt`` (the constant term must stay below 1;
    the other two hold for ``c dt < 2``), i.e. ``K_lim = q / ((1 + eps) dt)``: 9292 s^-2 for
    roll/pitch at 100 Hz with the first tuning's gains."""
    c = 1.0 + gains.eps
    return np.array([gains.q_rp, gains.q_rp, gains.q_yaw]) / (c * dt)


def nu_floor_for_stability(gains: AGDIGains, vehicle: Vehicle = X4_FLYER, dt: float = 0.01,
                           margin: float = 1.0) -> float:
    """The nu at which the sliding term's near-zero-error stiffness ``K = 2 kappa eta /
    (J^2 nu)`` (``-eta A* ~ -eta A^T / nu`` with ``A = 2 e^T D J^-1``) reaches
    :func:`sampled_stiffness_limit`, times ``margin``, the largest over the three axes.

    eq (40) as printed drives nu down to this value on smooth flight (a stable loop lets
    e_r decay, nu follows and K rises until the loop is marginally stable: the limit
    cycle). ``nu_min >= 5 * nu_floor_for_stability(...)`` keeps K at most a fifth of the
    limit. 2.08e-3 (roll/pitch) for the first tuning at 100 Hz."""
    if not (math.isfinite(margin) and margin > 0):
        raise ValueError(f"margin must be a finite number > 0, got {margin!r}")
    k_lim = sampled_stiffness_limit(gains, dt)
    kappa = np.array([gains.kappa1, gains.kappa2, gains.kappa3])
    J = np.array([vehicle.Jx, vehicle.Jy, vehicle.Jz])
    return float(margin * np.max(2.0 * kappa * gains.eta / (J * J * k_lim)))

"""C programs of the registered controllers: each reproduces its Python kernel line by line in float32.

:data:`EXPORTERS` maps a controller class to the function that writes its :class:`CProgram`;
a controller without one (a third-party controller) cannot be exported.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import fields

from quad_gym.baselines.agdi import AGDI, GDI, AGDINominal, AGDIPaper
from quad_gym.baselines.pid import PID
from quad_gym.baselines.se3 import SE3

from quad_gym.baselines import agdi as A

from .ccode import CProgram, Table, c_float, check_finite, vehicle_tables
from .contract import contract_lines, entrant_hash, file_sha256

__all__ = ["EXPORTERS", "controller_program", "controller_hash"]


def controller_hash(name: str, ctrl) -> str:
    """What a controller's law depends on: its class and source file, gains, vehicle and period."""
    cls = type(ctrl)
    return entrant_hash({"entrant": name, "class": f"{cls.__module__}.{cls.__qualname__}",
                         "source": file_sha256(inspect.getsourcefile(cls)), "gains": ctrl.gains.as_dict(),
                         "vehicle": ctrl.vehicle.to_array().tolist(), "dt": ctrl.dt})


def _gain_table(gains, derived) -> list:
    entries = [(f"G_{f.name.upper()}", float(getattr(gains, f.name)), f.name) for f in fields(gains)]
    check_finite([v for _, v, _ in entries + derived], f"{type(gains).__name__}")
    return [Table("qg_gains", entries, f"{type(gains).__name__} (the shipped tuning unless given)"),
            Table("qg_derived", derived, "constants derived from the gains, computed once in float64")]


def _pid(ctrl) -> tuple:
    g, dt = ctrl.gains, ctrl.dt
    derived = [("G_TAN_TILT", math.tan(g.tilt_max_deg * (math.pi / 180.0)), "tan(tilt_max)"),
               ("G_THRUST_MIN", g.thrust_min_ratio * ctrl.vehicle.mass * ctrl.vehicle.g, "thrust floor, N"),
               ("G_ALPHA_FF", dt / (g.att_ff_tau + dt), "low-pass of d(phi_d, theta_d)/dt"),
               ("G_ALPHA_D", dt / (g.d_filter_tau + dt), "low-pass of the measured angular acceleration")]
    law = ["Law: cascaded PID (quad_gym/baselines/pid.py): position PID -> acceleration and tilt limits",
           "-> thrust and (phi_d, theta_d) by exact inversion -> attitude P -> body-rate PID (D on the",
           "measurement) -> tau = J alpha + w x J w -> mixer. Anti-windup: the integrals freeze while a",
           "limit or the mixer saturated at the previous step."]
    fields_ = ["float ipos[3];       /* integral of the position error, m s */",
               "float irate[3];      /* integral of the body-rate error, rad */",
               "float prev_rate[3];  /* previous measured body rates, rad/s */",
               "float drate[3];      /* filtered measured angular acceleration, rad/s^2 */",
               "float prev_att[2];   /* previous phi_d, theta_d, rad */",
               "float datt[2];       /* filtered d(phi_d, theta_d)/dt, rad/s */",
               "float attitude_command[3]; /* (phi, theta, psi)_d of this step, rad (for logging) */",
               "int initialized;     /* 1 once a step ran since the reset */",
               "int limited;         /* an acceleration or tilt limit acted at the previous step */",
               "int saturated;       /* the mixer saturated at the previous step */"]
    return law, fields_, _gain_table(g, derived), ["common.c", "wrap.c", "rotmat.c", "position.c", "pid.c"]


def _se3(ctrl) -> tuple:
    g, dt = ctrl.gains, ctrl.dt
    derived = [("G_TAN_TILT", math.tan(g.tilt_max_deg * (math.pi / 180.0)), "tan(tilt_max)"),
               ("G_THRUST_MIN", g.thrust_min_ratio * ctrl.vehicle.mass * ctrl.vehicle.g, "thrust floor, N"),
               ("G_ALPHA_F", dt / (g.ff_tau + dt), "low-pass of the R_d derivative")]
    law = ["Law: geometric SE(3) tracking (Lee, Leok, McClamroch 2010; quad_gym/baselines/se3.py) with",
           "an integral extension and the same acceleration and tilt limits as PID: F_d -> thrust",
           "f = F_d . R e3 -> R_d = [b1, b2, b3] from the reference yaw -> e_R, e_W with W_d, W_d' from a",
           "filtered numerical derivative of R_d -> M = -J kR e_R - J kW e_W + W x JW - J (W x W_c - W_c')",
           "-> mixer."]
    fields_ = ["float ipos[3];       /* integral of the position error x - x_d, m s */",
               "float prev_rd[9];    /* previous R_d, row-major */",
               "float wd[3];         /* filtered W_d, rad/s */",
               "float dwd[3];        /* filtered W_d', rad/s^2 */",
               "float attitude_command[3]; /* Z-Y-X Euler angles of R_d, rad (for logging) */",
               "int initialized;     /* 1 once a step ran since the reset */",
               "int limited;         /* an acceleration or tilt limit acted at the previous step */",
               "int saturated;       /* the mixer saturated at the previous step */"]
    return law, fields_, _gain_table(g, derived), ["common.c", "rotmat.c", "position.c", "se3.c"]


def _agdi(ctrl) -> tuple:

    if ctrl.projector != "scaled" or not ctrl.null_space:
        raise ValueError("only AGDI's default projector='scaled' with the null-space control is exported")
    row = A._pack_gains(ctrl.vehicle_gains, ctrl.dt)  # what the kernel flies: the vehicle's gains, derived constants
    g = ctrl.vehicle_gains
    names = [f.name for f in fields(g)] + ["f00", "f01", "f10", "f11", "h0", "h1", "e_nu", "e_c", "a_pdot", "tilt_rad", "yaw_defer_rad"]
    assert len(names) == len(row) == A.GAINS_SIZE
    kernel = [(f"G_{n.upper()}", float(v), n) for n, v in zip(names, row, strict=True)]
    v = ctrl.vehicle
    derived = [("G_THRUST_MIN", g.thrust_min_ratio * v.mass * v.g, "thrust floor, N"),
               ("G_THRUST_MAX", g.thrust_max_ratio * 4.0 * v.b * v.omega_max ** 2, "thrust ceiling, N"),
               ("G_WN2", g.filt_wn ** 2, "command filter wn^2"), ("G_ZW2", 2.0 * g.filt_zeta * g.filt_wn, "2 zeta wn")]
    check_finite([x for _, x, _ in kernel + derived], type(g).__name__)
    tables = [Table("qg_gains", kernel, "AGDIGains in the vehicle's units (gains_for_vehicle), then the kernel's "
                                        "derived constants (_pack_gains: filter ZOH, exp factors, tilt and yaw deferral in rad)"),
              Table("qg_derived", derived, "constants derived from the gains, computed once in float64")]
    sliding = bool(ctrl._sliding)
    law = [f"Law: {'AGDI' if sliding else 'GDI'} (quad_gym/baselines/agdi.py, docs/agdi.md): outer PD loop -> thrust "
           "and",
           "(phi_d, theta_d) by a 2x2 Newton step of eqs (20)-(23) -> second-order command filter (exact",
           "ZOH) -> attitude constraint chi'' + a1 chi' + a2 chi = 0 as A tau = B -> dynamically scaled inverse",
           "A* = A^T / (A A^T + nu) with nu floored at nu_min -> null-space control P zeta"
           + (" -> adaptive sliding-mode term -C A* sat(s / Phi)" if sliding else " (no sliding-mode term)"),
           "-> mixer."]
    if g.ki_z or g.tilt_thrust_taper or g.yaw_defer_deg:
        law.append(f"Deviations (docs/agdi.md, \"Model error\"): mass estimate ki_z = {g.ki_z:g}, tilt thrust taper "
                   f"{g.tilt_thrust_taper:g}, yaw deferral from {g.yaw_defer_deg:g} deg of tilt error.")
    fields_ = ["float fphi[2];       /* command filter: filtered phi_d and its rate */",
               "float ftheta[2];     /* filtered theta_d and its rate */",
               "float nu;            /* dynamic scale factor (eq 40) */",
               "float chat;          /* adaptive gain C_hat (eq 55) */",
               "float ichi;          /* int chi dt */",
               "float pprev[6];      /* previous projector P (00, 11, 22, 01, 02, 12) */",
               "float pdot[6];       /* filtered P' */",
               "float attitude_command[3]; /* filtered (phi_d, theta_d), psi_d, rad (for logging) */",
               "float rho;           /* mass estimate m_hat = m (1 + rho) (0 unless ki_z > 0) */",
               "int held;            /* the thrust limit or the mixer acted at the previous step */",
               "int initialized;     /* 1 once a step ran since the reset */"]
    return law, fields_, tables, ["common.c", "agdi.c", "agdi_init.c"], {"QG_SLIDING": int(sliding)}


#: controller class -> writer of its C program parts
EXPORTERS = {PID: _pid, SE3: _se3, AGDI: _agdi, AGDIPaper: _agdi, GDI: _agdi, AGDINominal: _agdi}


def controller_program(name: str, ctrl, prefix: str, provenance: list, digest: str) -> CProgram:
    """The :class:`CProgram` of the built controller ``ctrl`` (its nominal vehicle and period)."""
    law, state_fields, tables, frags, *switches = EXPORTERS[type(ctrl)](ctrl)
    macros = [f"#define {k} {v}" for k, v in (switches[0] if switches else {}).items()]
    subs = {"A": prefix, "AS": f"{prefix}_state", "AZ": "qg_zero_state", "LINK": ""}  # agdi.c as the entrant itself
    return CProgram(prefix=prefix, title=f"controller {name!r} exported by quad_gym", provenance=provenance, subs=subs,
                    contract=contract_lines(prefix, ctrl.vehicle, ctrl.dt, law), state_fields=state_fields,
                    tables=vehicle_tables(ctrl.vehicle, ctrl.dt) + tables, fragments=frags,
                    defines={"DT": c_float(ctrl.dt), "ENTRANT_HASH": f'"{digest}"',
                             "OMEGA_MIN": c_float(ctrl.vehicle.omega_min),
                             "OMEGA_MAX": c_float(ctrl.vehicle.omega_max)}, macros=macros)

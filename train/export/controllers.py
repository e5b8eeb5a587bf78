"""C programs of the registered controllers: each reproduces its Python kernel line by line in float32.

:data:`EXPORTERS` maps a controller class to the function that writes its :class:`CProgram`;
a controller without one (a third-party controller) cannot be exported.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import fields

from quad_gym.baselines.pid import PID
from quad_gym.baselines.se3 import SE3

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


#: controller class -> writer of its C program parts
EXPORTERS = {PID: _pid, SE3: _se3}


def controller_program(name: str, ctrl, prefix: str, provenance: list, digest: str) -> CProgram:
    """The :class:`CProgram` of the built controller ``ctrl`` (its nominal vehicle and period)."""
    law, state_fields, tables, frags = EXPORTERS[type(ctrl)](ctrl)
    return CProgram(prefix=prefix, title=f"controller {name!r} exported by quad_gym", provenance=provenance,
                    contract=contract_lines(prefix, ctrl.vehicle, ctrl.dt, law), state_fields=state_fields,
                    tables=vehicle_tables(ctrl.vehicle, ctrl.dt) + tables, fragments=frags,
                    defines={"DT": c_float(ctrl.dt), "ENTRANT_HASH": f'"{digest}"'})

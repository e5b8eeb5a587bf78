"""C99 text of an export: float32 literals, the constant tables, the header with its contract.

Every exported entrant is one ``PREFIX.h`` / ``PREFIX.c`` pair: float32 arithmetic, no heap,
nothing beyond ``<math.h>``, ``init`` / ``reset`` / ``step`` over a caller-owned state struct,
its constants (vehicle, gains, weights) as ``static const float`` arrays. The C fragments live
in ``c/`` beside this module and are joined here with the entrant's constants; ``${P}`` in a
fragment is the entrant's prefix. The text depends only on its inputs (deterministic export).
"""

from __future__ import annotations

import re
import string
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quad_gym.vehicle import (P_ALLOC_T, P_ALLOC_X, P_ALLOC_Y, P_ALLOC_Z, P_ARM, P_B, P_G, P_JX, P_JY, P_JZ, P_K,
                              P_MASS, P_OMEGA_MAX, P_OMEGA_MIN, P_ROTOR_X, P_ROTOR_Y, P_SPIN, Vehicle)

__all__ = ["c_float", "Table", "Block", "CProgram", "vehicle_tables", "fragment", "FRAGMENTS"]

FRAGMENTS = Path(__file__).resolve().parent / "c"


class ExportValueError(ValueError):
    """A constant that C float32 cannot hold (NaN, inf or out of range)."""


def c_float(x: float) -> str:
    """``x`` as a float32 C literal that reads back to the same float32 (9 significant digits)."""
    v = np.float32(x)
    if not np.isfinite(v):
        raise ExportValueError(f"constant {x!r} is not a finite float32")
    text = f"{float(v):.9g}"
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


@dataclass
class Table:
    """A ``static const float`` array with one named macro per entry (``#define NAME (array[i])``)."""

    name: str
    entries: list  # (macro name or None, value, comment)
    comment: str = ""

    def c(self) -> str:
        lines = [f"/* {self.comment} */"] if self.comment else []
        lines.append(f"static const float {self.name}[{len(self.entries)}] = {{")
        for macro, value, comment in self.entries:
            note = f"{macro}: {comment}" if macro else comment
            lines.append(f"    {c_float(value)}, /* {note} */" if note else f"    {c_float(value)},")
        lines.append("};")
        for i, (macro, _, _) in enumerate(self.entries):
            if macro:
                lines.append(f"#define {macro} ({self.name}[{i}])")
        return "\n".join(lines)


@dataclass
class Block:
    """A constant array without per-entry names (weights): ``static const TYPE name[...] = {...}``."""

    name: str
    values: np.ndarray
    comment: str = ""
    ctype: str = "float"

    def c(self) -> str:
        arr = np.asarray(self.values)
        dims = "".join(f"[{n}]" for n in arr.shape)
        fmt = c_float if self.ctype == "float" else (lambda v: str(int(v)))
        flat = [fmt(v) for v in arr.ravel()]
        per = 8 if self.ctype == "float" else 4
        lines = [f"/* {self.comment} */"] if self.comment else []
        lines.append(f"static const {self.ctype} {self.name}{dims} = {{")
        if arr.ndim == 2:  # one brace per row (-Wmissing-braces)
            w = arr.shape[1]
            lines += ["    {" + ", ".join(flat[i:i + w]) + "}," for i in range(0, len(flat), w)]
        else:
            lines += ["    " + ", ".join(flat[i:i + per]) + "," for i in range(0, len(flat), per)]
        lines.append("};")
        return "\n".join(lines)


def vehicle_tables(vehicle: Vehicle, dt: float) -> list:
    """The nominal vehicle's constants the mixer and the models use (``QG_*``), and the period."""
    p = vehicle.to_array()
    b, d, k = p[P_B], p[P_ARM], p[P_K]
    lo, hi = p[P_OMEGA_MIN] ** 2, p[P_OMEGA_MAX] ** 2
    t = p[P_ALLOC_T:P_ALLOC_T + 4]
    scalars = Table("qg_vehicle", [
        ("QG_DT", dt, "control period, s"),
        ("QG_MASS", p[P_MASS], "nominal mass, kg"),
        ("QG_G", p[P_G], "gravity, m/s^2"),
        ("QG_JX", p[P_JX], "inertia, kg m^2"), ("QG_JY", p[P_JY], ""), ("QG_JZ", p[P_JZ], ""),
        ("QG_OMEGA_MIN", p[P_OMEGA_MIN], "rotor speed range, rad/s"), ("QG_OMEGA_MAX", p[P_OMEGA_MAX], ""),
        ("QG_OMEGA_MIN_SQ", lo, "rad^2/s^2"), ("QG_OMEGA_MAX_SQ", hi, ""),
        ("QG_B", b, "thrust coefficient, N s^2"), ("QG_ARM", d, "arm, m"),
        ("QG_K", k, "drag torque coefficient, N m s^2"),
        ("QG_INV_4B", 1.0 / (4.0 * b), "mixer: 1 / (4 b)"), ("QG_INV_2DB", 1.0 / (2.0 * d * b), "1 / (2 arm b)"),
        ("QG_INV_4K", 1.0 / (4.0 * k), "1 / (4 k)"),
        ("QG_BASE_LO", max(lo / ti for ti in t), "collective range of the squared speeds"),
        ("QG_BASE_HI", min(hi / ti for ti in t), ""),
    ], "nominal vehicle (quad_gym.vehicle) and control period")
    alloc = [Table(f"QG_ALLOC_{c.upper()}", [(None, v, "") for v in p[at:at + 4]],
                   f"allocation column {c} (quad_gym.vehicle.allocation)")
             for c, at in (("t", P_ALLOC_T), ("x", P_ALLOC_X), ("y", P_ALLOC_Y), ("z", P_ALLOC_Z))]
    return [scalars] + alloc


def rotor_lines(vehicle: Vehicle) -> list:
    p = vehicle.to_array()
    return [f"rotor {i + 1}: at ({p[P_ROTOR_X + i] * p[P_ARM]:+.4f}, {p[P_ROTOR_Y + i] * p[P_ARM]:+.4f}) m in body "
            "x, y; "
            f"{'clockwise' if p[P_SPIN + i] > 0 else 'counter-clockwise'} seen from above (reaction torque "
            f"{'+z' if p[P_SPIN + i] > 0 else '-z'})"
            for i in range(4)]


def fragment(name: str, prefix: str, **subs) -> str:
    """The C fragment ``c/NAME`` with its ``${P}`` set to ``prefix`` (and any other ``${X}`` to ``subs``)."""
    return string.Template((FRAGMENTS / name).read_text()).substitute(P=prefix, **subs)


@dataclass
class CProgram:
    """One exported entrant's C pair."""

    prefix: str
    title: str  # one line: what this is
    provenance: list  # lines: entrant, hash, command
    contract: list  # lines of the header's contract
    state_fields: list  # C member declarations of the state struct
    tables: list  # Table objects
    fragments: list  # C fragment names, in order
    defines: dict = field(default_factory=dict)  # public #defines of the header
    macros: list = field(default_factory=list)  # private #define lines of the source (feature switches)
    subs: dict = field(default_factory=dict)  # the fragments' other ${X} placeholders
    types: list = field(default_factory=list)  # header lines before the state struct (nested state types)

    def header(self) -> str:
        P, guard = self.prefix, self.prefix.upper() + "_H"
        out = [f"/* {P}.h -- {self.title}", " *"]
        out += [f" * {line}".rstrip() for line in self.provenance]
        out += [" *", " * CONTRACT"]
        out += [f" * {line}".rstrip() for line in self.contract]
        out += [" */", f"#ifndef {guard}", f"#define {guard}", ""]
        for name, value in self.defines.items():
            out.append(f"#define {P.upper()}_{name} {value}")
        out += [""] + self.types
        out += ["/* Caller-owned state: one per vehicle; nothing else is kept between calls. */", "typedef struct {"]
        out += [f"    {decl}" for decl in self.state_fields]
        out += [f"}} {P}_state;", "",
                "/* Once, before the first step (the state is then as after a reset). */",
                f"void {P}_init({P}_state *st);",
                "/* At the start of every flight: integrators, filters and previous values cleared. */",
                f"void {P}_reset({P}_state *st);",
                f"/* One control step (every {P.upper()}_DT seconds); returns 1 when the mixer saturated. */",
                f"int {P}_step({P}_state *st, const float measured[12], const float reference[12], float omega[4]);",
                "/* Euler angles (phi, theta, psi) of a unit quaternion (w, x, y, z), as the simulator's. */",
                f"void {P}_euler_from_quat(const float q[4], float euler[3]);", "",
                "/* Generic names, for code written for any exported entrant (examples/crazyflie_app). */",
                f"#define QG_ENTRANT_STATE {P}_state", f"#define QG_ENTRANT_INIT {P}_init",
                f"#define QG_ENTRANT_RESET {P}_reset", f"#define QG_ENTRANT_STEP {P}_step",
                f"#define QG_ENTRANT_EULER_FROM_QUAT {P}_euler_from_quat",
                f"#define QG_ENTRANT_HASH {P.upper()}_ENTRANT_HASH", f"#define QG_ENTRANT_DT {P.upper()}_DT",
                f"#define QG_ENTRANT_OMEGA_MAX {P.upper()}_OMEGA_MAX", "",
                f"#endif /* {guard} */", ""]
        return "\n".join(out)

    def source(self) -> str:
        P = self.prefix
        out = [f"/* {P}.c -- {self.title}", " *"]
        out += [f" * {line}".rstrip() for line in self.provenance]
        out += [" * The contract is in the header. C99, float32, no heap, only <math.h>. */", "",
                "#include <math.h>", "", f'#include "{P}.h"', ""]
        for t in self.tables:
            out += [t.c(), ""]
        out += self.macros + ([""] if self.macros else [])
        out += [f"static const {P}_state qg_zero_state; /* all zero: the state after a reset */", ""]
        for name in self.fragments:
            out += [fragment(name, P, **self.subs).rstrip(), ""]
        return "\n".join(out)


def check_finite(values, what: str) -> None:
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > float(np.finfo(np.float32).max)):
        raise ExportValueError(f"{what}: every constant must be a finite float32")


def c_prefix(*parts) -> str:
    """A C identifier prefix from names: ``qg_`` + lower-case alphanumerics and underscores."""
    text = "_".join(p for p in parts if p)
    return "qg_" + (re.sub(r"[^0-9a-zA-Z]+", "_", text).strip("_").lower() or "entrant")

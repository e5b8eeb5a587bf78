"""The contract every exported entrant's header states, and the hash of the entrant it came from."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from quad_gym.vehicle import Vehicle

from .ccode import rotor_lines

__all__ = ["entrant_hash", "file_sha256", "contract_lines"]


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def entrant_hash(payload: dict) -> str:
    """sha256 of the canonical JSON of everything the entrant's behaviour depends on."""
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()


def contract_lines(prefix: str, vehicle: Vehicle, dt: float, law: list) -> list:
    """Units, frames, axis and quaternion order, rate and saturation of ``PREFIX_step``;
    ``law`` adds the lines that say what this entrant computes."""
    P = prefix
    return [
        f"Call {P}_init(&st) once and {P}_reset(&st) at the start of every flight, then every",
        f"{dt:g} s ({1.0 / dt:g} Hz, {P.upper()}_DT) sat = {P}_step(&st, measured, reference, omega).",
        "The gains, the nominal vehicle and the control period are compiled in: another rate or",
        "vehicle needs another export (quad-gym export --rate, --vehicle).",
        "",
        "Frames: world x, y horizontal and z up (right-handed, gravity along -z); body x forward,",
        "y left, z up (FLU). Attitude R = Rz(psi) Ry(theta) Rx(phi) maps body to world (Z-Y-X).",
        "",
        "measured[12], the state estimate (all float32, SI units):",
        "  [0..2]  position x, y, z, m, world",
        "  [3..5]  velocity, m/s, world",
        "  [6..8]  Euler angles phi (roll), theta (pitch), psi (yaw), rad, Z-Y-X as above; from a",
        f"          unit quaternion (w, x, y, z), scalar first, body to world: {P}_euler_from_quat",
        "  [9..11] body rates p, q, r, rad/s, body frame",
        "reference[12], the set-point at this step:",
        "  [0..2] position, m; [3..5] velocity, m/s; [6..8] acceleration, m/s^2 (world);",
        "  [9] yaw, rad, in (-pi, pi]; [10] yaw rate, rad/s; [11] yaw acceleration, rad/s^2",
        f"omega[4], the output: rotor speed commands, rad/s, in [{vehicle.omega_min:g}, {vehicle.omega_max:g}]",
        "  (the inverse mixer saturates: collective thrust first, then roll and pitch scaled together,",
        "  then yaw; the return value is 1 when any stage cut). Rotor thrust b w^2, drag torque k w^2:",
        *(f"  {line}" for line in rotor_lines(vehicle)),
        "",
        *law,
    ]

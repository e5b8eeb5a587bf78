"""The one info schema of both envs: :func:`info_views` builds it from info vectors.

The single env's ``info`` is ``info_views(row)`` of its one (copied) info vector; the
vector env's ``infos`` is ``info_views(rows, masks=...)`` of the (N, INFO_SIZE) copy, so
every key has the same meaning, the env axis first, and Gymnasium's ``"_key"`` masks:

=================== ============== ==================================================
key                 single env     meaning
=================== ============== ==================================================
position, velocity  (3,)           true state, world frame, SI
euler               (3,)           phi, theta, psi (rad)
body_rates          (3,)           p, q, r (rad/s)
rotor_speeds        (4,)           rad/s
reference           dict           position, velocity, acceleration (3,), yaw,
                                   yaw_rate, yaw_acc (scalars)
reference_vector    (12,)          the same reference as one vector (``REF_*`` layout)
measured            (12,)          position, velocity, euler, rates: what a controller takes
wind                (3,)           air velocity, world frame
time, tilt          scalar         s; angle of the body z axis from vertical (rad)
termination         str            reason name, one of ``REASONS`` ("none", "crash", ...)
termination_code    int            its index in ``REASONS``
guard_active        bool           (``residual_guard`` only) the guard held the residual at zero
                                   at the step just taken
guard_triggers      int            (``residual_guard`` only) times the guard engaged this episode
battery_charge      float          (a vehicle with a battery only) its charge, 0-1, after the step
battery_voltage     float          (a vehicle with a battery only) its terminal voltage over the step, V
params_true         (NUM_FIELDS,)  at reset: the episode's plant parameters (``PARAM_NAMES``):
                                   **the** key for the true parameters, in both envs
=================== ============== ==================================================

In the vector env each array gains the env axis ((N, 3), (N,), ...), ``termination`` is
an (N,) array of ``str`` (dtype object, like Gymnasium's vector envs; ``infos["termination"]
== "crash"`` is a bool mask) and every key
``k`` has its mask ``"_k"`` (all True; ``reference`` has its own inner masks).
``params_true`` is reset-only: the single env gives it from ``reset()``; the vector env
at every call, with ``"_params_true"`` True only for the envs whose episode began at that
call (reset, autoreset; unmasked rows are not to be read: zeros when no episode began,
else those envs' current plants), which is what Gymnasium's vector envs over the single
env report. The single env's ``reset()`` also gives ``params``, a **deprecated alias**
kept for existing code: the same ``true`` values as a dict by name (``dict(zip(PARAM_NAMES,
info["params_true"]))``) and the ``nominal`` ones (``env.unwrapped.config.vehicle``); the
vector env has no such key. New code reads ``params_true``, which means the same in both envs.

``info_format="numeric"`` (an env keyword, :data:`INFO_FORMATS`; the default is
``"gymnasium"``, the schema above) is for tensor-based clients (TorchRL's ``GymEnv`` and
``GymWrapper``), which infer one fixed spec per key from the first info: every value is a
number or a numeric array, and every key is present at every call. It leaves out the three
keys with no tensor form, each of which has a numeric twin: ``reference``
(``reference_vector``), ``termination`` (``termination_code``, ``REASONS[code]``) and
``params`` (``params_true``; the nominal values are the env's ``config.vehicle``), and
gives ``params_true`` at every call: the plant of the episode in progress (constant over
an episode); in the vector env for every env, so its mask ``"_params_true"`` is all True
like every other mask. Both envs give the same keys, so Gymnasium's vector envs over the
single env give what the native vector env gives.
"""

from __future__ import annotations

import numpy as np

from . import layout as L

__all__ = ["info_views", "REASON_NAMES", "INFO_FORMATS", "NON_NUMERIC_KEYS"]

#: The values of the envs' ``info_format`` keyword (the first is the default).
INFO_FORMATS = ("gymnasium", "numeric")

#: The keys that the ``"numeric"`` format leaves out (each has a numeric twin).
NON_NUMERIC_KEYS = ("reference", "termination", "params")

#: Reason names as a numpy array of ``str`` objects, indexed by code (``REASON_NAMES[codes]``):
#: dtype object, as Gymnasium's own vector envs store strings (``gymnasium.utils``'
#: ``data_equivalence`` and other clients cannot handle numpy's fixed-width str dtype).
REASON_NAMES = np.array(L.REASONS, dtype=object)

def info_views(rows: np.ndarray, masks: np.ndarray | None = None, numeric: bool = False, guard: bool = False,
               battery: bool = False) -> dict:
    """The info dict of ``rows``: one info vector (INFO_SIZE,) or a batch (N, INFO_SIZE).

    The arrays are views of ``rows`` (pass a copy the caller may keep). ``masks``: an (N,)
    bool array used as every ``"_key"`` mask of a batch (the vector env passes one shared,
    read-only all-True array); None adds no masks. ``numeric``: the ``"numeric"`` format's
    keys (without ``reference`` and ``termination``; the envs add ``params_true``). ``guard``:
    add ``guard_active`` and ``guard_triggers`` (an env with ``residual_guard``); ``battery``: add
    ``battery_charge`` and ``battery_voltage`` (a vehicle with a battery). (Two
    spelled-out branches: this runs every step, and indexing with ``...`` costs several
    times a plain slice.)
    """
    if rows.ndim == 1:  # the single env, every step: the layout's slices bound as module constants
        ref = rows[_REF]
        code = int(rows[_REASON])
        out = {
            "position": rows[_POS],
            "velocity": rows[_VEL],
            "euler": rows[_EULER],
            "body_rates": rows[_RATES],
            "rotor_speeds": rows[_ROTORS],
            "reference": {"position": ref[_REF_POS], "velocity": ref[_REF_VEL], "acceleration": ref[_REF_ACC],
                          "yaw": ref[_REF_YAW], "yaw_rate": ref[_REF_YAW_RATE], "yaw_acc": ref[_REF_YAW_ACC]},
            "reference_vector": ref,
            "measured": rows[_MEASURED],
            "wind": rows[_WIND],
            "time": rows[_TIME],
            "tilt": rows[_TILT],
            "termination": _REASONS[code],
            "termination_code": code,
        }
        if numeric:  # numpy scalars only: clients read every value's dtype
            del out["reference"], out["termination"]
            out["termination_code"] = np.int64(code)
        if guard:
            active, triggers = rows[L.INFO_GUARD_ACTIVE] > 0.5, int(rows[L.INFO_GUARD_TRIGGERS])
            out["guard_active"] = np.bool_(active) if numeric else bool(active)
            out["guard_triggers"] = np.int64(triggers) if numeric else triggers
        if battery:
            out["battery_charge"], out["battery_voltage"] = rows[L.INFO_BATTERY_CHARGE], rows[L.INFO_BATTERY_VOLTAGE]
        return out
    ref = rows[:, L.INFO_REF]
    codes = rows[:, L.INFO_REASON].astype(np.int64)
    reference = {"position": ref[:, L.REF_POS], "velocity": ref[:, L.REF_VEL], "acceleration": ref[:, L.REF_ACC],
                 "yaw": ref[:, L.REF_YAW], "yaw_rate": ref[:, L.REF_YAW_RATE], "yaw_acc": ref[:, L.REF_YAW_ACC]}
    out = {
        "position": rows[:, L.INFO_POS],
        "velocity": rows[:, L.INFO_VEL],
        "euler": rows[:, L.INFO_EULER],
        "body_rates": rows[:, L.INFO_RATES],
        "rotor_speeds": rows[:, L.INFO_ROTORS],
        "reference": reference,
        "reference_vector": ref,
        "measured": rows[:, L.INFO_MEASURED],
        "wind": rows[:, L.INFO_WIND],
        "time": rows[:, L.INFO_TIME],
        "tilt": rows[:, L.INFO_TILT],
        "termination": REASON_NAMES[codes],
        "termination_code": codes,
    }
    if numeric:
        del out["reference"], out["termination"]
    if guard:
        out["guard_active"] = rows[:, L.INFO_GUARD_ACTIVE] > 0.5
        out["guard_triggers"] = rows[:, L.INFO_GUARD_TRIGGERS].astype(np.int64)
    if battery:
        out["battery_charge"], out["battery_voltage"] = rows[:, L.INFO_BATTERY_CHARGE], rows[:, L.INFO_BATTERY_VOLTAGE]
    if masks is not None:
        for name in _REFERENCE_KEYS:
            reference["_" + name] = masks
        extra = (_GUARD_KEYS if guard else ()) + (_BATTERY_KEYS if battery else ())
        for name in (_NUMERIC_KEYS if numeric else _KEYS) + extra:
            out["_" + name] = masks
    return out


_POS, _VEL, _EULER, _RATES, _ROTORS = L.INFO_POS, L.INFO_VEL, L.INFO_EULER, L.INFO_RATES, L.INFO_ROTORS
_REF, _MEASURED, _WIND, _TIME, _TILT, _REASON = (L.INFO_REF, L.INFO_MEASURED, L.INFO_WIND, L.INFO_TIME, L.INFO_TILT,
                                                 L.INFO_REASON)
_REF_POS, _REF_VEL, _REF_ACC = L.REF_POS, L.REF_VEL, L.REF_ACC
_REF_YAW, _REF_YAW_RATE, _REF_YAW_ACC = L.REF_YAW, L.REF_YAW_RATE, L.REF_YAW_ACC
_REASONS = L.REASONS
_REFERENCE_KEYS = ("position", "velocity", "acceleration", "yaw", "yaw_rate", "yaw_acc")
_KEYS = ("position", "velocity", "euler", "body_rates", "rotor_speeds", "reference", "reference_vector", "measured",
         "wind", "time", "tilt", "termination", "termination_code")
_NUMERIC_KEYS = tuple(k for k in _KEYS if k not in NON_NUMERIC_KEYS)
_GUARD_KEYS = ("guard_active", "guard_triggers")
_BATTERY_KEYS = ("battery_charge", "battery_voltage")

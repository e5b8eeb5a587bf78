"""Wind models: steady mean + sinusoidal gusts + Dryden turbulence, seeded and composable.

Output convention (``docs/conventions.md``): world frame (ENU, z up), m/s, the velocity
*of the air*. The three components add:

    wind(t) = mean + gust(t) + R(psi_u) [u_t, v_t, w_t]

Mean wind
    ``speed`` (horizontal, m/s) blowing *towards* the heading ``direction_deg``, measured
    in the world x-y plane from +x counter-clockwise (math convention, **not** the
    meteorological "from" convention): ``direction_deg=0`` blows towards +x (east),
    ``90`` towards +y (north). ``vertical`` adds a constant z component (m/s, + = up).
    With ``random_direction=True`` the heading is drawn uniformly in [0, 360) deg once per
    episode (``direction_deg`` is then ignored).

Gusts
    ``gust_amplitude * sin(2 pi t / gust_period + phase)`` along the horizontal heading
    ``gust_direction_deg`` (default ``None``: along the mean-wind heading, drawn or not).
    The phase is drawn uniformly in [0, 2 pi) once per episode. ``t`` is the simulation
    time passed to ``wind_step``.

Dryden turbulence, MIL-F-8785C sec. 3.7 (atmospheric disturbances; the same
low-altitude model is in MIL-HDBK-1797), low altitude h < 1000 ft, with h in ft and W20
the wind speed at 20 ft:

    L_w = h,            L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2
    H_w(s) = same form as H_v with L_w, sigma_w

Intensity: ``turbulence`` in {"none", "light", "moderate", "severe"} means W20 = 0, 15,
30, 45 knots (the light / moderate / severe low-altitude intensities of MIL-F-8785C and
MIL-HDBK-1797), or an explicit ``w20`` in m/s. u is along the mean-wind heading, v is
horizontal and 90 deg to its left, w is world-up (the MIL low-altitude axes are aligned
with the mean wind). W20 = 0 gives exactly zero turbulence (the filters are not run).

Choices (the spec leaves these to the implementer):

* **Altitude** (the ``altitude`` argument, m above ground, usually the vehicle's z) is
  clamped to [10 ft, 1000 ft] = [3.048 m, 304.8 m]: the model degenerates as h -> 0
  (L_w = h -> 0) and is only defined below 1000 ft. A hovering quadrotor near the
  ground therefore sees the 10 ft scales (L_w = 3.05 m, L_u = 23.0 m,
  sigma_u = 1.96 sigma_w).
* **Convection speed V** (spatial-to-temporal conversion, Omega = omega / V). The
  vehicle's airspeed is not passed in; the turbulence is a frozen field convected past
  the vehicle by the mean wind, so ``V = airspeed`` if given, else
  ``max(speed, MIN_CONVECTION_SPEED = 1 m/s)``. The floor keeps the correlation times
  L/V finite in calm air. The turbulence presets set ``airspeed = W20`` (see below).
* **Discretisation** is exact at any dt, so the variances and autocorrelations at the
  sample times do not depend on the control rate. u (first order):
  ``x <- a x + sqrt(1 - a^2) n`` with ``a = exp(-V dt / L_u)``. v and w keep the
  true second-order Dryden form (not a first-order approximation, so the spectrum and
  the characteristic negative lobe of the autocorrelation
  ``R(tau) = sigma^2 (1 - tau/(2T)) exp(-tau/T)``, T = L/V, are right). The
  normalised filter is realised as two cascaded lags driven by unit white noise and
  advanced by its exact transition matrix plus the exact (Cholesky-factored) process
  noise covariance. Note the integral time scale of v and w is T/2 = L/(2V) (that is
  what the Dryden transverse spectrum implies), the one of u is T = L_u/V. "Exact"
  holds with the altitude (hence L) held over the step, which is how it is passed.
* The filter states are kept **normalised** (unit stationary variance) and multiplied
  by sigma(h) on output; the stationary distribution of the normalised state does not
  depend on L/V, so a changing altitude changes the scales without transients.

Determinism: per-episode quantities (direction, gust phase) come from
``WindSpec.sample_params(rng)``; the turbulence noise is ``quad_gym.rng.hash_normal(key,
counter, channel)`` with counter 0 for ``wind_reset`` and ``step + 1`` for
``wind_step``, channels 0-4, so a given (params, key) gives the same series in a batch
or alone. Give the wind its own key (not one shared with another noise source).

Presets (``WIND_PRESETS``): "none"; "steady" 5 m/s towards +x; "gusts" 2 m/s towards +x
plus a 3 m/s, 5 s gust along it; "light/moderate/severe_turbulence" the Dryden levels
alone (no mean wind), convected at V = W20; "paper" (see ``WIND_PRESETS``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from numba import njit

from quad_gym.envs.layout import (
    WIND_CONV_SPEED, WIND_GUST_AT, WIND_GUST_OMEGA, WIND_GUST_PHASE, WIND_MEAN_AT, WIND_PARAM_SIZE, WIND_STATE_SIZE,
    WIND_STATE_U, WIND_STATE_V_AT, WIND_STATE_W_AT, WIND_TURB_COS, WIND_TURB_SIN, WIND_W20,
)
from quad_gym.rng import hash_normal, splitmix64

from .presets import resolve_preset

__all__ = [
    "WindSpec",
    "WIND_PRESETS",
    "TURBULENCE_W20_KNOTS",
    "MIN_CONVECTION_SPEED",
    "WIND_PARAM_SIZE",
    "WIND_STATE_SIZE",
    "WP",
    "make_wind",
    "wind_reset",
    "wind_step",
    "wind_series",
    "dryden_scales",
]

FT = 0.3048  # m per ft
KNOT = 1852.0 / 3600.0  # m/s per knot

#: W20 (knots) of the MIL-F-8785C / MIL-HDBK-1797 low-altitude intensities.
TURBULENCE_W20_KNOTS = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}

#: Floor of the frozen-field convection speed V when ``airspeed`` is not given (m/s).
MIN_CONVECTION_SPEED = 1.0

# Altitude range of the MIL-F-8785C low-altitude model (ft).
_H_MIN_FT = 10.0
_H_MAX_FT = 1000.0

# Second-order (v, w) output y = k (x1 + c x2) of the cascade x1' = -x1/T + sqrt(2/T) n,
# x2' = (x1 - x2)/T: c places the zero at s = -1/(sqrt(3) T) as in H_v; the stationary
# covariance is P = [[1, 1/2], [1/2, 1/2]], so Var(x1 + c x2) = 1 + c + c^2/2 = 2/3.
_C2 = 1.0 / math.sqrt(3.0) - 1.0
_K2 = math.sqrt(1.5)


class WP:
    """Indices into the per-episode wind parameter vector (``WIND_PARAM_SIZE`` floats), for
    Python code; the layout is declared in :mod:`quad_gym.envs.layout` (``WIND_*``)."""

    MEAN_X, MEAN_Y, MEAN_Z = WIND_MEAN_AT, WIND_MEAN_AT + 1, WIND_MEAN_AT + 2  # mean wind, world frame, m/s
    GUST_X, GUST_Y, GUST_Z = WIND_GUST_AT, WIND_GUST_AT + 1, WIND_GUST_AT + 2  # gust amplitude vector, m/s
    GUST_OMEGA = WIND_GUST_OMEGA  # 2 pi / gust_period, rad/s
    GUST_PHASE = WIND_GUST_PHASE  # rad
    TURB_COS, TURB_SIN = WIND_TURB_COS, WIND_TURB_SIN  # heading of the turbulence u axis (mean-wind heading)
    W20 = WIND_W20  # m/s, 0 = no turbulence
    CONV_SPEED = WIND_CONV_SPEED  # frozen-field convection speed V, m/s


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True)
class WindSpec:
    """A wind scenario (see the module docstring for the model and conventions).

    All speeds in m/s, angles in degrees, times in s. Invalid values raise
    ``ValueError`` naming the field and its allowed range.
    """

    speed: float = 0.0  # horizontal mean wind speed, >= 0
    direction_deg: float = 0.0  # heading the air moves towards, from +x counter-clockwise
    vertical: float = 0.0  # vertical mean wind, + = up
    random_direction: bool = False  # draw the mean heading uniformly per episode
    gust_amplitude: float = 0.0  # sinusoidal gust amplitude, >= 0
    gust_period: float = 10.0  # > 0
    gust_direction_deg: Optional[float] = None  # None: along the mean-wind heading
    turbulence: str = "none"  # "none" | "light" | "moderate" | "severe"
    w20: Optional[float] = None  # explicit W20 (m/s, >= 0); excludes `turbulence`
    airspeed: Optional[float] = None  # convection speed V (> 0); None: max(speed, 1 m/s)

    def __post_init__(self) -> None:
        def check(name, ok, allowed):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and ok(value)):
                raise ValueError(f"WindSpec.{name} must be {allowed}, got {value!r}")

        check("speed", lambda v: v >= 0, "a finite number >= 0 (m/s)")
        check("direction_deg", lambda v: True, "a finite number (deg)")
        check("vertical", lambda v: True, "a finite number (m/s)")
        check("gust_amplitude", lambda v: v >= 0, "a finite number >= 0 (m/s)")
        check("gust_period", lambda v: v > 0, "a finite number > 0 (s)")
        if self.gust_direction_deg is not None:
            check("gust_direction_deg", lambda v: True, "None or a finite number (deg)")
        if self.w20 is not None:
            check("w20", lambda v: v >= 0, "None or a finite number >= 0 (m/s)")
        if self.airspeed is not None:
            check("airspeed", lambda v: v > 0, "None or a finite number > 0 (m/s)")
        if not isinstance(self.random_direction, (bool, np.bool_)):
            raise ValueError(f"WindSpec.random_direction must be a bool, got {self.random_direction!r}")
        if self.turbulence not in TURBULENCE_W20_KNOTS:
            raise ValueError(
                f"WindSpec.turbulence must be one of {list(TURBULENCE_W20_KNOTS)}, got {self.turbulence!r}"
            )
        if self.w20 is not None and self.turbulence != "none":
            raise ValueError(
                f"WindSpec.w20={self.w20!r} and WindSpec.turbulence={self.turbulence!r} both set the "
                "turbulence intensity; give one of them (turbulence='none' with an explicit w20)"
            )

    # Derived quantities -------------------------------------------------
    @property
    def w20_mps(self) -> float:
        """The turbulence intensity W20 in m/s (0 = no turbulence)."""
        if self.w20 is not None:
            return float(self.w20)
        return TURBULENCE_W20_KNOTS[self.turbulence] * KNOT

    @property
    def convection_speed(self) -> float:
        """V of the spatial-to-temporal conversion (m/s)."""
        if self.airspeed is not None:
            return float(self.airspeed)
        return max(float(self.speed), MIN_CONVECTION_SPEED)

    def replace(self, **changes) -> "WindSpec":
        """A copy with some fields changed (validated like the constructor)."""
        _check_keys(changes)
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def _fixed_params(self) -> np.ndarray:
        """:func:`_draw_free_params` of this spec, computed once (kept outside the fields, so
        equality, hashing and ``as_dict`` ignore it)."""
        cached = self.__dict__.get("_fixed")
        if cached is None:
            cached = _draw_free_params(self)
            cached.flags.writeable = False
            object.__setattr__(self, "_fixed", cached)
        return cached

    def sample_params(self, rng: np.random.Generator, out=None) -> np.ndarray:
        """The per-episode parameter vector (``WIND_PARAM_SIZE`` float64, layout ``WP``),
        written into ``out`` (and returned) when given.

        Always draws exactly two uniforms from ``rng`` (direction, then gust phase),
        whether or not they are used, so the generator's later draws do not depend on
        the wind settings.
        """
        u_dir, u_phase = rng.random(2)
        wp = np.zeros(WIND_PARAM_SIZE, dtype=np.float64) if out is None else out
        wp[:] = self._fixed_params()
        wp[WP.GUST_PHASE] = 2.0 * math.pi * u_phase
        if self.random_direction:
            heading = 2.0 * math.pi * u_dir
            gust_heading = heading if self.gust_direction_deg is None else math.radians(self.gust_direction_deg)
            _write_headings(self, heading, gust_heading, wp)
        return wp


def _draw_free_params(spec: WindSpec) -> np.ndarray:
    """The entries of :meth:`WindSpec.sample_params` that no draw changes (all but the gust
    phase, and the headings of a random direction)."""
    wp = np.zeros(WIND_PARAM_SIZE, dtype=np.float64)
    heading = math.radians(spec.direction_deg)
    gust_heading = heading if spec.gust_direction_deg is None else math.radians(spec.gust_direction_deg)
    _write_headings(spec, heading, gust_heading, wp)
    wp[WP.MEAN_Z] = spec.vertical
    wp[WP.GUST_Z] = 0.0
    wp[WP.GUST_OMEGA] = 2.0 * math.pi / spec.gust_period
    wp[WP.W20] = spec.w20_mps
    wp[WP.CONV_SPEED] = spec.convection_speed
    return wp


def _write_headings(spec: WindSpec, heading: float, gust_heading: float, wp: np.ndarray) -> None:
    c, s = math.cos(heading), math.sin(heading)
    wp[WP.MEAN_X] = spec.speed * c
    wp[WP.MEAN_Y] = spec.speed * s
    wp[WP.GUST_X] = spec.gust_amplitude * math.cos(gust_heading)
    wp[WP.GUST_Y] = spec.gust_amplitude * math.sin(gust_heading)
    wp[WP.TURB_COS] = c
    wp[WP.TURB_SIN] = s


_FIELDS = tuple(f.name for f in dataclasses.fields(WindSpec))


def _check_keys(d) -> None:
    unknown = sorted(set(d) - set(_FIELDS))
    if unknown:
        raise ValueError(f"unknown WindSpec field(s) {unknown}; allowed: {list(_FIELDS)}")


def _turbulence_preset(level: str) -> WindSpec:
    # Turbulence only (no mean), but convected at the W20 that MIL-F-8785C associates with
    # the level; with the 1 m/s calm-air floor the u correlation time at 10 ft would be 23 s.
    return WindSpec(turbulence=level, airspeed=TURBULENCE_W20_KNOTS[level] * KNOT)


#: Named scenarios. "paper" stands in for the AGDI paper's scenario B "continuous wind
#: field" (its figure is not available): a smoothly time-varying wind made of a 3 m/s mean
#: towards 45 deg, a 1 m/s gust of 8 s period along it, and Dryden turbulence with
#: W20 = 3 m/s (W20 is the 20 ft wind speed in MIL-F-8785C, so it is set equal to the mean;
#: the "light" W20 = 15 kn would dwarf a 3 m/s mean), convected at the 3 m/s mean.
WIND_PRESETS: dict[str, WindSpec] = {
    "none": WindSpec(),
    "steady": WindSpec(speed=5.0, direction_deg=0.0),
    "gusts": WindSpec(speed=2.0, direction_deg=0.0, gust_amplitude=3.0, gust_period=5.0),
    "light_turbulence": _turbulence_preset("light"),
    "moderate_turbulence": _turbulence_preset("moderate"),
    "severe_turbulence": _turbulence_preset("severe"),
    "paper": WindSpec(speed=3.0, direction_deg=45.0, gust_amplitude=1.0, gust_period=8.0, w20=3.0),
}


def make_wind(wind=None) -> WindSpec:
    """A ``WindSpec`` from a preset name, a ``WindSpec``, a dict of fields, or ``None``.

    A dict may hold ``"preset"`` to start from a preset and override some fields, e.g.
    ``{"preset": "paper", "speed": 5.0}``.
    """
    return resolve_preset("wind", wind, WindSpec, WIND_PRESETS, default="none", from_dict=_wind_from_dict,
                          error=TypeError)


def _wind_from_dict(fields: dict) -> WindSpec:
    base = make_wind(fields.pop("preset")) if "preset" in fields else WIND_PRESETS["none"]
    _check_keys(fields)
    return dataclasses.replace(base, **fields)


# ---------------------------------------------------------------------------------------
# Kernels (scalar, allocation-free)
# ---------------------------------------------------------------------------------------


@njit(cache=True)
def dryden_scales(w20, altitude):
    """MIL-F-8785C low-altitude scales: (sigma_u, sigma_v, sigma_w, L_u, L_v, L_w), SI.

    ``w20`` in m/s, ``altitude`` in m (clamped to [10, 1000] ft; NaN -> 10 ft).
    """
    h = altitude / FT
    if not h >= _H_MIN_FT:
        h = _H_MIN_FT
    if h > _H_MAX_FT:
        h = _H_MAX_FT
    base = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20
    sigma_u = sigma_w / base**0.4
    l_u = h / base**1.2 * FT
    return sigma_u, sigma_u, sigma_w, l_u, l_u, h * FT


@njit(cache=True)
def _second_order_coeffs(r):
    # Exact discretisation of the normalised cascade over dt = r T: transition
    # Phi = exp(-r) [[1, 0], [r, 1]] and process noise covariance
    # Q = 2 int_0^r exp(-2s) [[1, s], [s, s^2]] ds = [[P1, P2/2], [P2/2, P3/2]] with
    # P_n = P(n, 2r) the regularised lower incomplete gamma function. Returns
    # (phi, l11, l21, l22), the Cholesky factor of Q.
    phi = math.exp(-r)
    e2 = phi * phi
    x = 2.0 * r
    if x < 1.0:
        # P_n = exp(-x) sum_{k>=n} x^k/k!: summing the positive tail avoids the
        # cancellation of 1 - exp(-x) sum_{k<n} x^k/k! when dt << L/V.
        term = x * x * x / 6.0
        tail = term
        k = 3
        while term > 1e-17 * tail:
            k += 1
            term *= x / k
            tail += term
        p3 = e2 * tail
        p2 = e2 * (0.5 * x * x + tail)
        p1 = e2 * (x + 0.5 * x * x + tail)
    else:
        p1 = 1.0 - e2
        p2 = 1.0 - e2 * (1.0 + x)
        p3 = 1.0 - e2 * (1.0 + x + 0.5 * x * x)
    l11 = math.sqrt(p1)
    l21 = 0.5 * p2 / l11 if l11 > 0.0 else 0.0
    s = 0.5 * p3 - l21 * l21
    l22 = math.sqrt(s) if s > 0.0 else 0.0
    return phi, l11, l21, l22


@njit(cache=True)
def _step_first_order(x, r, n):
    # Exact AR(1) of a unit-variance OU process over dt = r T.
    a = math.exp(-r)
    return a * x + math.sqrt(-math.expm1(-2.0 * r)) * n


@njit(cache=True)
def _step_second_order(ws, i, r, n1, n2):
    phi, l11, l21, l22 = _second_order_coeffs(r)
    x1 = ws[i]
    x2 = ws[i + 1]
    ws[i] = phi * x1 + l11 * n1
    ws[i + 1] = phi * (r * x1 + x2) + l21 * n1 + l22 * n2


@njit(cache=True)
def wind_reset(wp, ws, key):
    """Draw the normalised turbulence state from its stationary distribution.

    Noise: ``hash_normal(key, 0, channel)``, channels 0-4. ``wp`` is unused today (the
    normalised stationary law does not depend on the scales) but kept for the interface.
    """
    k = np.uint64(key)
    c0 = np.uint64(0)
    ws[WIND_STATE_U] = hash_normal(k, c0, np.uint64(0))
    # Cholesky factor of P = [[1, 1/2], [1/2, 1/2]] is [[1, 0], [1/2, 1/2]]; channels 1-2
    # for the v cascade, 3-4 for the w cascade.
    for i in (WIND_STATE_V_AT, WIND_STATE_W_AT):
        n1 = hash_normal(k, c0, np.uint64(i))
        n2 = hash_normal(k, c0, np.uint64(i + 1))
        ws[i] = n1
        ws[i + 1] = 0.5 * n1 + 0.5 * n2


@njit(cache=True)
def wind_step(wp, ws, key, step, t, dt, altitude, out):
    """Advance the turbulence by ``dt`` and write the wind at time ``t`` into ``out[0:3]``.

    ``wp``: parameter vector (``WP`` layout), ``ws``: state (``WIND_STATE_SIZE``, updated
    in place), ``key``: uint64 episode key, ``step``: control-step counter (noise counter
    ``step + 1``), ``t``: time for the gust (s), ``dt``: time step (s), ``altitude``: m
    above ground. ``out``: world-frame air velocity, m/s.
    """
    vx = wp[WIND_MEAN_AT]
    vy = wp[WIND_MEAN_AT + 1]
    vz = wp[WIND_MEAN_AT + 2]
    # Gust.
    g = math.sin(wp[WIND_GUST_OMEGA] * t + wp[WIND_GUST_PHASE])
    vx += wp[WIND_GUST_AT] * g
    vy += wp[WIND_GUST_AT + 1] * g
    vz += wp[WIND_GUST_AT + 2] * g
    w20 = wp[WIND_W20]
    if w20 > 0.0:
        sig_u, sig_v, sig_w, l_u, l_v, l_w = dryden_scales(w20, altitude)
        v = wp[WIND_CONV_SPEED]
        k = np.uint64(key)
        c = np.uint64(step) + np.uint64(1)
        iu, iv, iw = WIND_STATE_U, WIND_STATE_V_AT, WIND_STATE_W_AT
        ws[iu] = _step_first_order(ws[iu], v * dt / l_u, hash_normal(k, c, np.uint64(0)))
        _step_second_order(ws, iv, v * dt / l_v, hash_normal(k, c, np.uint64(1)), hash_normal(k, c, np.uint64(2)))
        _step_second_order(ws, iw, v * dt / l_w, hash_normal(k, c, np.uint64(3)), hash_normal(k, c, np.uint64(4)))
        tu = sig_u * ws[iu]
        tv = sig_v * _K2 * (ws[iv] + _C2 * ws[iv + 1])
        tw = sig_w * _K2 * (ws[iw] + _C2 * ws[iw + 1])
        # u along the mean-wind heading, v 90 deg to its left, w up.
        ch = wp[WIND_TURB_COS]
        sh = wp[WIND_TURB_SIN]
        vx += ch * tu - sh * tv
        vy += sh * tu + ch * tv
        vz += tw
    out[0] = vx
    out[1] = vy
    out[2] = vz


@njit(cache=True)
def _series_kernel(wp, key, dt, altitude, out):
    ws = np.empty(WIND_STATE_SIZE)
    wind_reset(wp, ws, key)
    for k in range(out.shape[0]):
        wind_step(wp, ws, key, np.uint64(k), k * dt, dt, altitude[k], out[k])


def wind_series(spec, seed: int, dt: float, n_steps: int, altitude=10.0) -> np.ndarray:
    """Wind of one episode, ``(n_steps, 3)`` world-frame m/s; row k is at ``t = k dt``.

    ``spec``: anything ``make_wind`` accepts. ``seed`` (int >= 0) gives both the
    per-episode parameters (``np.random.default_rng(seed)``) and the turbulence key
    (``splitmix64(seed)``). ``altitude``: m, scalar or ``(n_steps,)``.
    """
    spec = make_wind(spec)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    n_steps = int(n_steps)
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    wp = spec.sample_params(np.random.default_rng(seed))
    key = np.uint64(splitmix64(np.uint64(seed)))
    alt = np.broadcast_to(np.asarray(altitude, dtype=np.float64), (n_steps,)).copy()
    out = np.empty((n_steps, 3), dtype=np.float64)
    _series_kernel(wp, key, float(dt), alt, out)
    return out

"""The array layouts of quad_gym.envs.layout: complete, non-overlapping, and the ones the
env's docstring documents (the docstring is the one table users read)."""

import re

import numpy as np

from quad_gym.envs import layout as L
from quad_gym.envs.quad_env import QuadAGDIEnv


def _fields(prefix, size_name):
    """Every field of one layout as {name: set of indices}."""
    out = {}
    for name, value in vars(L).items():
        if not name.startswith(prefix) or name.endswith("_AT") or name == size_name:
            continue
        if isinstance(value, slice):
            out[name] = set(range(value.start, value.stop))
        elif isinstance(value, int) and not name.endswith("_SIZE"):
            out[name] = {value}
    return out


def _covered_once(prefix, size, exclude=()):
    fields = {k: v for k, v in _fields(prefix, size).items() if k not in exclude}
    seen = []
    for idx in fields.values():
        seen.extend(idx)
    return sorted(seen)


def test_each_layout_covers_its_array_exactly_once():
    assert _covered_once("STATE_", "STATE_SIZE") == list(range(L.STATE_SIZE))
    assert _covered_once("REF_", "REF_SIZE") == list(range(L.REF_SIZE))
    # The residual command follows the 30 common entries; OBS_YAW_ERR is the pair's slice.
    obs = _covered_once("OBS_", "OBS_SIZE", exclude=("OBS_YAW_ERR", "OBS_LIMIT") + tuple(
        n for n in vars(L) if n.endswith("_SCALE")))
    assert obs == list(range(L.RESIDUAL_OBS_SIZE))
    # INFO_MEASURED (what the sensors measured) has its own entries, after the true values.
    info = _covered_once("INFO_", "INFO_SIZE")
    assert info == list(range(L.INFO_SIZE))
    assert L.INFO_MEASURED.stop - L.INFO_MEASURED.start == 12
    assert _covered_once("WIND_", "WIND_PARAM_SIZE", exclude=[n for n in vars(L) if n.startswith("WIND_STATE")]) \
        == list(range(L.WIND_PARAM_SIZE))
    assert _covered_once("CFG_", "CFG_SIZE") == list(range(L.CFG_SIZE))
    assert L.INFO_REF.stop - L.INFO_REF.start == L.REF_SIZE


def test_observation_layout_is_the_documented_table():
    """Each row ``| a-b | quantity | scale |`` of the env docstring matches layout.py."""
    rows = re.findall(r"^\s*\|\s*(\d+)-(\d+)\s*\|([^|]*)\|", QuadAGDIEnv.__doc__, flags=re.M)
    documented = [(" ".join(text.split()), slice(int(a), int(b) + 1)) for a, b, text in rows]
    expected = [
        ("position error", L.OBS_POS_ERR), ("velocity error", L.OBS_VEL_ERR), ("rotation matrix", L.OBS_ROTATION),
        ("body rates", L.OBS_RATES), ("reference velocity", L.OBS_REF_VEL),
        ("reference acceleration", L.OBS_REF_ACC), ("yaw error", L.OBS_YAW_ERR),
        ("previous action", L.OBS_PREV_ACTION), ("reference controller's command", L.OBS_REFERENCE_COMMAND),
    ]
    assert len(documented) == len(expected)
    for (text, got), (words, want) in zip(documented, expected):
        assert words in text and got == want, (text, got, want)
    assert L.OBS_SIZE == 30 and L.RESIDUAL_OBS_SIZE == 34  # the documented Box shapes


def test_layout_constants_are_plain_ints_for_numba():
    for name, value in vars(L).items():
        if name.isupper() and not isinstance(value, (slice, tuple, float)):
            assert type(value) is int, name
    assert isinstance(L.OBS_LIMIT, float) and np.isfinite(L.OBS_LIMIT)

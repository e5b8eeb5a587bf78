"""Fences around the speed tricks (numba internals and reference counts): each fails
loudly, not with silently wrong numbers, if the trick breaks."""

import copy
import hashlib
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from numba import njit

import quad_gym
from quad_gym import _numba_cache
from quad_gym.envs import _borrow, kernel

ROOT = Path(__file__).resolve().parents[1]


def _fingerprint() -> str:
    """sha256 of every obs, reward, termination and info of a run with autoresets."""
    h = hashlib.sha256()
    env = gym.make_vec("QuadAGDI-v0", num_envs=37, vectorization_mode="vector_entry_point",
                       autoreset_mode="SameStep", wind="moderate_turbulence", randomize="uniform30", max_tilt_deg=30)
    obs, infos = env.reset(seed=7)
    rng = np.random.default_rng(0)
    h.update(obs.tobytes())
    for _ in range(120):
        obs, rew, term, trunc, infos = env.step(rng.uniform(-0.2, 1.0, (37, 4)))
        for a in (obs, rew, term, trunc, infos["measured"], infos["reference_vector"], infos["wind"]):
            h.update(np.ascontiguousarray(a).tobytes())
    single = gym.make("QuadAGDI-v0", task="waypoints")
    obs, _ = single.reset(seed=3)
    for _ in range(50):
        obs, rew, *_ = single.step(rng.uniform(-1, 1, 4).astype(np.float32))
        h.update(obs.tobytes())
        h.update(np.float64(rew).tobytes())
    return h.hexdigest()


@pytest.mark.slow
def test_borrowed_and_plain_builds_agree_bit_for_bit():
    """QUAD_GYM_NO_BORROW=1 compiles the kernels with reference-counted views; the borrowed
    build (the default) must give the same bits. A numba that changes the array struct
    breaks the intrinsic's compilation or this comparison."""
    assert _borrow.ENABLED
    script = (f"import sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); sys.path.insert(0, {str(ROOT)!r})\n"
              "from quad_gym.envs import _borrow\n"
              "from test_speed_fences import _fingerprint\n"
              "print(_borrow.ENABLED, _fingerprint())\n")
    env = dict(os.environ, QUAD_GYM_NO_BORROW="1")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    enabled, digest = out.stdout.split()
    assert enabled == "False"
    assert digest == _fingerprint()


def test_borrow_gives_the_same_array_views():
    @njit
    def rows_through_borrow(a):
        b = _borrow.borrow(a)
        total = 0.0
        for n in range(b.shape[0]):
            row = b[n]
            row[1] += 1.0
            total += row[0] * row[2]
        return total, b.shape[0], b.shape[1], b.strides[0]

    a = np.arange(12.0).reshape(4, 3)
    expected = sum(a[n, 0] * a[n, 2] for n in range(4))
    total, rows, cols, stride = rows_through_borrow(a)
    assert (total, rows, cols, stride) == (expected, 4, 3, a.strides[0])
    assert np.array_equal(a[:, 1], np.arange(1.0, 12.0, 3) + 1.0)


def test_numba_version_is_in_the_tested_range():
    import numba

    spec = re.search(r'"numba([^"]*)"', (ROOT / "pyproject.toml").read_text()).group(1)
    bounds = dict((op, tuple(int(x) for x in v.split("."))) for op, v in re.findall(r"(>=|<)\s*([\d.]+)", spec))
    assert ">=" in bounds and "<" in bounds, f"numba must have a lower and an upper bound in pyproject.toml: {spec}"
    have = tuple(int(x) for x in numba.__version__.split(".")[:2])
    assert bounds[">="][:2] <= have < bounds["<"][:2], (numba.__version__, spec)


# --- _CopyPool: a buffer a caller still holds is never reused -----------------------------


@pytest.mark.parametrize("mode", ["SameStep", "NextStep"])
def test_held_observations_and_infos_are_never_overwritten(mode):
    env = gym.make_vec("QuadAGDI-v0", num_envs=24, vectorization_mode="vector_entry_point", autoreset_mode=mode,
                       max_tilt_deg=10, randomize="uniform30", episode_length=0.05)
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    held = []  # (returned objects, deep copies taken when they were returned)
    resets = 0
    for k in range(14):
        obs, rew, term, trunc, infos = env.step(rng.uniform(-1, 1, (24, 4)))
        resets += int((term | trunc).sum())
        if k in (1, 3):
            held.append(((obs, infos), copy.deepcopy((obs, infos))))
    assert resets >= 10  # the 10+ later steps included autoresets
    for (obs, infos), (obs0, infos0) in held:
        assert np.array_equal(obs, obs0)
        assert infos.keys() == infos0.keys()
        for key in infos0:
            if isinstance(infos0[key], dict):
                for sub in infos0[key]:
                    assert np.array_equal(infos[key][sub], infos0[key][sub]), (key, sub)
            elif infos0[key].dtype != object:
                assert np.array_equal(infos[key], infos0[key]), key
    # A dropped result is recycled (the pool works at all): same buffer, new contents.
    obs, *_ = env.step(np.zeros((24, 4)))
    first = id(obs)
    del obs
    obs, *_ = env.step(np.zeros((24, 4)))
    assert id(obs) == first


# --- the numba cache fence ----------------------------------------------------------------


def _fenced_locators(module) -> list:
    """The cache locators of ``module``'s own cached kernels, each checked to be the package's fence."""
    kernels = [v for v in vars(module).values() if hasattr(v, "_cache") and hasattr(v._cache, "_impl")
               and v.py_func.__module__ == module.__name__]
    assert kernels, module
    for k in kernels:
        assert isinstance(k._cache._impl.locator, _numba_cache.PackageCacheLocator), (module, k)
    return [k._cache._impl.locator for k in kernels]


def test_every_cached_kernel_of_the_package_is_fenced():
    qg = Path(quad_gym.__file__).resolve().parent
    for case in kernel.STEP_KERNELS:  # the step kernel of each case (latency, sensing, optional physics)
        impl = kernel.STEP_KERNELS[case]._cache._impl
        assert isinstance(impl.locator, _numba_cache.PackageCacheLocator)
        sources = {Path(p).relative_to(qg).as_posix() for p in impl.locator.sources()}
        # what the step kernel inlines or calls, or whose constants it folds
        for module in ("envs/kernel.py", "envs/layout.py", "envs/_borrow.py", "dynamics.py", "mixer.py", "wind.py",
                       "rng.py", "vehicle.py", "sensors.py", "tasks/__init__.py", "tasks/_common.py", "tasks/helix.py",
                       "tasks/hover.py", "tasks/random.py", "tasks/waypoints.py"):
            assert module in sources, module
        # ... and nothing it does not: an edit there leaves the step kernel cached
        for module in ("metric_kernels.py", "metrics.py", "envs/quad_env.py", "envs/batch.py", "__init__.py"):
            assert module not in sources, module
        stamp = impl.locator.get_source_stamp()
        assert stamp[1] == _numba_cache.sources_digest(impl.locator.sources(), (str(qg),))
        assert stamp[1].endswith("-borrow=True")  # the borrow switch keys every kernel built on _borrow.py
    # every cached kernel of the package has this locator, each keyed on its own sources
    from quad_gym import blocks, dynamics, metric_kernels
    from quad_gym.envs import action_map

    for module in (action_map, blocks, dynamics, metric_kernels):  # (the step kernels: above)
        for locator in _fenced_locators(module):
            assert Path(module.__file__).resolve() in {Path(p) for p in locator.sources()}
    advance = {Path(p).relative_to(qg).as_posix() for p in blocks.advance_block._cache._impl.locator.sources()}
    # dynamics.py imports aero.py; vehicle.py imports presets.py, params.py, vehicle_data.py and battery.py (its checks)
    assert advance == {"blocks.py", "dynamics.py", "aero.py", "_jit.py", "envs/layout.py", "vehicle.py", "presets.py", "params.py",
                       "vehicle_data.py", "battery.py"}


def test_controller_kernels_are_fenced_on_baselines_and_quad_gym_sources():
    """The controllers' cached kernels inline quad_gym's mixer and fold its vehicle
    constants: their stamp covers the modules of both packages they import, so an edit in
    any of them recompiles them."""
    from quad_gym.baselines import agdi, pid, se3

    qg = str(Path(quad_gym.__file__).resolve().parent)
    bl = str(Path(agdi.__file__).resolve().parent)
    for module in (agdi, pid, se3):
        for locator in _fenced_locators(module):
            assert locator.stamp_dirs == (bl, qg)
            sources = set(locator.sources())
            for path in (module.__file__, Path(bl) / "mixer.py", Path(qg) / "mixer.py", Path(qg) / "vehicle.py"):
                assert str(Path(path).resolve()) in sources, (module, path)
            assert locator.get_source_stamp()[1] == _numba_cache.sources_digest(locator.sources(), (bl, qg))


_FENCE_SCRIPT = """
import sys
sys.path.insert(0, {pkg_parent!r})
sys.path.insert(0, {root!r})
if sys.argv[1] == "fenced":
    from quad_gym import _numba_cache
    _numba_cache.install({pkg!r})
from fencepkg.caller import cached_value
print(cached_value(), len(cached_value.stats.cache_hits))
"""


def _fence_package(tmp_path):
    """``fencepkg``: ``caller.cached_value`` (cached) inlines ``inlined.value``; ``unrelated``
    is a numba module the caller does not import."""
    pkg = tmp_path / "fencepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "inlined.py").write_text("from numba import njit\n\n@njit(inline='always')\ndef value():\n    return 1\n")
    (pkg / "unrelated.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef other():\n    return 1\n")
    (pkg / "caller.py").write_text(textwrap.dedent("""
        from numba import njit
        from .inlined import value

        @njit(cache=True)
        def cached_value():
            return value()
    """))
    return pkg


def _run_fence_script(tmp_path, pkg, arg, stderr=None):
    """(the value, whether it came from the cache) in a fresh process; its stderr lines
    are appended to ``stderr``."""
    script = _FENCE_SCRIPT.format(pkg_parent=str(tmp_path), root=str(ROOT), pkg=str(pkg))
    out = subprocess.run([sys.executable, "-c", script, arg], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    if stderr is not None:
        stderr.extend(out.stderr.splitlines())
    value, hits = out.stdout.split()[-2:]
    return int(value), int(hits) > 0


@pytest.mark.slow
def test_a_process_that_compiles_says_so_once_and_a_cached_one_says_nothing(tmp_path):
    """Compiling takes a while (a minute for the first env step on 2 cores): the first
    compilation of a fenced package's kernel prints one line first (stderr), the only one
    however many kernels follow; a process that loads them from the cache prints none."""
    pkg = _fence_package(tmp_path)
    cold, warm = [], []
    assert _run_fence_script(tmp_path, pkg, "fenced", cold) == (1, False)
    assert _run_fence_script(tmp_path, pkg, "fenced", warm) == (1, True)
    notices = [line for line in cold if line.startswith("quad_gym: compiling numba kernels")]
    assert len(notices) == 1 and "(cached_value, ...)" in notices[0] and "once" in notices[0], cold
    assert not [line for line in warm if "compiling" in line], warm


@pytest.mark.slow
@pytest.mark.parametrize("fenced", [True, False])
def test_editing_an_inlined_module_recompiles_the_cached_caller(tmp_path, fenced):
    """A cached function inlines a function of another module, which is then edited: with
    the fence the next process runs the new code; without it (numba alone) the stale
    compiled code, which is what the fence is for."""
    pkg = _fence_package(tmp_path)
    arg = "fenced" if fenced else "plain"
    assert _run_fence_script(tmp_path, pkg, arg) == (1, False)
    assert _run_fence_script(tmp_path, pkg, arg) == (1, True)  # cached
    (pkg / "inlined.py").write_text("from numba import njit\n\n@njit(inline='always')\ndef value():\n    return 2\n")
    assert _run_fence_script(tmp_path, pkg, arg) == ((2, False) if fenced else (1, True))


@pytest.mark.slow
def test_editing_a_module_the_kernel_does_not_import_keeps_it_cached(tmp_path):
    """The key is per kernel: an edit to a numba module that the cached caller does not
    import (directly or through its imports) leaves its compiled code in use; an edit to
    one it imports still recompiles it."""
    pkg = _fence_package(tmp_path)
    assert _run_fence_script(tmp_path, pkg, "fenced") == (1, False)
    (pkg / "unrelated.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef other():\n    return 3\n")
    assert _run_fence_script(tmp_path, pkg, "fenced") == (1, True)
    (pkg / "inlined.py").write_text("from numba import njit\n\n@njit(inline='always')\ndef value():\n    return 4\n")
    assert _run_fence_script(tmp_path, pkg, "fenced") == (4, False)

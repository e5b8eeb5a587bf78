"""quad-gym export: the files (deterministic, self-contained C99, ONNX), the named errors, the
output folder's manifest, and one C step against the Python law (closed-loop flights:
tests/test_export_sim.py)."""

import hashlib
import importlib.util
import re
import subprocess

import numpy as np
import pytest

from quad_gym.baselines.base import Controller
from quad_gym.baselines.rollout import make_controller
from quad_gym.train.export import ExportError, NotExportableError, UnknownFormatError, export
from quad_gym.train.export.build import (C_FLAGS, CompileError, ExportedController, ExportedLibrary, compile_library,
                                         compiler, exported_factory)
from quad_gym.train.export.cli import main as export_main
from quad_gym.train.export.outdir import MANIFEST, OutputFolderError
from quad_gym.vehicle import CRAZYFLIE2, X4_FLYER

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler (cc or $CC) on this host")
HOVER_RUN = ("ppo_hover_fast", "seed0")


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow  # eight exports, ONNX included (~4 s)
def test_export_is_byte_identical_for_the_same_entrant(tmp_path):
    for i in (1, 2):
        export("pid", "c", tmp_path / f"pid{i}")
        export(HOVER_RUN[0], "c", tmp_path / f"hover{i}", run=HOVER_RUN[1])
        export("ppo_residual_agdi", "c", tmp_path / f"residual{i}", run="seed0")
    for name in ("pid", "hover", "residual"):
        assert _files(tmp_path / f"{name}1") == _files(tmp_path / f"{name}2")
    if importlib.util.find_spec("onnx") is not None:
        for i in (1, 2):
            export(HOVER_RUN[0], "onnx", tmp_path / f"onnx{i}", run=HOVER_RUN[1])
        assert _files(tmp_path / "onnx1") == _files(tmp_path / "onnx2")
    export("pid", "c", tmp_path / "pid_200", control_rate=200.0)
    assert _files(tmp_path / "pid1")["qg_pid.c"] != _files(tmp_path / "pid_200")["qg_pid.c"]


def test_manifest_lists_every_file_with_its_hash_and_the_header_names_the_entrant(tmp_path):
    m = export("se3", "c", tmp_path / "se3", vehicle="crazyflie2")
    files = _files(tmp_path / "se3")
    assert set(files) == set(m["files"]) | {MANIFEST}
    for name, digest in m["files"].items():
        assert hashlib.sha256(files[name]).hexdigest() == digest
    run = m["runs"][0]
    assert f'#define QG_SE3_ENTRANT_HASH "{run["hash"]}"' in files["qg_se3.h"].decode()
    assert run["vehicle"] == CRAZYFLIE2.to_array().tolist()
    other = export("se3", "c", tmp_path / "se3_x4")["runs"][0]["hash"]
    assert other != run["hash"]  # the vehicle is part of the entrant


def test_c_source_is_self_contained_float32_c99(tmp_path):
    export("pid", "c", tmp_path / "pid")
    export(HOVER_RUN[0], "c", tmp_path / "hover", run=HOVER_RUN[1])
    for src in [tmp_path / "pid" / "qg_pid.c", tmp_path / "hover" / "seed0" / "qg_ppo_hover_fast_seed0.c"]:
        text = src.read_text()
        assert re.findall(r"#include\s+\S+", text) == ["#include <math.h>", f'#include "{src.stem}.h"']
        assert not re.search(r"\b(malloc|calloc|realloc|free|printf|double)\b", text)
        assert "#include" not in (src.with_suffix(".h")).read_text()


@needs_cc
def test_c_compiles_pedantic_without_double_promotion(tmp_path):
    export("se3", "c", tmp_path / "se3")
    export(HOVER_RUN[0], "c", tmp_path / "hover", run=HOVER_RUN[1])
    export("ppo_residual_agdi", "c", tmp_path / "residual", run="seed0")  # the policy composed with AGDI's C
    for folder, prefix in ((tmp_path / "se3", "qg_se3"), (tmp_path / "hover" / "seed0", "qg_ppo_hover_fast_seed0"),
                           (tmp_path / "residual" / "seed0", "qg_ppo_residual_agdi_seed0")):
        res = subprocess.run([compiler(), *C_FLAGS, "-pedantic", "-Wdouble-promotion", "-Wshadow", "-Os", "-c",
                              str(folder / f"{prefix}.c"), "-o", str(tmp_path / f"{prefix}.o")],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr


def test_unknown_format_is_named_and_nothing_is_written(tmp_path):
    with pytest.raises(UnknownFormatError, match=r"--format 'xml' is not one of c, onnx"):
        export("pid", "xml", tmp_path / "out")
    assert not (tmp_path / "out").exists()


class _Custom(Controller):
    name = "custom"


def test_a_controller_without_export_hook_is_named():
    with pytest.raises(NotExportableError, match=r"entrant 'custom' cannot be exported: controller .*_Custom has no "
                                                 r"export hook"):
        export(_Custom, "c", "/nonexistent/never-written")


def test_bad_entrants_are_named_and_nothing_is_written(tmp_path):
    with pytest.raises(NotExportableError, match="--format onnx is for learned policies"):
        export("pid", "onnx", tmp_path / "a")
    with pytest.raises(ExportError, match=r"--vehicle 'x5' is not one of"):
        export("pid", "c", tmp_path / "b", vehicle="x5")
    with pytest.raises(ExportError, match=r"unknown entrant 'nope'"):
        export("nope", "c", tmp_path / "c")
    with pytest.raises(ExportError, match=r"--run 'seedX' is not a run of set 'ppo_hover_fast'"):
        export("ppo_hover_fast", "c", tmp_path / "d", run="seedX")
    assert not any(tmp_path.iterdir())


def test_existing_out_is_refused_and_overwrite_deletes_only_the_exports_files(tmp_path):
    out = tmp_path / "out"
    export(HOVER_RUN[0], "onnx", out)  # every run of the set, one sub-folder each
    assert len(export_runs := sorted(p.name for p in out.iterdir() if p.is_dir())) == 5, export_runs
    (out / "notes.txt").write_text("mine")
    (out / "seed0" / "mine.c").write_text("mine")
    with pytest.raises(OutputFolderError, match=r"--out .* exists; give --overwrite"):
        export("pid", "c", out)
    export("pid", "c", out, overwrite=True)
    left = set(_files(out))
    assert left == {"notes.txt", "seed0/mine.c", "qg_pid.c", "qg_pid.h", MANIFEST}
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "a.txt").write_text("x")
    with pytest.raises(OutputFolderError, match="holds no previous export"):
        export("pid", "c", foreign, overwrite=True)


@needs_cc
def test_compiler_error_gives_its_first_line(tmp_path):
    export("pid", "c", tmp_path / "pid")
    src = tmp_path / "pid" / "qg_pid.c"
    src.write_text(src.read_text().replace("return sat;", "return sat +;", 1))
    with pytest.raises(CompileError) as e:
        compile_library(tmp_path / "pid", "qg_pid", tmp_path / "build")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("cc failed on qg_pid.c: ") and "qg_pid.c:" in msg and "error" in msg


def _random_inputs(rng, n, steps):
    """A smooth sequence of measured states around a moving reference (rad, m, m/s)."""
    t = np.arange(steps)[:, None] * 0.01
    ref = np.zeros((steps, n, 12))
    ref[..., 0] = np.sin(t) * 2.0
    ref[..., 2] = 5.0 + 0.5 * t
    ref[..., 3] = np.cos(t) * 2.0
    ref[..., 6] = -np.sin(t) * 2.0
    ref[..., 9] = 0.3
    meas = ref.copy()
    spread = np.array([0.3, 0.3, 0.2, 0.5, 0.5, 0.3, 0.1, 0.1, 0.3, 0.5, 0.5, 0.2])
    meas[..., :12] += rng.normal(size=(1, n, 12)) * spread
    meas[..., 9:] = ref[..., 9:]
    meas[..., 6:9] = meas[..., 6:9] + 0.05 * np.sin(3 * t)[..., None]
    meas[..., 9:12] = rng.normal(size=(1, n, 3)) * 0.3
    return meas, ref


#: Largest relative rotor-command difference of one C step against the Python law fed the same
#: float32 inputs (measured here: pid 9e-6, gdi 1.4e-5, agdi_paper 1.4e-5, se3 1.5e-4, agdi 1.8e-4).
#: SE(3)'s feed-forward differentiates R_d twice numerically (W_d, W_d'), which multiplies the
#: float32 rounding of R_d (6e-8) by 1/dt^2; AGDI's sliding term multiplies s by 1/Phi = 23 inside
#: its boundary layer: their bounds are looser (docs/deploy.md).
STEP_RTOL = {"pid": 1e-4, "gdi": 1e-4, "agdi_paper": 1e-4, "se3": 5e-4, "agdi": 5e-4, "agdi_nominal": 5e-4}


def _c_and_python(tmp_path, name, n):
    export(name, "c", tmp_path / name)
    py = make_controller(name, X4_FLYER, 0.01, n)
    c = exported_factory(tmp_path / name, build_dir=tmp_path / "build")(vehicle=X4_FLYER, dt=0.01, num_envs=n)
    return c, py


def _worst_step_difference(c, py, meas, ref) -> float:
    """The largest relative rotor-command difference of the C steps against the Python law fed
    the same float32-rounded inputs, step by step (the attitude commands agree too)."""
    worst = 0.0
    for k in range(len(meas)):
        m32, r32 = meas[k].astype(np.float32).astype(np.float64), ref[k].astype(np.float32).astype(np.float64)
        w_py = py.compute(m32, r32).copy()
        w_c = c.compute(meas[k], ref[k])
        worst = max(worst, float(np.max(np.abs(w_c - w_py) / np.maximum(w_py, 1.0))))
        np.testing.assert_allclose(c.attitude_command, py.attitude_command, rtol=0, atol=1e-4)
    return worst


@needs_cc
@pytest.mark.parametrize("name", sorted(STEP_RTOL))
def test_c_step_equals_the_python_law(tmp_path, name):
    n, steps = 16, 200
    c, py = _c_and_python(tmp_path, name, n)
    meas, ref = _random_inputs(np.random.default_rng(0), n, steps)
    assert _worst_step_difference(c, py, meas, ref) < STEP_RTOL[name]
    c.reset(np.arange(n) < 8)  # a reset clears the integrators of those envs only
    py.reset(np.arange(n) < 8)
    m32, r32 = meas[0].astype(np.float32).astype(np.float64), ref[0].astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(c.compute(meas[0], ref[0]), py.compute(m32, r32), rtol=1e-4)


@needs_cc
def test_c_step_equals_the_python_law_through_the_model_error_terms(tmp_path):
    """agdi's model-error deviations in C: the mass estimate (altitude errors, frozen after a limited
    step), the thrust taper (tilts beyond 60 deg) and the yaw deferral (tilt errors beyond 15 deg,
    with large yaw errors) give the Python law's commands."""
    n, steps = 16, 120
    c, py = _c_and_python(tmp_path, "agdi", n)
    meas, ref = _random_inputs(np.random.default_rng(1), n, steps)
    tilt = np.radians(np.linspace(5.0, 150.0, n))  # env i tilted by tilt[i], rolling and pitching
    meas[..., 6] = tilt * np.cos(np.linspace(0.0, 2.0, steps))[:, None]
    meas[..., 7] = 0.3 * tilt * np.sin(np.linspace(0.0, 2.0, steps))[:, None]
    meas[..., 8] = np.linspace(-3.0, 3.0, n)  # yaw errors up to 172 deg
    meas[..., 2] = ref[..., 2] + np.linspace(-1.0, 1.0, n)  # altitude errors drive the mass estimate
    assert _worst_step_difference(c, py, meas, ref) < STEP_RTOL["agdi"]
    assert np.all(py.mass_ratio != 1.0)  # the estimate moved in every env


@needs_cc
def test_exported_controller_refuses_another_vehicle_or_rate(tmp_path):
    export("pid", "c", tmp_path / "pid")
    with pytest.raises(ValueError, match="exported for another vehicle"):
        ExportedController(tmp_path / "pid", vehicle=CRAZYFLIE2, dt=0.01, build_dir=tmp_path / "b")
    with pytest.raises(ValueError, match=r"runs at dt=0.01 s, the env at 0.002 s \(export it again with --rate 500\)"):
        ExportedController(tmp_path / "pid", vehicle=X4_FLYER, dt=0.002, build_dir=tmp_path / "b")
    export("ppo_hover_fast", "c", tmp_path / "set")
    with pytest.raises(ValueError, match="holds 5 runs: name one"):
        ExportedController(tmp_path / "set", build_dir=tmp_path / "b")


@needs_cc
def test_state_struct_is_what_the_header_declares(tmp_path):
    export("pid", "c", tmp_path / "pid")
    lib = ExportedLibrary(compile_library(tmp_path / "pid", "qg_pid", tmp_path / "b"))
    assert lib.state_size == 4 * (3 + 3 + 3 + 3 + 2 + 2 + 3 + 3)  # 22 floats and 3 ints


def test_cli_exit_codes_and_one_line_errors(tmp_path, capsys):
    assert export_main(["pid", "--format", "c", "--out", str(tmp_path / "pid")]) == 0
    assert "qg_pid.c, qg_pid.h" in capsys.readouterr().out
    for argv, what in ((["pid", "--format", "c", "--out", str(tmp_path / "pid")], "OutputFolderError"),
                       (["pid", "--format", "so", "--out", str(tmp_path / "x")], "UnknownFormatError"),
                       ([f"{__name__}:_Custom", "--format", "c", "--out", str(tmp_path / "x")], "NotExportableError")):
        assert export_main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"quad-gym export: error: {what}: ")


def test_onnx_actor_equals_the_exact_actor(tmp_path):
    ort = pytest.importorskip("onnxruntime", reason="the 'export' extra (onnxruntime) is not installed")
    from quad_gym.train.inference.actor import ExactActor
    from quad_gym.train.inference.policy import load_policy

    for name, run in (HOVER_RUN, ("ppo_residual_agdi", "seed0"), ("ppo_tracker", None)):
        m = export(name, "onnx", tmp_path / name, run=run)
        r = m["runs"][0]
        spec = load_policy(_run_dir(name, r["run"])).actor_spec()
        sess = ort.InferenceSession(str(tmp_path / name / r["folder"] / f"{r['prefix']}.onnx"))
        rng = np.random.default_rng(1)
        obs = (rng.normal(size=(256, spec["obs_size"])) * 3 * spec["obs_scale"] + spec["obs_mean"]).astype(np.float32)
        got = sess.run(["action"], {"observation": obs})[0]
        want = ExactActor(spec)(obs)
        assert got.shape == (256, 4) and np.abs(got).max() <= 1.0
        assert np.max(np.abs(got - want)) < 1e-5


def _run_dir(name, run):
    from quad_gym.train.export.exporter import SHIPPED_DIR

    return SHIPPED_DIR / name / run if run else SHIPPED_DIR / name

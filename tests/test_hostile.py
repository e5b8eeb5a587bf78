"""Hostile inputs (issue 27): files name data, never code; writes never follow a link; reads are
bounded and regular-only; loaders check what they load; sweep, seeds, with_aero, --output.

Every refusal is one line naming the file (or parameter) and key, raised before work starts,
with nothing written and no planted target touched."""

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quad_gym import plugins, safe_io
from quad_gym.safe_io import FileTooLargeError, UnsafePathError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "train" / "policies"
RUN = SHIPPED / "ppo_hover_fast" / "seed0"  # a normalised PPO run of a shipped set
RESIDUAL_SET = SHIPPED / "ppo_residual_agdi"


def one_line(e) -> str:
    text = str(e.value if hasattr(e, "value") else e)
    assert "\n" not in text, text
    return text


@pytest.fixture
def no_hang():
    """A FIFO read that blocked would hang the suite: fail after 60 s instead."""
    def fire(*_):
        raise TimeoutError("hostile-input test blocked")

    previous = signal.signal(signal.SIGALRM, fire)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.fixture
def run_copy(tmp_path):
    dst = tmp_path / "pol"
    shutil.copytree(RUN, dst)
    return dst


def _edit(path: Path, **changes):
    d = json.loads(path.read_text())
    d.update(changes)
    path.write_text(json.dumps(d))


def _payload(folder: Path, marker: Path) -> None:
    (folder / "payload.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\nctrl = object\n")


# ---------------------------------------------------------------------------------------
# 1. Files name data, never code
# ---------------------------------------------------------------------------------------
def test_policy_folder_naming_its_own_code_is_refused_and_the_code_never_runs(run_copy, tmp_path, monkeypatch):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    marker = tmp_path / "ran"
    _payload(run_copy, marker)
    _edit(run_copy / "config.json", reference_controller="payload:ctrl", residual=True, action_mode="rotors")
    monkeypatch.chdir(run_copy)  # the payload importable from the working directory
    monkeypatch.syspath_prepend(str(run_copy))
    with pytest.raises(ValueError) as e:
        load_policy(run_copy)
    msg = one_line(e)
    assert str(run_copy / "config.json") in msg and "reference_controller" in msg and "'payload:ctrl'" in msg
    assert "--allow-import payload" in msg
    assert not marker.exists() and "payload" not in sys.modules


def test_bench_refuses_the_malicious_policy_before_flying_anything(run_copy, tmp_path):
    pytest.importorskip("safetensors")
    from quad_gym.bench.run import BrokenEntrantError, run_bench

    marker = tmp_path / "ran"
    _payload(run_copy, marker)
    _edit(run_copy / "config.json", reference_controller="payload:ctrl")
    out = tmp_path / "out"
    with pytest.raises(BrokenEntrantError) as e:
        run_bench(out, scenarios=["hover_gusts"], controllers=["agdi"], policies=[(run_copy, "p")], shipped=False,
                  episodes=1, progress=False, report=False, log=lambda *a: None)
    assert "reference_controller 'payload:ctrl'" in one_line(e) and not marker.exists()
    assert not (out / "results.jsonl").exists()


def test_allow_import_is_the_one_way_a_file_may_name_code(run_copy):
    from quad_gym.train.config import load_config

    _edit(run_copy / "config.json", reference_controller="payload:ctrl")
    assert load_config(run_copy / "config.json", allow_imports=("payload",)).reference_controller == "payload:ctrl"
    with pytest.raises(ValueError, match="not a registered controller"):
        load_config(run_copy / "config.json", allow_imports=("pay",))  # a prefix of the name is not the module
    _edit(run_copy / "config.json", reference_controller="payload.sub:ctrl")
    assert load_config(run_copy / "config.json", allow_imports=("payload",)).reference_controller == "payload.sub:ctrl"


@pytest.mark.parametrize("legacy, name", [("baselines.agdi:AGDI", "agdi"), ("quad_gym.baselines.agdi:AGDI", "agdi"),
                                          ("baselines.pid:PID", "pid"), ("agdi", "agdi"), (" baselines.se3:SE3", "se3")])
def test_legacy_import_paths_of_registered_controllers_map_to_their_names(run_copy, legacy, name):
    from quad_gym.train.config import load_config

    assert plugins.registered_name(plugins.CONTROLLERS, legacy) == name
    _edit(run_copy / "config.json", reference_controller=legacy)
    assert load_config(run_copy / "config.json").reference_controller == name


@pytest.mark.parametrize("value", ["nope", "os:system", "quad_gym.baselines.agdi:Nope", 5, None, ["agdi"]])
def test_unregistered_names_from_files_are_one_line_errors(tmp_path, value):
    from quad_gym.train.config import TrainConfig, load_config

    f = tmp_path / "config.json"
    f.write_text(json.dumps(dict(TrainConfig(task="hover").to_dict(), reference_controller=value)))
    with pytest.raises(ValueError) as e:
        load_config(f)
    assert str(f) in one_line(e) and "reference_controller" in str(e.value)


def test_the_default_reference_controller_is_a_registered_name_and_code_paths_stay_open_from_python():
    import gymnasium as gym

    from quad_gym.train.config import TrainConfig

    assert TrainConfig().reference_controller == "agdi"
    # the Python API may still name any importable class (here a registered one by its old path)
    kw = dict(action_mode="residual", task="hover", wind="none", randomize="none")
    a = gym.make("QuadAGDI-v0", reference_controller="baselines.agdi:AGDI", **kw)
    b = gym.make("QuadAGDI-v0", reference_controller="agdi", **kw)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    for _ in range(20):
        oa, *_ = a.step(np.zeros(4, dtype=np.float32))
        ob, *_ = b.step(np.zeros(4, dtype=np.float32))
    assert np.array_equal(oa, ob)


@pytest.mark.slow  # the train CLI imports torch and stable-baselines3
def test_train_cli_needs_allow_import_for_an_import_path(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.cli import build_parser, config_from_args, main

    argv = ["--task", "hover", "--residual", "--set", "reference_controller=payload:ctrl", "--output", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "reference_controller 'payload:ctrl'" in err and err.count("\n") == 1 and not any(tmp_path.iterdir())
    cfg = config_from_args(build_parser().parse_args(argv + ["--allow-import", "payload"]))
    assert cfg.reference_controller == "payload:ctrl"
    legacy = config_from_args(build_parser().parse_args(
        ["--task", "hover", "--residual", "--set", "reference_controller=baselines.agdi:AGDI"]))
    assert legacy.reference_controller == "agdi"


def test_bench_cli_rejects_an_allow_import_that_is_not_a_module_name(capsys):
    from quad_gym.bench.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--allow-import", "../x", "--no-shipped", "--controllers", "agdi"])
    assert e.value.code == 2 and "--allow-import '../x'" in capsys.readouterr().err


def test_every_shipped_entrant_loads_with_no_flag_and_its_reference_is_the_registered_name():
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.inference.sets import is_set, load_set

    n = 0
    for d in sorted(SHIPPED.iterdir()):
        for run in ([p for p, _ in load_set(d)] if is_set(d) else [d]):
            pol = load_policy(run)
            # the residual set names the law it was trained on; the others keep the default
            assert pol.config.reference_controller == ("agdi_nominal" if d.name == "ppo_residual_agdi" else "agdi")
            n += 1
    assert n == 16


# ---------------------------------------------------------------------------------------
# 2. Safe writes
# ---------------------------------------------------------------------------------------
@pytest.fixture
def victim(tmp_path):
    v = tmp_path / "victim.txt"
    v.write_text("keep")
    return v


def _no_temp_files(folder: Path):
    assert not [p.name for p in folder.iterdir() if p.name.endswith((".tmp", ".new")) or ".old" in p.name]


@pytest.mark.parametrize("write", [
    lambda p: safe_io.write_text(p, "x"),
    lambda p: safe_io.write_json(p, {"a": 1}),
    lambda p: safe_io.open_append(p).write("x"),
    lambda p: safe_io.open_lock(p),
])
def test_a_symlink_planted_at_the_destination_is_refused_and_its_target_untouched(tmp_path, victim, write):
    out = tmp_path / "out"
    out.mkdir()
    (out / "f").symlink_to(victim)
    with pytest.raises(UnsafePathError) as e:
        write(out / "f")
    assert "symbolic link" in one_line(e) and str(out / "f") in str(e.value)
    assert victim.read_text() == "keep" and (out / "f").is_symlink()
    _no_temp_files(out)


def test_a_symlinked_folder_is_refused_for_writes(tmp_path, victim):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    with pytest.raises(UnsafePathError, match="folder .*link is a symbolic link"):
        safe_io.write_text(tmp_path / "link" / "x.txt", "x")
    assert not any(real.iterdir())


def test_a_failed_write_leaves_the_old_file_whole_and_no_temp_file(tmp_path):
    f = tmp_path / "table.txt"
    f.write_text("old")
    with pytest.raises(RuntimeError):
        with safe_io.atomic_open(f) as h:
            h.write("new, half")
            raise RuntimeError("disk full")
    assert f.read_text() == "old"
    _no_temp_files(tmp_path)


def test_an_atomic_folder_appears_whole_or_not_at_all_and_recovers_a_cut_swap(tmp_path):
    ck = tmp_path / "checkpoints"
    with safe_io.atomic_folder(ck) as d:
        for name in "abc":
            (d / name).write_text("1")
    with pytest.raises(OSError):
        with safe_io.atomic_folder(ck) as d:
            (d / "a").write_text("2")
            raise OSError(28, "No space left on device")
    assert sorted(p.name for p in ck.iterdir()) == ["a", "b", "c"] and (ck / "a").read_text() == "1"
    _no_temp_files(tmp_path)
    os.rename(ck, tmp_path / ".checkpoints.old")  # a swap cut between its two renames
    safe_io.recover_folder(ck)
    assert (ck / "c").read_text() == "1" and not (tmp_path / ".checkpoints.old").exists()


def test_policy_save_refuses_a_planted_link_and_keeps_its_target(run_copy, tmp_path, victim):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    pol = load_policy(run_copy)
    dest = tmp_path / "dest"
    dest.mkdir()
    (dest / "policy.json").symlink_to(victim)
    with pytest.raises(UnsafePathError):
        pol.save(dest)
    assert victim.read_text() == "keep"


@pytest.mark.parametrize("planted", ["summary.csv", ".bench.lock", "results.jsonl", "report.md", "table.txt",
                                     "aggregate.json", "bars_success.png"])
def test_bench_refuses_an_out_folder_with_a_planted_link_before_any_work(tmp_path, victim, planted):
    from quad_gym.bench.results import BenchOutputError
    from quad_gym.bench.run import run_bench

    out = tmp_path / "o"
    out.mkdir()
    (out / planted).symlink_to(victim)
    t0 = time.perf_counter()
    with pytest.raises(BenchOutputError) as e:
        run_bench(out, scenarios=["hover_gusts"], controllers=["agdi"], shipped=False, episodes=1, progress=False,
                  log=lambda *a: None)
    assert planted in one_line(e) and "symbolic link" in str(e.value)
    assert victim.read_text() == "keep" and [p.name for p in out.iterdir()] == [planted]
    assert time.perf_counter() - t0 < 2.0


def test_bench_refuses_a_symlinked_out_folder(tmp_path):
    from quad_gym.bench.results import BenchOutputError, prepare_out

    (tmp_path / "real").mkdir()
    (tmp_path / "o").symlink_to(tmp_path / "real")
    with pytest.raises(BenchOutputError, match="symbolic link"):
        prepare_out(tmp_path / "o")


def test_results_appends_start_a_torn_file_on_a_fresh_line(tmp_path):
    from quad_gym.bench.results import JsonlWriter, ReadStats, read_jsonl

    f = tmp_path / "results.jsonl"
    f.write_bytes(b'{"torn": ')
    w = JsonlWriter(f)
    w.write([{"a": 1}])
    w.close()
    stats = ReadStats()
    assert [r["a"] for r in read_jsonl(f, checksum=True, stats=stats)] == [1] and stats.not_json == 1


def test_results_appends_never_follow_a_link(tmp_path, victim):
    from quad_gym.bench.results import JsonlWriter

    (tmp_path / "results.jsonl").symlink_to(victim)
    with pytest.raises(UnsafePathError):
        JsonlWriter(tmp_path / "results.jsonl")
    assert victim.read_text() == "keep"


def test_train_config_and_set_files_are_written_through_safe_io(tmp_path, victim):
    from quad_gym.train.config import TrainConfig
    from quad_gym.train.run_folder import SET_FILE
    from quad_gym.train.set_folder import refresh_set_config

    (tmp_path / "config.json").symlink_to(victim)
    with pytest.raises(UnsafePathError):
        TrainConfig(task="hover").to_json(tmp_path / "config.json")
    s = tmp_path / "set"
    (s / "r").mkdir(parents=True)
    TrainConfig(task="hover").to_json(s / "r" / "config.json")
    (s / "real.json").write_text(json.dumps({"runs": ["r"], "config": {}}))
    (s / SET_FILE).symlink_to(s / "real.json")
    with pytest.raises(UnsafePathError):
        refresh_set_config(s, "r")
    assert victim.read_text() == "keep" and json.loads((s / "real.json").read_text()) == {"runs": ["r"], "config": {}}


# ---------------------------------------------------------------------------------------
# 3. Bounded reads
# ---------------------------------------------------------------------------------------
def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "folder"])
@pytest.mark.parametrize("name", ["config.json", "policy.json", "obs_norm.json", "policy.safetensors"])
def test_policy_files_that_are_devices_fifos_or_folders_are_refused_by_name(run_copy, kind, name, no_hang):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    target = run_copy / name
    target.unlink()
    if kind == "dev_zero":
        target.symlink_to("/dev/zero")
    elif kind == "fifo":
        _fifo(target)
    else:
        target.mkdir()
    t0 = time.perf_counter()
    with pytest.raises((ValueError, OSError)) as e:
        load_policy(run_copy)
    msg = one_line(e)
    assert name in msg and ("character device" in msg or "FIFO" in msg or "folder" in msg), msg
    assert time.perf_counter() - t0 < 2.0


def test_set_file_on_dev_zero_or_a_fifo_is_refused(tmp_path, no_hang):
    from quad_gym.train.inference.sets import load_set

    for make in (lambda p: p.symlink_to("/dev/zero"), _fifo):
        d = tmp_path / f"s{make.__name__}"
        d.mkdir()
        make(d / "set.json")
        with pytest.raises(ValueError) as e:
            load_set(d)
        assert "set.json" in one_line(e) and "not a regular file" in str(e.value)


def test_oversized_json_is_refused_with_the_cap_in_the_message(tmp_path):
    f = tmp_path / "policy.json"
    with open(f, "wb") as h:  # sparse: 17 MiB of nothing, written in no time
        h.truncate(safe_io.JSON_MAX_BYTES + 1)
    with pytest.raises(FileTooLargeError) as e:
        safe_io.read_json(f, "policy architecture file")
    assert "16 MiB" in one_line(e) and str(f) in str(e.value)


def test_results_are_read_line_by_line_and_an_overlong_line_is_skipped_and_counted(tmp_path):
    from quad_gym.bench.results import JsonlWriter, ReadStats, read_jsonl

    f = tmp_path / "results.jsonl"
    w = JsonlWriter(f)
    w.write([{"a": 1}])
    w.f.write("x" * (safe_io.LINE_MAX_BYTES + 10) + "\n")
    w.write([{"a": 2}])
    w.close()
    stats = ReadStats()
    assert [r["a"] for r in read_jsonl(f, checksum=True, stats=stats)] == [1, 2]
    assert stats.too_long == 1 and "over 16 MiB" in stats.describe()


def test_bench_refuses_a_results_fifo_or_device_in_out(tmp_path, no_hang):
    from quad_gym.bench.results import BenchOutputError, prepare_out, read_rows

    out = tmp_path / "o"
    out.mkdir()
    _fifo(out / "results.jsonl")
    with pytest.raises(BenchOutputError, match="results.jsonl is not a regular file"):
        prepare_out(out)
    with pytest.raises(UnsafePathError, match="FIFO"):
        read_rows(out / "results.jsonl")
    (out / "results.jsonl").unlink()
    (out / "results.jsonl").symlink_to("/dev/zero")
    with pytest.raises(UnsafePathError, match="character device"):
        read_rows(out / "results.jsonl")


# ---------------------------------------------------------------------------------------
# 4. Loaders check what they load
# ---------------------------------------------------------------------------------------
def test_a_missing_obs_norm_where_the_config_normalises_is_an_error_naming_the_file(run_copy):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    (run_copy / "obs_norm.json").unlink()
    with pytest.raises(FileNotFoundError) as e:
        load_policy(run_copy)
    assert str(run_copy / "obs_norm.json") in one_line(e) and "norm_obs: true" in str(e.value)
    (run_copy / "obs_norm.json").write_text(json.dumps({"format": "quad_gym.policy/1", "norm_obs": False}))
    with pytest.raises(ValueError, match="says norm_obs: false"):
        load_policy(run_copy)


@pytest.mark.parametrize("key, value", [("epsilon", 2.0), ("epsilon", 0), ("epsilon", "1e-8"), ("clip_obs", 0),
                                        ("clip_obs", 1e9), ("var", [-1.0] * 33), ("mean", [0.0] * 5),
                                        ("mean", ["a"] * 33), ("norm_obs", "yes"), ("count", -1), ("format", "x")])
def test_obs_norm_fields_are_type_and_range_checked(run_copy, key, value):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    _edit(run_copy / "obs_norm.json", **{key: value})
    with pytest.raises(ValueError) as e:
        load_policy(run_copy)
    assert "obs_norm.json" in one_line(e) and key in str(e.value)


def test_infinity_in_a_json_file_is_refused(run_copy):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    text = (run_copy / "obs_norm.json").read_text().replace('"epsilon": 1e-08', '"epsilon": Infinity')
    (run_copy / "obs_norm.json").write_text(text)
    with pytest.raises(ValueError, match="obs_norm.json.*Infinity is not a JSON number"):
        load_policy(run_copy)


@pytest.mark.parametrize("change, key", [
    (lambda a: a["policy_kwargs"].update(net_arch={"pi": [100_000, 100_000], "vf": [64, 64]}), "net_arch"),
    (lambda a: a["policy_kwargs"].update(net_arch={"pi": [128, 128], "vf": [64, 64]}), "net_arch"),
    (lambda a: a["policy_kwargs"].update(net_arch="big"), "net_arch"),
    (lambda a: a["policy_kwargs"].update(n_critics=10**6), "n_critics"),
    (lambda a: a["policy_kwargs"].update(log_std_init="x"), "log_std_init"),
    (lambda a: a.update(policy_kwargs=[1]), "policy_kwargs"),
    (lambda a: a["observation_space"].update(shape=[10**9]), "observation_space"),
    (lambda a: a["observation_space"].update(dtype="object"), "observation_space.dtype"),
    (lambda a: a["action_space"].update(shape=[5], low=[-1] * 5, high=[1] * 5), "action_space"),
    (lambda a: a["action_space"].update(low=[2] * 4), "action_space"),
    (lambda a: a.update(algo="dqn"), "algo"),
    (lambda a: a.update(policy_class="os.system"), "policy_class"),
    (lambda a: a["actor"].update(layers="all"), "actor.layers"),
    (lambda a: a["actor"]["layers"][0].__setitem__(0, "nope.weight"), "actor layer"),
])
def test_policy_json_is_checked_against_the_weights_before_torch_builds_anything(run_copy, change, key):
    pytest.importorskip("safetensors")
    from quad_gym.train.inference.policy import load_policy

    arch = json.loads((run_copy / "policy.json").read_text())
    change(arch)
    (run_copy / "policy.json").write_text(json.dumps(arch))
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as e:
        load_policy(run_copy)
    assert "policy.json" in one_line(e) and key in str(e.value)
    assert time.perf_counter() - t0 < 2.0  # no 160 GB allocation attempted


def _safetensors(tensors: dict) -> bytes:
    from safetensors.numpy import save

    return save(tensors)


def test_truncated_corrupt_or_non_finite_weights_are_refused(run_copy):
    pytest.importorskip("safetensors")
    from safetensors.numpy import load

    from quad_gym.train.inference.policy import load_policy

    w = run_copy / "policy.safetensors"
    data = w.read_bytes()
    cases = {"truncated": data[: len(data) // 2], "tiny": b"\x01\x02",
             "huge header": struct.pack("<Q", 1 << 40) + data[8:]}
    weights = load(data)
    k = sorted(weights)[0]
    cases["nan"] = _safetensors({**weights, k: np.full_like(weights[k], np.nan)})
    for what, blob in cases.items():
        w.write_bytes(blob)
        with pytest.raises(ValueError) as e:
            load_policy(run_copy)
        assert "policy.safetensors" in one_line(e), what


def _run(folder: Path, **cfg):
    from quad_gym.train.config import TrainConfig

    folder.mkdir(parents=True)
    TrainConfig(**{"task": "hover", **cfg}).to_json(folder / "config.json")


def _set(d: Path, runs) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "set.json").write_text(json.dumps({"runs": runs}))
    return d


@pytest.mark.parametrize("a, b, what", [
    ({}, {"action_mode": "wrench"}, "action modes"),
    ({"residual": True}, {"residual": True, "reference_controller": "pid"}, "reference controllers"),
    ({"residual": True, "action_mode": "accel"}, {"residual": True}, "observation spaces"),
    ({"obs_error_integral": 1.0}, {"obs_error_integral": 0.5}, "observation features"),
])
def test_a_set_of_runs_with_different_interfaces_is_refused(tmp_path, a, b, what):
    from quad_gym.train.inference.sets import load_set

    d = tmp_path / "mixed"
    _run(d / "r1", **a)
    _run(d / "r2", **b)
    _set(d, ["r1", "r2"])
    with pytest.raises(ValueError) as e:
        load_set(d)
    assert f"its runs have different {what}" in one_line(e) and "r1: " in str(e.value)


def test_set_runs_with_mismatched_action_spaces_in_their_policy_files_are_refused(tmp_path):
    from quad_gym.train.inference.sets import load_set

    d = tmp_path / "s"
    for r in ("r1", "r2"):
        shutil.copytree(RUN, d / r)
    arch = json.loads((d / "r2" / "policy.json").read_text())
    arch["action_space"]["low"] = [-0.5] * 4
    (d / "r2" / "policy.json").write_text(json.dumps(arch))
    _set(d, ["r1", "r2"])
    with pytest.raises(ValueError, match="different action spaces"):
        load_set(d)


@pytest.mark.parametrize("runs, match", [
    ("seed0", "'runs' must be a list of run folder names, got str"),
    ({"a": 1}, "got dict"),
    (["r1", "r1"], "lists run 'r1' more than once"),
    ([f"r{k}" for k in range(1001)], "1001 runs; at most 1000"),
    (["../r1"], "bad run folder name '../r1'"),
    (["r\x00"], "bad run folder name"),
    ([".."], "bad run folder name"),
    ([], "lists no runs"),
    (["gone"], "run folder not found"),
])
def test_malformed_set_files_are_named_errors(tmp_path, runs, match):
    from quad_gym.train.inference.sets import load_set

    d = tmp_path / "s"
    _run(d / "r1")
    _set(d, runs)
    t0 = time.perf_counter()
    with pytest.raises((ValueError, FileNotFoundError), match=match) as e:
        load_set(d)
    one_line(e)
    assert time.perf_counter() - t0 < 2.0


def test_set_runs_that_are_symlinks_or_lead_outside_the_set_are_refused(tmp_path):
    from quad_gym.train.inference.sets import load_set

    _run(tmp_path / "outside")
    d = _set(tmp_path / "s", ["r1"])
    (d / "r1").symlink_to(tmp_path / "outside")
    with pytest.raises(ValueError, match="symbolic link or lies outside the set"):
        load_set(d)
    (d / "r1").unlink()
    (d / "r1").mkdir()
    (d / "r1" / "config.json").symlink_to(tmp_path / "outside" / "config.json")
    with pytest.raises(ValueError) as e:
        load_set(d)
    assert "config.json is a symbolic link" in one_line(e)


def test_shipped_sets_still_load():
    from quad_gym.train.inference.sets import load_set

    assert [r for _, r in load_set(RESIDUAL_SET)] == json.loads((RESIDUAL_SET / "set.json").read_text())["runs"]


# ---------------------------------------------------------------------------------------
# 5. Sweep, checkpoints, SIGTERM, seeds, with_aero, --output
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("extra, match", [
    (["--name", ".."], "--name '..'"), (["--name", "../x"], "--name '../x'"), (["--name", "a/b"], "one plain folder"),
    (["--name", "ok", "--set", "eval_freq=0"], "eval_freq=0"),
    (["--name", "ok", "--grid", "eval_freq=[0,1000]"], "eval_freq=0"),
])
def test_sweep_names_stay_inside_output_and_eval_freq_0_is_refused_before_any_trial(tmp_path, capsys, extra, match):
    from quad_gym.train.sweep import main

    argv = ["--set", "total_timesteps=256", "--set", "num_envs=2", "--set", "n_steps=64", "--set", "batch_size=64",
            "--grid", "gamma=[0.9]", "--output", str(tmp_path / "o")]
    if "--grid" in extra:
        argv = argv[:-4] + argv[-2:]  # one --grid per field: gamma's gives way to eval_freq's
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1
    assert not tmp_path.joinpath("o").exists() and not (tmp_path / "x").exists()


def test_train_output_that_is_a_file_is_one_line(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.cli import main

    f = tmp_path / "file"
    f.write_text("x")
    assert main(["--task", "hover", "--output", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"--output {f} is a file" in err and err.count("\n") == 1 and f.read_text() == "x"


def test_resume_refuses_a_half_checkpoint_by_name(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.config import TrainConfig
    from quad_gym.train.train import train

    cfg = TrainConfig(task="hover", output_dir=str(tmp_path), run_name="r")
    ck = tmp_path / "r" / "checkpoints"
    ck.mkdir(parents=True)
    cfg.to_json(tmp_path / "r" / "config.json")
    (ck / "last_policy.safetensors").write_bytes(b"x")
    with pytest.raises(FileNotFoundError) as e:
        train(cfg, resume=True)
    assert "last_policy.json is missing" in one_line(e)


@pytest.mark.parametrize("seed", [np.uint64(2**64 - 1), 2**63 - 1, 2**63, -1, [0, 2**63], [0, np.uint64(2**63)]])
def test_vector_env_seeds_outside_the_documented_range_are_refused(seed):
    from quad_gym.envs.vector_env import QuadAGDIVectorEnv

    env = QuadAGDIVectorEnv(num_envs=2, task="hover")
    with pytest.raises(ValueError) as e:
        env.reset(seed=seed)
    assert "2**63" in one_line(e) and "seed" in str(e.value)
    env.reset(seed=2**63 - 2)  # env 1 gets 2**63 - 1: the largest seed
    env.reset(seed=[0, 2**63 - 1])


@pytest.mark.parametrize("seed", [2**63, -1, np.uint64(2**64 - 1), 1.5, True])
def test_single_env_seeds_outside_the_documented_range_are_refused(seed):
    import gymnasium as gym

    env = gym.make("QuadAGDI-v0", task="hover")
    with pytest.raises(ValueError, match=r"seed must be None or an integer in \[0, 2\*\*63\)"):
        env.reset(seed=seed)
    o1, _ = env.reset(seed=np.int64(7))
    o2, _ = env.reset(seed=7)
    assert np.array_equal(o1, o2)


def test_with_aero_takes_a_preset_name_or_a_vehicle():
    from quad_gym import CRAZYFLIE2, X4_FLYER, with_aero

    assert with_aero(X4_FLYER) == with_aero("x4_flyer") and with_aero(CRAZYFLIE2) == with_aero("crazyflie2")
    heavy = X4_FLYER.replace(mass=X4_FLYER.mass * 1.1)
    assert with_aero(heavy) == with_aero("x4_flyer").replace(mass=heavy.mass)
    for bad in ("nope", 3, None):
        with pytest.raises(ValueError, match="with_aero: expected a preset name"):
            with_aero(bad)


@pytest.mark.slow
def test_disk_full_during_a_checkpoint_marks_the_run_failed_and_keeps_the_last_whole_checkpoint(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from quad_gym.train import safe_state
    from quad_gym.train.config import TrainConfig
    from quad_gym.train.train import train

    cfg = TrainConfig(task="hover", wind="none", randomize="none", episode_length=0.5, total_timesteps=512,
                      num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=0, checkpoint_freq=128,
                      progress_bar=False, tensorboard=False, net_arch=[16, 16], output_dir=str(tmp_path), run_name="r")
    real, calls = safe_state.save_state, []

    def full_disk(path, tree):
        calls.append(path)
        if len(calls) >= 2:
            raise OSError(28, "No space left on device")
        real(path, tree)

    monkeypatch.setattr(safe_state, "save_state", full_disk)
    with pytest.raises(OSError, match="No space left"):
        train(cfg)
    info = json.loads((tmp_path / "r" / "run_info.json").read_text())
    assert info["status"] == "failed" and "No space left on device" in info["failure"]
    ck = tmp_path / "r" / "checkpoints"
    assert {p.name for p in ck.iterdir()} == {"last_policy.safetensors", "last_policy.json", "last_obs_norm.json",
                                              "last_state.safetensors", "last.json"}
    assert json.loads((ck / "last.json").read_text())["num_timesteps"] == 128
    _no_temp_files(tmp_path / "r")
    monkeypatch.setattr(safe_state, "save_state", real)
    run = train(cfg, resume=True)  # the whole first checkpoint resumes
    assert json.loads((run / "run_info.json").read_text())["status"] == "completed"


@pytest.mark.slow
def test_bench_sigterm_with_two_workers_prints_one_line_and_no_traceback(tmp_path):
    cmd = [str(Path(sys.executable).parent / "quad-gym"), "bench", "--controllers", "agdi,pid", "--no-shipped", "--scenarios",
           "hover_gusts,helix_paper", "--episodes", "16", "--chunk", "2", "--no-plots", "--workers", "2",
           "--out", str(tmp_path / "o")]
    codes = []
    for delay in (2.0, 6.0):  # while loading (imports), and while the two workers fly
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        time.sleep(delay)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
        assert "Traceback" not in err and "Error" not in err and "terminate called" not in err, err
        codes.append(p.returncode)
        if p.returncode == 143:
            assert err.strip().splitlines()[-1].startswith("quad-gym bench: terminated (SIGTERM)")
    assert 143 in codes, codes


@pytest.mark.slow
def test_the_soak_file_probes_find_only_named_errors():
    """benchmarks/soak.py's policy-file and set-file probes, a short run: every spoiled folder is one
    named line, none loads silently, fails deep or hangs, and no code shipped in a folder runs."""
    import importlib.util

    pytest.importorskip("stable_baselines3")
    spec = importlib.util.spec_from_file_location("soak_for_files", ROOT / "benchmarks" / "soak.py")
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    out = soak.fuzz_files(np.random.default_rng(5), 40, 20.0)
    assert out["named"] == 40 and out["policy_probes"] > 10 and out["set_probes"] > 5, out["examples"]
    assert out["silent"] == out["deep"] == out["hangs"] == out["code_ran"] == 0

"""Safe by default (issue 10): loading a policy or checkpoint runs no code from a file unless
the user passes --trust-pickle; --overwrite deletes only quad_gym run folders; SIGTERM saves."""

import base64
import json
import os
import pickle
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.train.config import TrainConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
from test_train import _tiny  # noqa: E402  (the tiny, fast training run)


class _Payload:
    """Unpickling this writes ``marker``: what a hostile file would do instead."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('pwned')",))


def _malicious_zip(path: Path, marker: Path) -> None:
    """An SB3-style model.zip whose serialized ``policy_class`` entry is a pickle payload."""
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": blob}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("_stable_baselines3_version", "2.3.0")


def _malicious_pickle(path: Path, marker: Path) -> None:
    path.write_bytes(pickle.dumps(_Payload(marker)))


def _legacy_files(tmp_path):
    """A folder with a malicious model.zip, vecnormalize.pkl and a valid config.json; the markers."""
    folder = tmp_path / "evil"
    folder.mkdir()
    mz, mp = tmp_path / "ran_zip", tmp_path / "ran_pkl"
    _malicious_zip(folder / "model.zip", mz)
    _malicious_pickle(folder / "vecnormalize.pkl", mp)
    _tiny(tmp_path).to_json(folder / "config.json")
    return folder, mz, mp


# -- policies ---------------------------------------------------------------------------------
def test_malicious_policy_files_do_not_run_without_the_flag(tmp_path):
    from quad_gym.train.inference.policy import PickleRefusedError, UnsafeLoadWarning, load_policy

    folder, mz, mp = _legacy_files(tmp_path)
    for target in (folder, folder / "model.zip"):
        with pytest.raises(PickleRefusedError, match="--trust-pickle"):
            load_policy(target)
    assert not mz.exists() and not mp.exists()
    # The flag means what it says: the pickle is loaded (and the payload runs), with a warning.
    with pytest.warns(UnsafeLoadWarning, match="runs any code"):
        with pytest.raises(ValueError):
            load_policy(folder, trust_pickle=True)
    assert mz.exists()


@pytest.mark.slow
def test_bench_refuses_a_malicious_policy_and_names_the_flag(tmp_path):
    folder, mz, mp = _legacy_files(tmp_path)
    out = subprocess.run([sys.executable, "-m", "quad_gym.cli", "bench", "--controllers", "none", "--no-shipped",
                          "--policy", str(folder), "--episodes", "1", "--scenarios", "hover_gusts",
                          "--out", str(tmp_path / "out"), "--no-plots", "--workers", "1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert "--trust-pickle" in out.stderr, out.stderr
    assert not mz.exists() and not mp.exists()


def test_train_resume_refuses_a_malicious_checkpoint(tmp_path):
    from quad_gym.train.cli import main

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    _tiny(tmp_path, run_name="run").to_json(run / "config.json")
    mz, mp = tmp_path / "ran_zip", tmp_path / "ran_pkl"
    _malicious_zip(run / "checkpoints" / "last.zip", mz)
    _malicious_pickle(run / "checkpoints" / "last_vecnormalize.pkl", mp)
    _malicious_pickle(run / "checkpoints" / "last_replay_buffer.pkl", mp)
    assert main(["--resume", str(run), "--no-progress"]) != 0
    assert not mz.exists() and not mp.exists()


def test_legacy_policy_loads_with_the_flag_and_converts_to_identical_numbers(tmp_path):
    from quad_gym.train.inference.policy import convert_legacy, load_policy
    from quad_gym.train.model import make_env, make_model

    cfg = _tiny(tmp_path)
    env = make_env(cfg)
    model = make_model(cfg, env)
    model.learn(128)
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    model.save(str(legacy / "model.zip"))
    env.save(str(legacy / "vecnormalize.pkl"))
    cfg.to_json(legacy / "config.json")
    obs = np.random.default_rng(0).normal(size=(16, 30)).astype(np.float32)
    expected = model.predict(env.normalize_obs(obs), deterministic=True)[0]
    with pytest.warns(UserWarning, match="trust_pickle"):
        old = load_policy(legacy, trust_pickle=True)
    np.testing.assert_array_equal(old.act(obs), expected)
    with pytest.warns(UserWarning):
        convert_legacy(legacy, tmp_path / "safe", trust_pickle=True)
    new = load_policy(tmp_path / "safe")  # no warning, no pickle
    np.testing.assert_array_equal(new.act(obs), expected)
    for k, v in old.actor_spec().items():
        np.testing.assert_array_equal(new.actor_spec()[k], v)


def test_safe_policy_files_name_only_allowed_classes(tmp_path):
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.checkpoints import save_policy
    from quad_gym.train.model import make_env, make_model

    cfg = _tiny(tmp_path)
    env = make_env(cfg)
    save_policy(make_model(cfg, env), env, tmp_path / "p")
    cfg.to_json(tmp_path / "p" / "config.json")
    arch = json.loads((tmp_path / "p" / "policy.json").read_text())
    arch["policy_kwargs"]["activation_fn"] = {"__class__": "os.system"}
    (tmp_path / "p" / "policy.json").write_text(json.dumps(arch))
    pol = load_policy(tmp_path / "p")
    assert pol.actor_spec() is not None  # the numpy actor needs no class at all
    with pytest.raises(ValueError, match="os.system"):
        pol.act(np.zeros((1, 30), dtype=np.float32))


@pytest.mark.slow
def test_safe_policy_loads_without_torch(tmp_path):
    """The shipped policies load into the float64 actor with numpy only (as the bench's workers do)."""
    code = ("import sys; sys.modules['torch'] = None; sys.modules['stable_baselines3'] = None\n"
            "from quad_gym.train.inference.policy import load_policy\n"
            "spec = load_policy('train/policies/ppo_tracking').actor_spec()\n"
            "print(spec['params'].dtype, spec['table'].shape[0])\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["float64", "3"]


# -- resume state without pickle ---------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_checkpoint_restores_weights_optimizer_and_statistics(tmp_path, algo):
    import torch

    from quad_gym.train.checkpoints import restore_checkpoint, save_checkpoint
    from quad_gym.train.model import make_env, make_model

    cfg = _tiny(tmp_path, algo=algo)
    env = make_env(cfg)
    model = make_model(cfg, env)
    model.learn(192)
    save_checkpoint(model, env, tmp_path)
    env2 = make_env(cfg)
    fresh = make_model(cfg.replace(seed=5), env2)
    restore_checkpoint(fresh, env2, tmp_path / "checkpoints")
    assert fresh.num_timesteps == model.num_timesteps and fresh._n_updates == model._n_updates
    for (ka, a), (kb, b) in zip(model.policy.state_dict().items(), fresh.policy.state_dict().items()):
        assert ka == kb and torch.equal(a, b), ka
    names, tensors = model._get_torch_save_params()
    from stable_baselines3.common.save_util import recursive_getattr

    for n in names[1:]:
        sa, sb = recursive_getattr(model, n).state_dict(), recursive_getattr(fresh, n).state_dict()
        assert sa["param_groups"] == sb["param_groups"]
        for i, st in sa["state"].items():
            for k, v in st.items():
                assert torch.equal(v, sb["state"][i][k]), (n, i, k)
    for n in tensors:
        assert torch.equal(recursive_getattr(model, n), recursive_getattr(fresh, n))
    np.testing.assert_array_equal(env.obs_rms.mean, env2.obs_rms.mean)
    np.testing.assert_array_equal(env.obs_rms.var, env2.obs_rms.var)
    assert env.ret_rms.var == env2.ret_rms.var and np.array_equal(env.returns, env2.returns)
    if algo == "sac":
        assert fresh.replay_buffer.pos == model.replay_buffer.pos
        np.testing.assert_array_equal(fresh.replay_buffer.observations, model.replay_buffer.observations)


# -- run names and --overwrite ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["..", ".", "", "a/b", "/tmp/x", ".hidden", "a\\b", "x\n", "-rf", "a b", "ü" * 3,
                                  "x" * 200, 5])
def test_run_name_must_be_one_plain_folder_name(name):
    with pytest.raises(ValueError, match="run_name"):
        TrainConfig(run_name=name)


def test_cli_rejects_dangerous_names_and_leaves_files(tmp_path, monkeypatch, capsys):
    from quad_gym.train.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "precious.txt").write_text("keep")
    (tmp_path / "runs" / "other_run").mkdir(parents=True)
    for name in ("..", "."):
        assert main(["--name", name, "--overwrite", "--timesteps", "256", "--no-progress"]) == 2
        assert "run_name" in capsys.readouterr().err
    assert (tmp_path / "precious.txt").read_text() == "keep" and (tmp_path / "runs" / "other_run").is_dir()


def test_overwrite_deletes_only_marked_run_folders(tmp_path, monkeypatch):
    from quad_gym.train.train import RUN_MARKER, _check_deletable, train

    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "thesis.tex").write_text("keep")
    with pytest.raises(FileExistsError, match=RUN_MARKER):
        train(_tiny(tmp_path, run_name="victim"), overwrite=True)
    assert (victim / "thesis.tex").read_text() == "keep"
    (tmp_path / "a_file").write_text("keep")
    with pytest.raises(FileExistsError, match="file"):
        train(_tiny(tmp_path, run_name="a_file"), overwrite=True)
    assert (tmp_path / "a_file").read_text() == "keep"
    # A marked run folder that is (or holds) the working directory, or a link, is not deleted either.
    marked = tmp_path / "marked"
    (marked / "sub").mkdir(parents=True)
    (marked / RUN_MARKER).write_text("{}")
    monkeypatch.chdir(marked / "sub")
    with pytest.raises(FileExistsError, match="working directory"):
        _check_deletable(marked, tmp_path)
    monkeypatch.chdir(tmp_path)
    link = tmp_path / "link"
    link.symlink_to(marked)
    with pytest.raises(FileExistsError, match="symbolic link"):
        _check_deletable(link, tmp_path)
    with pytest.raises(FileExistsError, match="output folder"):
        _check_deletable(marked, marked / "sub")
    _check_deletable(marked, tmp_path)  # a marked run folder elsewhere may go


def test_overwrite_replaces_a_real_run(tmp_path):
    from quad_gym.train.train import train

    cfg = _tiny(tmp_path, eval_freq=0, checkpoint_freq=0, total_timesteps=128)
    run = train(cfg)
    (run / "stale.txt").write_text("old")
    assert train(cfg, overwrite=True) == run and not (run / "stale.txt").exists()


# -- SIGTERM -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_sigterm_during_training_saves_and_records_the_status(tmp_path):
    cfg = _tiny(tmp_path, total_timesteps=10_000_000, eval_freq=0, checkpoint_freq=128, run_name="long")
    cfg.to_json(tmp_path / "cfg.json")
    proc = subprocess.Popen([sys.executable, "-m", "quad_gym.train.cli", "--config", str(tmp_path / "cfg.json")],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info_file = tmp_path / "long" / "run_info.json"
    first_checkpoint = tmp_path / "long" / "checkpoints" / "last.json"  # learn() is running
    try:
        deadline = time.time() + 180
        while time.time() < deadline and not first_checkpoint.exists() and proc.poll() is None:
            time.sleep(0.2)
        assert first_checkpoint.exists(), proc.stderr.read() if proc.poll() is not None else "no checkpoint"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    info = json.loads(info_file.read_text())
    assert info["status"] == "terminated" and 0 < info["num_timesteps"] < 10_000_000
    assert (tmp_path / "long" / "policy.safetensors").exists()
    assert (tmp_path / "long" / "checkpoints" / "last_state.safetensors").exists()
    assert not (tmp_path / "long" / "policy.safetensors.tmp").exists() and os.path.exists(info_file)


# -- the benchmark: resume, output folder, broken entrants, signals, Ray ---------------------------
BENCH_QUICK = dict(progress=False, plots=False, shipped=False, log=lambda m: None, report=False)
BENCH_SMALL = dict(scenarios=("hover_gusts",), controllers=("agdi",), episodes=6, chunk=2, length_cap=0.5)


def _metrics(rows):
    return sorted((r["scenario"], r["entrant"], r["seed"], json.dumps(r["metrics"], sort_keys=True)) for r in rows)


def test_bench_resume_skips_counts_and_reflies_bad_lines_only(tmp_path):
    import quad_gym.bench as B

    first = B.run_bench(tmp_path, **BENCH_SMALL, **BENCH_QUICK)
    path = tmp_path / B.RESULTS_FILE
    lines = path.read_bytes().splitlines(keepends=True)
    assert len(lines) == 6
    rows = [json.loads(x) for x in lines]
    rows[0]["seed"] = "abc"
    rows[1]["seed"] = None
    rows[2]["metrics"] = None
    rows[3]["metrics"]["position_rmse"] = 1e-9  # tampered: still valid JSON and types, checksum fails
    edited = [(json.dumps(r) + "\n").encode() for r in rows[:4]]
    path.write_bytes(b"".join(edited) + b"\xff\xfe not utf-8 \x80\n" + b"".join(lines[4:]))
    logs = []
    again = B.run_bench(tmp_path, **BENCH_SMALL, **dict(BENCH_QUICK, log=logs.append))
    msg = " ".join(logs)
    assert "skipped 5 lines" in msg and "1 not UTF-8" in msg and "3 missing or mistyped" in msg, msg
    assert "1 checksum mismatch" in msg
    assert sum(len(j.seeds) for j in again["plan"].jobs) == 4  # only the four bad rows are flown again
    assert _metrics(again["rows"]) == _metrics(first["rows"])
    assert b"".join(lines[4:]) in path.read_bytes()  # valid rows were never rewritten


def test_bench_refuses_a_second_process_on_the_same_out(tmp_path, capsys):
    import quad_gym.bench as B
    from quad_gym.bench.results import BenchLockedError, OutputLock

    with OutputLock(tmp_path):
        with pytest.raises(BenchLockedError, match=f"pid {os.getpid()}"):
            B.run_bench(tmp_path, **BENCH_SMALL, **BENCH_QUICK)
        assert B.main(["--out", str(tmp_path), "--controllers", "agdi", "--no-shipped", "--episodes", "1",
                       "--scenarios", "hover_gusts"]) == 1
        err = capsys.readouterr().err
        assert "another quad-gym bench" in err and "Traceback" not in err
    assert not (tmp_path / B.RESULTS_FILE).exists()
    B.run_bench(tmp_path, **BENCH_SMALL, **BENCH_QUICK)  # released: runs


@pytest.mark.parametrize("where", ["file", "under_file", "proc"])
def test_bench_unusable_out_is_one_line(tmp_path, capsys, where):
    import quad_gym.bench as B

    (tmp_path / "f").write_text("keep")
    out = {"file": tmp_path / "f", "under_file": tmp_path / "f" / "out", "proc": Path("/proc/quad_gym_bench")}[where]
    code = B.main(["--out", str(out), "--controllers", "agdi", "--no-shipped", "--episodes", "1",
                   "--scenarios", "hover_gusts"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and str(out) in err, err
    assert (tmp_path / "f").read_text() == "keep"


def test_bench_disk_full_is_one_line_and_resumes(tmp_path, capsys, monkeypatch):
    import errno

    import quad_gym.bench as B
    from quad_gym.bench import results as R

    args = ["--out", str(tmp_path), "--controllers", "agdi", "--no-shipped", "--episodes", "6", "--chunk", "2",
            "--scenarios", "hover_gusts", "--episode-length", "0.5", "--workers", "1", "--no-plots"]
    original = R.JsonlWriter.write
    calls = []

    def full_disk(self, rows):
        calls.append(self.path.name)
        if calls.count(B.RESULTS_FILE) == 2:  # the second job: half a line reaches the disk, then ENOSPC
            text = json.dumps(rows[0])
            self.f.write(text[: len(text) // 2])
            self.f.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return original(self, rows)

    monkeypatch.setattr(R.JsonlWriter, "write", full_disk)
    assert B.main(args) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and "Traceback" not in err
    monkeypatch.setattr(R.JsonlWriter, "write", original)
    assert len(R.read_rows(tmp_path / B.RESULTS_FILE)) == 2  # the first job's rows are intact
    assert B.main(args) == 0
    assert len(R.read_rows(tmp_path / B.RESULTS_FILE)) == 6


@pytest.mark.slow
def test_bench_broken_or_missing_policy_is_an_error_unless_skipped(tmp_path):
    (tmp_path / "broken.safetensors").write_bytes(b"junk")
    base = [sys.executable, "-m", "quad_gym.cli", "bench", "--no-shipped", "--episodes", "1",
            "--scenarios", "hover_gusts", "--episode-length", "0.3", "--workers", "1", "--no-plots"]
    for extra in (["--controllers", "none", "--policy", str(tmp_path / "broken.safetensors")],
                  ["--controllers", "agdi", "--policy", str(tmp_path / "does_not_exist")]):
        out = subprocess.run(base + ["--out", str(tmp_path / "o")] + extra, cwd=ROOT, capture_output=True,
                             text=True, timeout=120)
        assert out.returncode == 1 and "--skip-broken" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr + out.stdout
    # Skipped on request: with nothing else left it is still an error, without a traceback.
    out = subprocess.run(base + ["--out", str(tmp_path / "o"), "--controllers", "none", "--skip-broken",
                                 "--policy", str(tmp_path / "broken.safetensors")],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "nothing to run" in out.stderr and "Traceback" not in out.stderr, out.stderr
    out = subprocess.run(base + ["--out", str(tmp_path / "o2"), "--controllers", "agdi", "--skip-broken",
                                 "--policy", str(tmp_path / "does_not_exist")],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "skipping policy" in out.stderr, out.stderr


def test_bench_unreachable_ray_fails_fast_with_the_address():
    from quad_gym.bench.backends import make_backend

    t0 = time.time()
    with pytest.raises(RuntimeError, match="127.0.0.1:1"):
        make_backend("ray", 1, "127.0.0.1:1")
    assert time.time() - t0 < 15


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_bench_killed_leaves_no_worker_holding_stdout(tmp_path, sig):
    """Killing ``bench --workers 2`` ends its pool workers (and whatever holds its stdout) too.

    It waits for a state, not a clock: the first job's rows in ``results.jsonl`` (the
    workers are up and flying); the bench is then held (SIGSTOP) so that it cannot finish
    before the signal, however fast the machine, and released after it."""
    import threading

    proc = subprocess.Popen([sys.executable, "-m", "quad_gym.cli", "bench", "--out", str(tmp_path), "--no-shipped",
                             "--controllers", "agdi,pid", "--scenarios", "helix_paper", "--episodes", "32",
                             "--chunk", "1", "--workers", "2", "--no-plots"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    err_lines = []
    threading.Thread(target=lambda: err_lines.extend(line.decode(errors="replace") for line in proc.stderr),
                     daemon=True).start()
    results = tmp_path / "results.jsonl"
    try:
        deadline = time.monotonic() + 600  # a hang guard only: the wait is for the first row
        while not (results.exists() and results.stat().st_size > 0):
            assert proc.poll() is None, "the bench ended before its first row: " + "".join(err_lines)
            assert time.monotonic() < deadline, "no row after 600 s: " + "".join(err_lines)
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGSTOP)  # held: it cannot finish the remaining jobs before the signal
        rows = results.read_text().count("\n")
        assert proc.poll() is None and rows < 64, f"the bench finished ({rows} of 64 rows) before it could be held"
        proc.send_signal(sig)
        os.kill(proc.pid, signal.SIGCONT)
        eof = threading.Event()
        threading.Thread(target=lambda: (proc.stdout.read(), eof.set()), daemon=True).start()
        assert eof.wait(60), "something still holds the bench's stdout open"
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, "".join(err_lines)
        assert "terminated" in "".join(err_lines) and "Traceback" not in "".join(err_lines)


# -- rates and summary.csv --------------------------------------------------------------------------
def test_wilson_interval_is_the_one_rate_interval():
    from quad_gym.stats import rate_ci, wilson_ci
    from quad_gym.train.evaluate import wilson_ci as train_wilson

    assert train_wilson is wilson_ci  # one implementation
    lo, hi = wilson_ci(32, 32)
    assert hi == 1.0 and lo == pytest.approx(32 / (32 + 1.96 ** 2))  # closed form at k = n
    lo, hi = wilson_ci(0, 32)
    assert lo == 0.0 and hi == pytest.approx(1.96 ** 2 / (32 + 1.96 ** 2))
    lo, hi = wilson_ci(16, 32)
    assert lo + hi == pytest.approx(1.0) and 0.32 < lo < 0.35  # symmetric about 1/2
    assert rate_ci([True, False, True, True]) == (0.75, *wilson_ci(3, 4))
    assert all(np.isnan(rate_ci([])))


def test_bench_summary_has_wilson_success_and_one_column_per_termination(tmp_path):
    import csv

    import quad_gym.bench as B
    from quad_gym.envs.kernel import REASONS

    res = B.run_bench(tmp_path, **dict(BENCH_SMALL, episodes=4), **dict(BENCH_QUICK, report=True))
    item = next(it for it in res["summary"] if it["entrant"] == "agdi")
    mean, lo, hi = item["metrics"]["success"]
    assert mean == 1.0 and hi == 1.0 and lo == pytest.approx(4 / (4 + 1.96 ** 2))  # not [100, 100]
    with open(tmp_path / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert "terminations" not in rows[0]
    for reason in REASONS:
        if reason != "none":
            assert rows[0][f"terminations_{reason}"] == "0"
    assert float(rows[0]["crash_rate_mean"]) == 0.0 and float(rows[0]["crash_rate_hi"]) > 0.0

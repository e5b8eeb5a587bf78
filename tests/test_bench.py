"""``quad-gym bench``: scenarios and seeds, resume, backends, batching invariance, broken policies, CLI.

Runs are kept tiny (few episodes, episodes capped at ~1-2 s with ``length_cap``) so the
whole file stays well under a minute on a 2-core machine.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

import quad_gym.bench as B
from quad_gym.bench.scenarios import (EVAL_SEED_BASE, MAX_EPISODES, SCENARIOS, TRAINING_SEED_LIMIT, check_seed_base,
                             get_scenario, waypoints_reached)

QUICK = dict(progress=False, plots=False, shipped=False, log=lambda m: None)


def _metrics_rows(rows):
    """What must repeat exactly: the key and the metrics of every episode (no timing)."""
    return sorted((r["scenario"], r["scenario_id"], r["entrant"], r["entrant_id"], r["seed"], r["episode"],
                   json.dumps(r["metrics"], sort_keys=True)) for r in rows)


def _file_rows(out):
    return B.read_jsonl(Path(out) / B.RESULTS_FILE)


def _csv_without_timing(path):
    lines = Path(path).read_text().splitlines()
    head = lines[0].split(",")
    keep = [i for i, h in enumerate(head) if not h.startswith("timing_")]
    return [[c for i, c in enumerate(line.split(",")) if i in keep] for line in lines]


# ---------------------------------------------------------------------------------------
# Scenarios and seeds
# ---------------------------------------------------------------------------------------
def test_scenarios_build_valid_envs_and_have_disjoint_documented_seeds():
    from quad_gym.envs.batch import EnvConfig
    from quad_gym.train import config as C

    assert list(SCENARIOS) == ["hover_gusts", "waypoints", "helix_paper", "random_turbulence", "sensors_latency",
                               "crazyflie_gusts", "sensors_latency_ekf", "crazyflie_onboard", "hard"]
    ranges = []
    for sc in SCENARIOS.values():
        cfg = EnvConfig(**sc.env_kwargs())
        assert cfg.max_steps == round(sc.length * cfg.control_rate)
        assert sc.skip < sc.length and sc.bound > 0
        ranges.append((sc.seed(0), sc.seed(MAX_EPISODES - 1)))
        assert sc.fingerprint() == sc.fingerprint() and len(sc.fingerprint()) == 12
    ranges.sort()
    assert all(a[1] < b[0] for a, b in zip(ranges, ranges[1:]))  # no overlap between scenarios
    # Disjoint from train/: training < 1e9, validation 1e9 + k, test 2e9 + k (train/config.py).
    assert EVAL_SEED_BASE >= TRAINING_SEED_LIMIT >= C.VALIDATION_SEED_BASE + 10**8
    assert ranges[0][0] >= C.TEST_SEED_BASE + 10**8
    helix = get_scenario("helix_paper")
    assert helix.episode_length() == 40.0 and helix.episode_length(full=True) == 100.0
    assert helix.fingerprint() != helix.fingerprint(full=True)
    assert helix.env["wind"] == "paper" and helix.env["randomize"] == "paper" and helix.skip == 5.0
    with pytest.raises(ValueError, match="overlap"):
        check_seed_base(0, 10)
    check_seed_base(0, 10, force=True)
    with pytest.raises(ValueError):
        get_scenario("nope")


def test_any_scenario_runs_on_any_vehicle():
    from quad_gym.bench.scenarios import on_vehicle
    from quad_gym.envs.batch import EnvConfig
    from quad_gym.vehicle import CRAZYFLIE2, HUMMINGBIRD

    base = get_scenario("hover_gusts")
    cf = get_scenario("hover_gusts@crazyflie2")
    assert cf.env["vehicle"] == "crazyflie2" and "vehicle" not in base.env
    assert EnvConfig(**cf.env_kwargs()).vehicle == CRAZYFLIE2
    assert cf.fingerprint() != base.fingerprint() and cf.seeds(3) == base.seeds(3)
    assert get_scenario("crazyflie_gusts@hummingbird").env["vehicle"] == "hummingbird"
    assert EnvConfig(**get_scenario("sensors_latency@hummingbird").env_kwargs()).vehicle == HUMMINGBIRD
    assert on_vehicle(["hard", "waypoints@crazyflie2"], "x4_flyer") == ["hard@x4_flyer", "waypoints@x4_flyer"]
    assert on_vehicle(["hard"], None) == ["hard"]
    with pytest.raises(ValueError, match="vehicle"):
        get_scenario("hard@crazyflie3")
    from quad_gym.bench.cli import build_parser

    assert build_parser().parse_args(["--vehicle", "crazyflie2"]).vehicle == "crazyflie2"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--vehicle", "blimp"])


def test_waypoints_reached_uses_the_hold_windows():
    from quad_gym.tasks import waypoint_schedule

    sched = waypoint_schedule("waypoints")
    t = np.arange(0, sched[-1][2] + 1e-9, 0.01)
    pos = np.zeros((len(t), 3))
    for xyz, ta, tl in sched:  # sit on every waypoint during its hold, 0.1 m off
        sel = (t >= ta) & (t <= tl)
        pos[sel] = np.asarray(xyz) + [0.1, 0.0, 0.0]
    reached, total, closest = waypoints_reached(t, pos, "waypoints", 0.25)
    assert (reached, total) == (len(sched), len(sched))
    np.testing.assert_allclose(closest, 0.1, atol=1e-9)
    pos2 = pos.copy()
    xyz, ta, tl = sched[2]
    pos2[(t >= ta) & (t <= tl)] = np.asarray(xyz) + [0.5, 0.0, 0.0]  # misses waypoint 2
    assert waypoints_reached(t, pos2, "waypoints", 0.25)[0] == len(sched) - 1
    cut = t < sched[3][1]  # the episode ended before waypoint 3's hold
    assert waypoints_reached(t[cut], pos[cut], "waypoints", 0.25)[0] == 3


# ---------------------------------------------------------------------------------------
# Resume, determinism, batching
# ---------------------------------------------------------------------------------------
SMALL = dict(scenarios=("hover_gusts", "waypoints", "hard"), controllers=("agdi", "pid"), episodes=3, chunk=2,
             length_cap=1.5)


@pytest.mark.slow
def test_resume_after_interruption_gives_the_same_rows_as_an_uninterrupted_run(tmp_path):
    full = B.run_bench(tmp_path / "full", **SMALL, **QUICK)
    assert len(full["rows"]) == 3 * 2 * 3
    n_jobs = len(full["plan"].jobs)
    assert n_jobs == 3 * 2 * 2  # chunks of 2 and 1 per (scenario, entrant)

    out = tmp_path / "interrupted"
    with pytest.raises(B.StopRun):
        B.run_bench(out, stop_after=3, **SMALL, **QUICK)
    partial = _file_rows(out)
    assert 0 < len(partial) < 18
    # A crash mid-write leaves a torn last line: it is ignored and the run goes on.
    with open(out / B.RESULTS_FILE, "a") as f:
        f.write('{"scenario": "hover_gusts", "metr')
    resumed = B.run_bench(out, **SMALL, **QUICK)
    assert len(resumed["plan"].jobs) == n_jobs - 3  # only the missing jobs were flown
    assert _metrics_rows(resumed["rows"]) == _metrics_rows(full["rows"])
    assert _metrics_rows(_file_rows(out)) == _metrics_rows(_file_rows(tmp_path / "full"))
    assert _csv_without_timing(out / "summary.csv") == _csv_without_timing(tmp_path / "full" / "summary.csv")
    # Resuming a complete run flies nothing; --fresh starts over with the same numbers.
    again = B.run_bench(out, **SMALL, **QUICK)
    assert again["plan"].jobs == [] and len(_file_rows(out)) == 18
    fresh = B.run_bench(out, resume=False, **SMALL, **QUICK)
    assert len(fresh["plan"].jobs) == n_jobs
    assert _metrics_rows(_file_rows(out)) == _metrics_rows(full["rows"])


@pytest.mark.slow
def test_rows_do_not_depend_on_chunking_and_a_changed_scenario_is_not_reused(tmp_path):
    one = B.run_bench(tmp_path / "a", **dict(SMALL, chunk=1), **QUICK)
    three = B.run_bench(tmp_path / "b", **dict(SMALL, chunk=3), **QUICK)
    assert _metrics_rows(one["rows"]) == _metrics_rows(three["rows"])
    # More episodes later: the first 3 are reused, and equal a fresh 5-episode run.
    more = B.run_bench(tmp_path / "b", **dict(SMALL, chunk=3, episodes=5), **QUICK)
    assert len(more["plan"].jobs) == 3 * 2  # only episodes 3, 4
    fresh5 = B.run_bench(tmp_path / "c", **dict(SMALL, chunk=2, episodes=5), **QUICK)
    assert _metrics_rows(more["rows"]) == _metrics_rows(fresh5["rows"])
    # A different episode length is a different scenario definition: nothing reused.
    longer = B.run_bench(tmp_path / "b", **dict(SMALL, chunk=3, length_cap=2.0), **QUICK)
    assert len(longer["plan"].jobs) == 3 * 2


def test_rows_from_other_code_are_not_reused(tmp_path, monkeypatch):
    kw = dict(SMALL, scenarios=("hover_gusts",), controllers=("pid",), episodes=2, length_cap=0.5)
    first = B.run_bench(tmp_path, **kw, **QUICK)
    assert first["rows"][0]["code_id"] == B.code_fingerprint()
    assert B.run_bench(tmp_path, **kw, **QUICK)["plan"].jobs == []
    monkeypatch.setattr(B.results, "code_fingerprint", lambda: "edited-gains")  # e.g. a retuned controller
    logs = []
    again = B.run_bench(tmp_path, **kw, **dict(QUICK, log=logs.append))
    assert len(again["plan"].jobs) == 1 and len(again["rows"]) == 2
    assert any("other settings or code versions" in m for m in logs)


def test_episode_rows_are_complete_and_json_clean(tmp_path):
    res = B.run_bench(tmp_path, **dict(SMALL, scenarios=("waypoints",), controllers=("se3",), length_cap=6.0),
                      **QUICK)
    text = (tmp_path / B.RESULTS_FILE).read_text()
    assert "NaN" not in text and "Infinity" not in text
    row = res["rows"][0]
    m = row["metrics"]
    for key in ("position_rmse", "position_max", "attitude_rmse_deg", "attitude_cmd_rmse_deg", "effort", "saturation",
                "chatter", "success",
                "terminated", "termination", "waypoints_reached", "waypoints_total"):
        assert key in m, key
    assert m["waypoints_total"] == 5
    assert row["seed"] == get_scenario("waypoints").seed(row["episode"])
    assert row["timing"]["compute_us_per_step"] > 0
    assert row["versions"]["quad_gym"] and row["versions"]["bench"] == B.BENCH_VERSION
    assert {"scenario", "entrant", "kind", "seed", "episode", "scenario_id", "entrant_id"} <= set(row)


@pytest.mark.slow
def test_local_process_pool_gives_identical_rows(tmp_path):
    kw = dict(SMALL, scenarios=("hover_gusts", "hard"), length_cap=1.0)
    serial = B.run_bench(tmp_path / "w1", workers=1, **kw, **QUICK)
    pooled = B.run_bench(tmp_path / "w2", workers=2, **kw, **QUICK)
    assert _metrics_rows(serial["rows"]) == _metrics_rows(pooled["rows"])


@pytest.mark.slow
def test_ray_backend_gives_identical_rows(tmp_path):
    try:
        import ray
    except ImportError:  # not skipped: Ray is part of the 'test' extra
        pytest.fail("this test needs Ray: pip install 'quad_gym[test]' (or pip install ray)")
    kw = dict(SMALL, scenarios=("hover_gusts",), controllers=("agdi", "se3"), length_cap=1.0)
    local = B.run_bench(tmp_path / "local", **kw, **QUICK)
    try:
        via_ray = B.run_bench(tmp_path / "ray", backend="ray", workers=1, **kw, **QUICK)
    finally:
        if ray.is_initialized():
            ray.shutdown()
    assert _metrics_rows(via_ray["rows"]) == _metrics_rows(local["rows"])


# ---------------------------------------------------------------------------------------
# Learned policies
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_policies(tmp_path_factory):
    """Two PPO policies trained for 256 steps by train.train (from scratch, residual on AGDI)."""
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.config import TrainConfig
    from quad_gym.train.train import train

    root = tmp_path_factory.mktemp("policies")
    out = {}
    for name, residual in (("scratch", False), ("resid", True)):
        cfg = TrainConfig(algo="ppo", total_timesteps=256, num_envs=8, n_steps=32, batch_size=64, n_epochs=1,
                          eval_freq=0, checkpoint_freq=0, tensorboard=False, progress_bar=False, residual=residual,
                          output_dir=str(root), run_name=name, task="hover")
        out[name] = Path(train(cfg, overwrite=True))
    return out


@pytest.mark.slow
def test_exact_actor_matches_torch_and_is_batch_invariant(tiny_policies):
    from quad_gym.train.inference.actor import ExactActor, check_actor, extract_actor
    from quad_gym.train.inference.policy import load_policy

    for path in tiny_policies.values():
        pol = load_policy(path, torch_threads=1)
        spec = extract_actor(pol)
        assert spec is not None
        assert check_actor(spec, pol) < 1e-5
        actor = ExactActor(spec)
        obs = np.random.default_rng(0).normal(size=(37, pol.observation_size)).astype(np.float32)
        full = actor(obs)
        for i in (0, 5, 36):
            assert np.array_equal(actor(obs[i:i + 1])[0], full[i])
            assert np.array_equal(actor(obs[max(0, i - 2):i + 1])[-1], full[i])


def test_residual_harness_with_zero_actions_flies_exactly_agdi():
    from quad_gym.baselines.rollout import policy_rollout, rollout

    kw = get_scenario("hard").env_kwargs()
    kw["episode_length"] = 1.0
    seeds = [EVAL_SEED_BASE + 7, EVAL_SEED_BASE + 8]
    ref = rollout("agdi", num_envs=2, seed=seeds, **kw)
    res = policy_rollout(lambda obs: np.zeros((obs.shape[0], 4)), seeds, dict(kw, action_mode="residual"))
    # Same rows, same episode ends; the states agree to rounding (the controller's rotor
    # speeds pass through the rotors action map and back in the controller harness).
    np.testing.assert_array_equal(res.alive, ref.alive)
    np.testing.assert_array_equal(res.termination, ref.termination)
    np.testing.assert_allclose(res.measured, ref.measured, rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_array_equal(np.isnan(res.measured), np.isnan(ref.measured))
    np.testing.assert_allclose(res.omega_cmd, ref.omega_cmd, rtol=0, atol=1e-9, equal_nan=True)
    assert np.all(np.isnan(res.attitude_desired)) and np.all(np.isnan(res.attitude_command))


@pytest.mark.slow
def test_policies_run_next_to_controllers_and_a_broken_file_is_skipped(tiny_policies, tmp_path):
    broken_zip = tmp_path / "broken.zip"
    broken_zip.write_bytes(np.random.default_rng(0).bytes(4096))
    folder = tmp_path / "corrupt_policy"  # a policy folder whose weights file is random bytes
    folder.mkdir()
    (folder / "policy.safetensors").write_bytes(np.random.default_rng(1).bytes(4096))
    for f in ("config.json", "policy.json", "obs_norm.json"):
        (folder / f).write_text((tiny_policies["resid"] / f).read_text())
    policies = [(tiny_policies["scratch"], "scratch"), (tiny_policies["resid"] / "policy.safetensors", "resid"),
                (broken_zip, "broken"), (folder, "corrupt")]
    logs = []
    kw = dict(scenarios=("hover_gusts", "helix_paper"), controllers=("agdi",), episodes=2, chunk=2, length_cap=1.0)
    with pytest.raises(B.BrokenEntrantError, match="skip-broken"):  # requested but broken: an error by default
        B.run_bench(tmp_path / "out", policies=policies, **kw, **dict(QUICK, log=logs.append))
    logs.clear()
    res = B.run_bench(tmp_path / "out", policies=policies, skip_broken=True, **kw,
                      **dict(QUICK, log=logs.append, plots=True))
    plan = res["plan"]
    assert [e.name for e in plan.entrants] == ["agdi", "scratch", "resid"]
    assert [s[0] for s in plan.skipped] == ["broken", "corrupt"]
    assert str(broken_zip) in plan.skipped[0][2] and str(folder / "policy.safetensors") in plan.skipped[1][2]
    assert any("skipping policy 'broken'" in m for m in logs)
    rows = res["rows"]
    assert len(rows) == 2 * 3 * 2
    pol_rows = [r for r in rows if r["kind"] == "policy"]
    # Every entrant has an attitude error against the reference; only controllers command an attitude.
    assert pol_rows and all(r["metrics"]["attitude_cmd_rmse_deg"] is None for r in pol_rows)
    assert all(r["metrics"]["attitude_rmse_deg"] > 0 for r in rows)
    assert all(r["metrics"]["attitude_cmd_rmse_deg"] > 0 for r in rows if r["kind"] == "controller")
    assert "exact float64" in plan.entrants[1].detail
    report = (tmp_path / "out" / "report.md").read_text()
    assert "skipped" in report and "broken.zip" in report
    assert "skipped" in res["table"]
    csv = (tmp_path / "out" / "summary.csv").read_text()
    assert "broken" in csv and "skipped" in csv
    for name in ("paths_hover_gusts.png", "error_helix_paper.png", "bars_position_rmse.png", "bars_success.png"):
        assert (tmp_path / "out" / name).stat().st_size > 10_000, name
    assert all(f.exists() for f in res["plots"])
    # The residual policy starts from AGDI (zero-initialised output), so after 256 steps it is still close.
    agdi = {r["seed"]: r["metrics"]["position_rmse"] for r in rows if r["entrant"] == "agdi"}
    resid = {r["seed"]: r["metrics"]["position_rmse"] for r in rows if r["entrant"] == "resid"}
    assert all(math.isclose(agdi[s], resid[s], rel_tol=0.5, abs_tol=0.02) for s in agdi)
    # Policy results do not depend on chunking either.
    one = B.run_bench(tmp_path / "chunk1", policies=policies[:2], **dict(kw, chunk=1), **QUICK)
    assert _metrics_rows(one["rows"]) == _metrics_rows([r for r in rows if r["entrant"] in ("agdi", "scratch",
                                                                                            "resid")])


@pytest.mark.slow  # near the fast tier's 2 CPU-s guard on a fresh machine
def test_shipped_policies_are_discovered(tiny_policies, tmp_path):
    root = tmp_path / "policies"
    root.mkdir()
    (root / "empty").mkdir()  # no policy.safetensors: not a policy
    import shutil

    shutil.copytree(tiny_policies["resid"], root / "my_residual")
    found = B.discover_policies(root)
    assert [n for _, n in found] == ["my_residual"]
    plan = B.make_plan(["hover_gusts"], [], [], 1, EVAL_SEED_BASE, shipped=True, shipped_dir=root,
                       log=lambda m: None)
    assert [e.name for e in plan.entrants] == ["my_residual"]


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------
def test_cli_help_and_argument_errors(capsys):
    with pytest.raises(SystemExit) as e:
        B.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--controllers", "--policy", "--no-shipped", "--scenarios", "--episodes", "--seed", "--out",
                "--workers", "--backend", "--ray-address", "--full", "--resume", "--fresh"):
        assert opt in out, opt
    from quad_gym import cli

    with pytest.raises(SystemExit) as e:
        cli.main(["bench", "--help"])
    assert e.value.code == 0
    for bad in (["--controllers", "agdi,nope"], ["--scenarios", "nope"], ["--episodes", "0"], ["--seed", "5"]):
        with pytest.raises(SystemExit) as e:
            B.main(bad)
        assert e.value.code == 2
    assert B.parse_policy_arg("runs/x/model.zip:mine") == (Path("runs/x/model.zip"), "mine")
    assert B.parse_policy_arg("runs/ppo_a/model.zip") == (Path("runs/ppo_a/model.zip"), "ppo_a")
    assert B.parse_policy_arg("runs/ppo_a/best_model.zip")[1] == "ppo_a_best"
    assert B.parse_policy_arg("runs/ppo_a/policy.safetensors")[1] == "ppo_a"
    assert B.parse_policy_arg("runs/ppo_a/best_policy.safetensors")[1] == "ppo_a_best"
    assert B.parse_policy_arg("runs/ppo_a/checkpoints/last_policy.safetensors")[1] == "ppo_a_last"


def test_cli_end_to_end_stop_and_resume(tmp_path, capsys):
    args = ["--out", str(tmp_path), "--controllers", "gdi", "--no-shipped", "--scenarios", "hover_gusts,hard",
            "--episodes", "2", "--chunk", "1", "--episode-length", "1", "--no-plots", "--no-progress",
            "--workers", "1"]
    assert B.main(args + ["--stop-after", "1"]) == 3
    assert len(_file_rows(tmp_path)) == 1
    assert B.main(args) == 0
    out = capsys.readouterr().out
    assert "hover_gusts" in out and "gdi" in out and "4 episodes" in out
    assert len(_file_rows(tmp_path)) == 4
    assert (tmp_path / "report.md").exists() and (tmp_path / "summary.csv").exists()


def test_a_rates_policy_flies_with_the_rate_loop_it_was_trained_with(tmp_path):
    """``rate_gain`` / ``rate_limits`` are part of a policy's interface: the bench flies the
    policy through its training's rate loop, not the env defaults (the same weights behind
    the default loop fly differently)."""
    pytest.importorskip("stable_baselines3")
    import json
    import shutil

    from quad_gym.train.config import TrainConfig
    from quad_gym.train.train import train

    loop = {"rate_gain": [10.0, 10.0, 5.0], "rate_limits": [3.0, 3.0, 1.0]}
    cfg = TrainConfig(algo="ppo", total_timesteps=256, num_envs=8, n_steps=32, batch_size=64, n_epochs=1,
                      eval_freq=0, checkpoint_freq=0, tensorboard=False, progress_bar=False, action_mode="rates",
                      action_bias="hover", env_options=loop, output_dir=str(tmp_path), run_name="rates", task="hover")
    path = Path(train(cfg, overwrite=True))
    default_loop = tmp_path / "rates_default_loop"
    shutil.copytree(path, default_loop)
    conf = json.loads((default_loop / "config.json").read_text())
    conf["env_options"] = {}
    (default_loop / "config.json").write_text(json.dumps(conf))
    kw = dict(scenarios=("hover_gusts",), controllers=(), episodes=2, chunk=2, length_cap=1.0)
    res = B.run_bench(tmp_path / "out", policies=[(path, "trained_loop"), (default_loop, "default_loop")],
                      **kw, **QUICK)
    env = {name: info["policy_env"] for name, info in res["plan"].policy_info.items()}
    assert env["trained_loop"]["rate_gain"] == loop["rate_gain"]
    assert env["trained_loop"]["rate_limits"] == loop["rate_limits"]
    assert "rate_gain" not in env["default_loop"]
    rmse = {}
    for r in res["rows"]:
        rmse.setdefault(r["entrant"], []).append(r["metrics"]["position_rmse"])
    assert rmse["trained_loop"] != rmse["default_loop"]


def test_a_sets_runs_flown_as_one_job_give_each_runs_rows_bit_for_bit():
    """plan_jobs batches a set's runs into one job (bench.jobs.run_job: run-major columns, lag twins
    after): every row equals the row of that run flown alone, and the plan makes one job per chunk."""
    from quad_gym.bench.jobs import run_job
    from quad_gym.bench.plan import make_plan, plan_jobs

    plan = make_plan(["hover_gusts"], [], [], 2, EVAL_SEED_BASE, length_cap=0.6, log=lambda *a: None)
    plan.jobs = plan_jobs(plan, set())
    together = next(j for j in plan.jobs if j.entrants[0].name.startswith("ppo_residual_agdi."))
    assert len(together.entrants) == len(plan.sets["ppo_residual_agdi"]) >= 2
    assert together.episode_count == 2 * len(together.entrants)
    rows = run_job(dataclasses.replace(together, entrants=together.entrants[:2], actors=together.actors[:2]))["rows"]
    for j in range(2):
        alone = run_job(dataclasses.replace(together, entrants=together.entrants[j:j + 1],
                                            actors=together.actors[j:j + 1]))["rows"]
        mine = [r for r in rows if r["entrant"] == together.entrants[j].name]
        assert [r["metrics"] for r in mine] == [r["metrics"] for r in alone] and len(mine) == 2
    assert rows[0]["metrics"] != rows[2]["metrics"]  # two different policies on the same episode


def test_the_plan_starts_each_scenarios_longest_job_before_any_scenarios_second():
    """plan_jobs: on a cold cache two workers then compile different scenarios' kernels side by
    side; after those leaders the jobs stay longest first, and every job is planned once."""
    from quad_gym.bench.plan import make_plan, plan_jobs

    scenarios = ["helix_paper", "hover_gusts", "sensors_latency"]
    plan = make_plan(scenarios, ["agdi", "pid", "se3"], [], 4, EVAL_SEED_BASE, shipped=False, log=lambda *a: None)
    jobs = plan_jobs(plan, set())
    leaders = jobs[:len(scenarios)]
    assert sorted(j.scenario for j in leaders) == sorted(scenarios)
    for s in scenarios:  # each leader is its scenario's costliest job
        assert next(j for j in leaders if j.scenario == s).cost == max(j.cost for j in jobs if j.scenario == s)
    rest = [j.cost for j in jobs[len(scenarios):]]
    assert rest == sorted(rest, reverse=True)
    keys = {(j.scenario, j.entrants[0].name, j.episodes) for j in jobs}
    assert len(keys) == len(jobs) == sum(len(range(0, 4, plan.chunk)) for _ in scenarios for _ in range(3))

"""``quad-gym sweep``: grid or random search over TrainConfig fields x seeds with Ray Tune.

    quad-gym sweep --config base.json --grid residual_scale=[0.045,0.055] --grid chatter_penalty=[0.1,0.14] \\
        --seeds 2 --name residual_selection                      # 8 trials on this machine
    quad-gym sweep --preset hover-fast --uniform learning_rate=[3e-4,3e-3] --samples 6 --seeds 3
    quad-gym sweep ... --ray-address ray://head:10001 --connect-timeout 20   # the same trials on a cluster

Every trial is one :func:`train.train.train` run in an ordinary run folder
``<output>/<name>/<trial>/`` (``config.json``, ``evaluations.csv``, ``checkpoints/`` ...; the
trial name lists its swept values, e.g. ``chatter_penalty-0.1__residual_scale-0.055__seed-0``).
Ray Tune only schedules the trials (one CPU each) and collects what they report: the best
*validation* evaluation of the run (``select_by`` order: crash rate, then position RMSE, or
return). Test seeds are never touched by a sweep (train/README.md, "Honest selection").

Resumable: the same command again skips the trials whose run folder finished
(``run_info.json`` status ``completed`` / ``reached_stop_rmse``), continues the ones with a
checkpoint (``--resume`` semantics of ``quad-gym train``) and starts the rest; random search
draws the same values again (``--search-seed``). At the end ``<output>/<name>/sweep.csv``
holds one row per trial and ``sweep_summary.csv`` one row per setting with the IQM, mean,
min and max over its seeds of the validation RMSE.

Cluster: ``--ray-address`` (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``) connects to a
running cluster; a TCP check and the connection itself must answer within
``--connect-timeout`` seconds, else a one-line error (no hang). The nodes need this package
installed at the same version (``pip install -e .`` on each node, or a ``runtime_env``); run
folders are written on the node that runs the trial, so give ``--output`` a shared file
system path (train/README.md, "5-seed residual study on a cluster").
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import os
import re
import socket
import sys
import threading
from pathlib import Path

import numpy as np

from quad_gym import safe_io
from quad_gym.command_line import user_error
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.stats import iqm

from .config import _SAFE_NAME_RULE, TrainConfig, _is_safe_name, best_row, load_config
from .presets import preset
from .set_folder import run_seeds
from .train import train

__all__ = ["parse_space", "validate_space", "trial_name", "run_sweep", "main", "connect_ray"]

DONE_STATUSES = ("completed", "reached_stop_rmse")
FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}
# Fields a sweep may not vary: they decide where runs go, or are set by the sweep itself.
RESERVED = ("output_dir", "run_name", "seed")


def _parse_values(text: str, flag: str):
    if "=" not in text:
        raise ValueError(f"{flag} needs FIELD=VALUES, got {text!r}")
    field, _, raw = text.partition("=")
    field = field.strip()
    try:
        values = json.loads(raw)
    except json.JSONDecodeError:
        raise ValueError(f"{flag} {field}: VALUES must be a JSON list, got {raw!r}") from None
    if not isinstance(values, list) or not values:
        raise ValueError(f"{flag} {field}: VALUES must be a non-empty JSON list, got {raw!r}")
    return field, values


def parse_space(grid=(), choice=(), uniform=(), loguniform=()) -> dict:
    """``{field: ("grid" | "choice", [values]) | ("uniform" | "loguniform", [lo, hi])}`` from the flags."""
    space: dict = {}
    for kind, items in (("grid", grid), ("choice", choice), ("uniform", uniform), ("loguniform", loguniform)):
        for text in items:
            field, values = _parse_values(text, f"--{kind}")
            if field in space:
                raise ValueError(f"sweep space: field {field!r} given twice")
            if kind in ("uniform", "loguniform") and (len(values) != 2 or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in values) or values[0] >= values[1]
                    or (kind == "loguniform" and values[0] <= 0)):
                raise ValueError(f"--{kind} {field}: needs [lo, hi] numbers with lo < hi"
                                 f"{' and lo > 0' if kind == 'loguniform' else ''}, got {values}")
            space[field] = (kind, values)
    return space


def validate_space(base: TrainConfig, space: dict) -> None:
    """Every field a TrainConfig field, every value (range ends) valid on ``base``: else a
    one-line ``ValueError`` naming the field and the value."""
    for field, (_kind, values) in space.items():
        if field not in FIELDS:
            raise ValueError(f"sweep space: unknown TrainConfig field {field!r}")
        if field in RESERVED:
            raise ValueError(f"sweep space: field {field!r} cannot be swept (use --seeds for seeds)")
        for v in values:
            try:
                base.replace(**{field: v})
            except (ValueError, TypeError) as e:
                raise ValueError(f"sweep space: invalid value {field}={v!r} ({e})") from None


def _fmt(v) -> str:
    if isinstance(v, float):
        v = float(f"{v:.4g}")
    return re.sub(r"[^A-Za-z0-9._-]+", "_", json.dumps(v) if not isinstance(v, (int, float, str)) else str(v)).strip("_")


def trial_name(params: dict) -> str:
    """A run folder name from the swept values (sorted by field; a safe path component)."""
    return "__".join(f"{k}-{_fmt(params[k])}" for k in sorted(params)) or "base"


def _best_row(run_dir: Path, select_by: str, chatter_max: float | None = None) -> dict:
    f = run_dir / "evaluations.csv"
    if not f.exists():
        return {}
    text = safe_io.read_text(f, "evaluations file", safe_io.TEXT_MAX_BYTES)
    rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(text.splitlines())]
    if not rows:
        return {}

    b = best_row(rows, select_by, chatter_max)
    return {"val_position_rmse": b["position_rmse"], "val_crash_rate": b["crash_rate"], "val_return": b["mean_return"],
            "val_at_timesteps": int(b["timesteps"]), "val_evaluations": len(rows)}


def run_trial(params: dict, base: dict, sweep_dir: str) -> dict:
    """One trial: train (or resume, or skip a finished run) and return its validation numbers."""
    params = dict(params)
    cfg = TrainConfig.from_dict({**base, **params, "output_dir": sweep_dir, "run_name": trial_name(params)})
    run_dir = Path(sweep_dir) / cfg.name
    info_f = run_dir / "run_info.json"
    status = _status(info_f) if info_f.exists() else None
    if status not in DONE_STATUSES:
        resume = (safe_io.recover_folder(run_dir / "checkpoints") / "last.json").exists()
        train(cfg, resume=resume, overwrite=not resume)
        status = _status(info_f)
    return {"trial": cfg.name, "status": status, **_best_row(run_dir, cfg.select_by, cfg.select_chatter_max)}


def _warm_up(base: TrainConfig) -> None:
    """Compile (or load from numba's cache) every kernel the trials use, once, here: N workers
    compiling the same kernels at once waste N-1 compiles (and, niced by Ray, take minutes)."""
    for kw in base.env_kwargs_list() + [base.eval_env_kwargs()]:
        env = QuadAGDIVectorEnv(num_envs=2, **kw)
        env.reset(seed=0)
        env.step(np.zeros((2, 4), dtype=np.float32))
        env.close()


def _trainable_class():
    from ray import tune  # Ray (the ray extra): only for the Ray backend

    class SweepTrial(tune.Trainable):
        """One trial = one training run, in one ``step`` on the actor's main thread (a function
        trainable runs in a side thread of the worker, which SIGTERM handling cannot use)."""

        def setup(self, config):
            try:  # Ray starts workers niced; on a loaded machine a niced trial starves (no progress)
                os.setpriority(os.PRIO_PROCESS, 0, 0)
            except (OSError, AttributeError):
                pass  # not allowed (non-root): keep Ray's niceness
            self.params = {k: v for k, v in config.items() if not k.startswith("__")}
            self.base, self.dir = config["__base__"], config["__dir__"]

        def step(self):
            return {**run_trial(self.params, self.base, self.dir), "done": True}

        def save_checkpoint(self, checkpoint_dir):  # the run folder holds the checkpoints (resume: rerun)
            return None

        def load_checkpoint(self, checkpoint):
            pass

    return SweepTrial


def connect_ray(address: str | None, timeout: float, num_cpus: int | None, pythonpath: str):
    """``ray.init``: local (``address`` None), or a cluster that must answer within ``timeout`` s."""
    import ray  # Ray (the ray extra): only for the Ray backend

    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": {"PYTHONPATH": pythonpath}}
    if address in (None, "", "local"):
        ray.init(num_cpus=num_cpus, include_dashboard=False, runtime_env=runtime_env, log_to_driver=False)
        return True
    m = re.fullmatch(r"(?:ray://)?\[?([^\]/]+?)\]?:(\d+)", address)
    if m:  # a TCP check first: a host that drops packets would otherwise hang ray.init
        try:
            socket.create_connection((m.group(1), int(m.group(2))), timeout=timeout).close()
        except OSError as e:
            raise ConnectionError(f"--ray-address {address}: no Ray cluster answered within {timeout:g} s ({e})") from None
    elif address != "auto":
        raise ValueError(f"--ray-address {address!r}: expected 'auto', HOST:PORT or ray://HOST:PORT")
    err: list = []

    def init():
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
        except Exception as e:  # noqa: BLE001 - reported below
            err.append(e)

    t = threading.Thread(target=init, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        raise ConnectionError(f"--ray-address {address}: the Ray cluster did not connect within {timeout:g} s")
    if err:
        raise ConnectionError(f"--ray-address {address}: {type(err[0]).__name__}: {str(err[0]).splitlines()[0]}")
    return True


def _status(info_f: Path):
    info = safe_io.read_json(info_f, "run info file")
    return info.get("status") if isinstance(info, dict) else None


def check_sweep_target(base: TrainConfig, space: dict, name: str, output) -> None:
    """Before any trial: ``name`` is one plain folder name (the rule of ``train --name``), ``output``
    is not a file, and every trial evaluates (a sweep ranks trials by their validation evaluations)."""
    if not _is_safe_name(name):
        raise ValueError(f"--name {name!r}: the sweep folder must be one plain folder name inside --output "
                         f"({_SAFE_NAME_RULE})")
    if Path(output).exists() and not Path(output).is_dir():
        raise ValueError(f"--output {output} is a file, not a folder")
    evals = [base.eval_freq, *space.get("eval_freq", ("grid", []))[1]]  # the base and every swept value
    if any(not v for v in evals):
        raise ValueError("eval_freq=0: a sweep ranks its trials by their validation evaluations, so every trial "
                         "needs eval_freq > 0 (env steps between evaluations)")


def run_sweep(base: TrainConfig, space: dict, seeds: int = 1, samples: int = 1, name: str = "sweep",
              output: str = "runs/sweeps", ray_address: str | None = None, connect_timeout: float = 30.0,
              max_concurrent: int | None = None, search_seed: int = 0, verbose: int = 0) -> Path:
    """Run the sweep (see the module docstring); returns the sweep folder."""
    validate_space(base, space)
    check_sweep_target(base, space, name, output)  # before Ray is imported or anything is written
    from ray import tune  # Ray (the ray extra): only for the Ray backend
    from ray.tune.search.basic_variant import BasicVariantGenerator  # Ray (the ray extra): only for the Ray backend

    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"--samples must be an integer >= 1, got {samples!r}")
    seed_list = run_seeds(base, seeds)
    sweep_dir = (Path(output) / name).resolve()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    param_space: dict = {"seed": tune.grid_search(seed_list)}
    for field, (kind, values) in space.items():
        param_space[field] = {"grid": tune.grid_search, "choice": tune.choice}[kind](values) if kind in (
            "grid", "choice") else {"uniform": tune.uniform, "loguniform": tune.loguniform}[kind](*values)
    base_d = base.replace(output_dir=str(sweep_dir), run_name=None).to_dict()
    param_space["__base__"] = base_d
    param_space["__dir__"] = str(sweep_dir)
    safe_io.write_json(sweep_dir / "sweep.json",
                       {"base": base_d, "space": {k: list(v) for k, v in space.items()}, "seeds": seed_list,
                        "samples": samples, "search_seed": search_seed}, "sweep file", indent=2, sort_keys=True)
    root = str(Path(__file__).resolve().parents[1])
    if ray_address in (None, "", "local"):
        _warm_up(base)
    own = connect_ray(ray_address, connect_timeout, max_concurrent, root)
    try:
        tuner = tune.Tuner(
            tune.with_resources(_trainable_class(), {"cpu": 1}),
            param_space=param_space,
            tune_config=tune.TuneConfig(num_samples=samples,
                                        search_alg=BasicVariantGenerator(random_state=search_seed,
                                                                         max_concurrent=max_concurrent or 0),
                                        trial_dirname_creator=lambda t: "tune_" + t.trial_id),
            run_config=tune.RunConfig(name="tune", storage_path=str(sweep_dir), verbose=verbose,
                                      failure_config=tune.FailureConfig(max_failures=0)),
        )
        grid = tuner.fit()
    finally:
        if own:
            import ray  # Ray (the ray extra): only for the Ray backend

            ray.shutdown()
    rows = []
    for res in grid:
        if res.error is not None:
            print(f"trial failed: {res.error}", file=sys.stderr)
            continue
        cfg = {k: v for k, v in res.config.items() if not k.startswith("__")}
        rows.append({**cfg, **{k: res.metrics.get(k) for k in ("trial", "status", "val_position_rmse",
                                                              "val_crash_rate", "val_return", "val_at_timesteps")}})
    _write_tables(sweep_dir, rows, sorted(space))
    return sweep_dir


def _write_tables(sweep_dir: Path, rows: list[dict], fields: list[str]) -> None:
    rows = sorted(rows, key=lambda r: r.get("trial") or "")
    if not rows:
        return
    keys = list(rows[0])
    with safe_io.atomic_open(sweep_dir / "sweep.csv", "w", "sweep table", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(json.dumps(r.get(k)) for k in fields), []).append(r)
    with safe_io.atomic_open(sweep_dir / "sweep_summary.csv", "w", "sweep table", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields + ["seeds", "val_rmse_iqm", "val_rmse_mean", "val_rmse_min", "val_rmse_max",
                             "val_crash_rate_mean"])
        for key, rs in sorted(groups.items(), key=lambda kv: iqm([[r["val_position_rmse"] for r in kv[1]]])):
            v = [r["val_position_rmse"] for r in rs]
            w.writerow([json.loads(k) for k in key] + [len(rs), iqm([v]), sum(v) / len(v), min(v), max(v),
                                                      sum(r["val_crash_rate"] for r in rs) / len(rs)])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gym sweep", description="Grid or random search over TrainConfig fields x "
                                "seeds with Ray Tune; each trial is one training run (selection on validation seeds).")
    p.add_argument("--config", help="base config.json (default: TrainConfig defaults)")
    p.add_argument("--preset", help="base preset (train.presets), applied after --config")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a base field (JSON value)")
    p.add_argument("--grid", action="append", default=[], metavar="FIELD=[v,...]", help="every value (grid search)")
    p.add_argument("--choice", action="append", default=[], metavar="FIELD=[v,...]", help="one value drawn per sample")
    p.add_argument("--uniform", action="append", default=[], metavar="FIELD=[lo,hi]", help="drawn uniformly per sample")
    p.add_argument("--loguniform", action="append", default=[], metavar="FIELD=[lo,hi]", help="drawn log-uniformly")
    p.add_argument("--samples", type=int, default=1, help="random samples of the --choice/--uniform fields (default 1)")
    p.add_argument("--seeds", type=int, default=1, help="training runs per setting (train.set_folder.run_seeds; default 1)")
    p.add_argument("--name", default="sweep", help="sweep folder name under --output (default sweep)")
    p.add_argument("--output", default="runs/sweeps", help="parent folder of the sweep folder (default runs/sweeps)")
    p.add_argument("--ray-address", default=None, help="a running Ray cluster (auto, HOST:PORT, ray://HOST:PORT); "
                                                        "default: a local Ray on this machine")
    p.add_argument("--connect-timeout", type=float, default=30.0, help="seconds a --ray-address has to answer")
    p.add_argument("--max-concurrent", type=int, default=None, help="trials at once (local default: the CPU count)")
    p.add_argument("--search-seed", type=int, default=0, help="seed of the random search (same seed, same samples)")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error instead of one line")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        base = load_config(args.config).to_dict() if args.config else {}
        if args.preset:
            base.update(preset(args.preset))
        for item in args.set:
            if "=" not in item:
                raise ValueError(f"--set needs FIELD=VALUE, got {item!r}")
            k, v = item.split("=", 1)
            try:
                base[k.strip()] = json.loads(v)
            except json.JSONDecodeError:
                base[k.strip()] = v
        base.setdefault("progress_bar", False)
        cfg = TrainConfig.from_dict(base)
        space = parse_space(args.grid, args.choice, args.uniform, args.loguniform)
        if not space and args.seeds == 1:
            raise ValueError("nothing to sweep: give a search space (--grid, --choice, --uniform, --loguniform) "
                             "or --seeds N > 1")
        validate_space(cfg, space)
        if args.max_concurrent is not None and args.max_concurrent < 1:
            raise ValueError(f"--max-concurrent must be an integer >= 1, got {args.max_concurrent}")
        out = run_sweep(cfg, space, seeds=args.seeds, samples=args.samples, name=args.name, output=args.output,
                        ray_address=args.ray_address, connect_timeout=args.connect_timeout,
                        max_concurrent=args.max_concurrent, search_seed=args.search_seed)
    except (ValueError, FileNotFoundError, ConnectionError) as e:
        return user_error(f"quad-gym sweep: error: {e}", args.debug)
    except ImportError as e:
        return user_error(f"quad-gym sweep: error: Ray Tune is missing: pip install 'quad_gym[ray]' ({e})", args.debug)
    print(f"sweep results in {out} (sweep.csv, sweep_summary.csv)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

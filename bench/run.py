"""``run_bench``: plan a benchmark run, fly the missing jobs on a backend, store and report them."""

from __future__ import annotations

import time
from pathlib import Path

from quad_gym import safe_io
from quad_gym.flyable import FLYABLE
from quad_gym.baselines.rollout import controller_names

from .targets import check_against_plan
from .aggregate import groups
from . import targets as T
from .jobs import run_job
from .progress import JobProgress
from .plan import DEFAULT_CHUNK, DEFAULT_EPISODES, make_plan, plan_jobs
from .plots import make_plots  # matplotlib is imported inside, only when plotting
from .results import (RESULTS_FILE, TRACES_FILE, JsonlWriter, ReadStats, exclusive_output, git_commit, read_rows,
                      read_traces, row_key)
from .scenarios import DEFAULT_SCENARIOS, EVAL_SEED_BASE
from . import report as R
from .aggregate import write_aggregates
from .backends import make_backend

__all__ = ["run_bench", "StopRun", "BrokenEntrantError"]


class StopRun(Exception):
    """Raised by ``run_bench(stop_after=k)`` after k jobs were written (a simulated interruption)."""


class BrokenEntrantError(RuntimeError):
    """A requested policy cannot be loaded (and ``skip_broken`` was not given), or nothing is left to run."""


@exclusive_output  # one process at a time per output folder (bench.results.OutputLock)
def run_bench(out, scenarios=DEFAULT_SCENARIOS, controllers=None, policies=(), shipped=True,
              episodes=DEFAULT_EPISODES, base=EVAL_SEED_BASE, full=False, length_cap=None, chunk=DEFAULT_CHUNK,
              backend="local", workers=1, ray_address=None, resume=True, stop_after=None, progress=True,
              report=True, plots=True, command=None, log=print, shipped_dir=None, trust_pickle=False,
              skip_broken=False, checkpoint="final", targets=None, allow_imports=(), job_lines=False,
              exported=(), flyable=FLYABLE) -> dict:
    """Run the benchmark into ``out``; returns ``{"plan", "rows", "summary", "errors", "table", "aggregate", ...}``.

    ``controllers``: registered names (None: every registered controller).
    ``policies``: ``[(path, name), ...]``. ``backend``: "local" (``workers`` processes, 1 =
    this process) or "ray". ``stop_after=k`` raises :class:`StopRun` after ``k`` jobs were
    written (a simulated interruption: rerun with ``resume=True`` to finish). A policy that
    cannot be loaded raises :class:`BrokenEntrantError` unless ``skip_broken`` (then it is
    reported as skipped). ``checkpoint="best"`` / ``"selected"``: the run folders in ``policies`` fly
    that policy (:func:`bench.plan.run_checkpoint`), not their final one. ``targets``: a
    :class:`bench.targets.Targets` checked against the plan before any episode flies and evaluated
    after (``result["targets"]``, one row per entrant and target; ``targets.txt``). ``progress``: a live bar,
    ``job_lines``: one ``log`` line per finished job (:mod:`bench.progress`). Lines of ``results.jsonl`` that
    are unreadable, mistyped or fail their checksum are skipped, counted and flown again; valid rows are always
    kept. ``allow_imports``: modules a policy's config may name as its reference controller (files name
    registered controllers only otherwise; ``--allow-import``). ``flyable``: the bounds of the flyable
    verdict (:class:`quad_gym.flyable.FlyableThresholds`; ``--flyable``)."""
    out = Path(out)
    results_path, traces_path = out / RESULTS_FILE, out / TRACES_FILE
    if not resume:
        for p in [results_path, traces_path] + sorted(out.glob("*.png")):
            p.unlink(missing_ok=True)
    t_start = time.perf_counter()
    if controllers is None:
        controllers = controller_names()
    plan = make_plan(scenarios, controllers, policies, episodes, base, full, length_cap, chunk, shipped, log,
                     shipped_dir, trust_pickle, checkpoint, allow_imports, exported=exported)
    t_plan = time.perf_counter() - t_start
    if plan.skipped and not skip_broken:
        raise BrokenEntrantError("; ".join(f"cannot load policy {n!r}: {r.splitlines()[0]}" for n, _, r in plan.skipped)
                                 + " (pass --skip-broken to run without it)")
    if not plan.entrants:
        raise BrokenEntrantError("nothing to run: no controller or policy entrant is left")
    if targets is not None:

        check_against_plan(targets, plan, groups(plan))  # a bad file fails before any episode flies
    read_stats = ReadStats()
    stored = [row_key(r) for r in read_rows(results_path, read_stats)]
    if read_stats.skipped:
        log(f"quad-gym bench: skipped {read_stats.describe()} of {results_path}; their episodes are flown again "
            "(every valid row is kept)")
    done = set(stored) & plan.expected
    stale = len(stored) - sum(k in plan.expected for k in stored)
    if stale:
        log(f"quad-gym bench: {stale} rows of {results_path} are from other settings or code versions "
            "(ignored; --fresh discards them)")
    plan.jobs = plan_jobs(plan, done)
    n_eps = sum(j.episode_count for j in plan.jobs)
    if done:
        log(f"quad-gym bench: resuming: {len(done)} of {len(plan.expected)} episodes already in {results_path}")
    errors = []
    if plan.jobs:
        commit = git_commit()
        be = _make_backend(backend, workers, ray_address)
        where = f"local, {be.workers} worker{'s' if be.workers > 1 else ''}" if be.name == "local" else "ray"
        log(f"quad-gym bench: {len(plan.jobs)} jobs, {n_eps} episodes ({len(plan.entrants)} entrants x "
            f"{len(plan.scenarios)} scenarios), backend {where}")
        writer, twriter = JsonlWriter(results_path), JsonlWriter(traces_path)
        bar = JobProgress(plan.jobs, bar=progress, lines=job_lines, log=log)
        finished = 0
        results = be.run(plan.jobs, run_job)
        try:
            for job, result, err in results:
                if err is not None:
                    first = err.splitlines()[0]
                    log(f"quad-gym bench: job {job.scenario}/{job.label} (episodes {job.episodes[0]}.."
                        f"{job.episodes[-1]}) failed: {first}")
                    errors.extend({"scenario": job.scenario, "entrant": e.name, "error": err} for e in job.entrants)
                else:
                    for row in result["rows"]:
                        row["versions"] = dict(row["versions"], git=commit)
                        row["code_id"] = plan.code_id
                    for tr in result["traces"]:
                        tr["code_id"] = plan.code_id
                    twriter.write(result["traces"])  # traces first: a row implies its trace
                    writer.write(result["rows"])
                finished += 1
                bar.update(job, ok=err is None)
                if stop_after is not None and finished >= stop_after:
                    raise StopRun(f"stopped after {finished} of {len(plan.jobs)} jobs")
        finally:
            results.close()  # stops the backend's pending jobs when interrupted
            bar.close()
            writer.close()
            twriter.close()
            if hasattr(be, "shutdown"):
                be.shutdown()
    uniq = {}
    for r in read_rows(results_path):
        if row_key(r) in plan.expected:
            uniq.setdefault(row_key(r), r)  # a key written twice (two runs racing) counts once
    rows = sorted(uniq.values(), key=lambda r: (plan.scenarios.index(r["scenario"]), r["entrant"], r["seed"]))
    t_jobs = time.perf_counter() - t_start - t_plan

    summary = R.aggregate(rows, plan, flyable)
    table = R.format_table(summary, plan)
    safe_io.write_text(out / "table.txt", table + "\n", "bench table")
    R.write_summary_csv(out / "summary.csv", summary, plan)
    result = {"plan": plan, "rows": rows, "summary": summary, "errors": errors, "table": table, "out": out,
              "plots": [], "phases": {"plan_s": t_plan, "jobs_s": t_jobs}}

    # the profile plots are drawn with the report's, in its plot processes
    agg = write_aggregates(out, rows, plan, plots=False, flyable=flyable)
    result["aggregate"], result["aggregate_table"], result["aggregate_plots"] = agg["aggregate"], agg["table"], agg["plots"]
    if targets is not None:

        grp = groups(plan)
        result["targets"] = T.evaluate(targets, agg["aggregate"], grp, T.learned_groups(plan, grp))
        result["targets_table"] = T.format_targets(targets, result["targets"])
        T.write_targets(out, result["targets_table"])
    if report:
        seen, traces = set(), []
        for t in read_traces(traces_path):  # one trace per row (a resumed job may have written one twice)
            k = row_key(t)
            if k in uniq and k not in seen:
                seen.add(k)
                traces.append(t)
        result["plots"] = R.write_report(out, summary, plan, traces, errors=errors, plots=plots, command=command,
                                         phases=result["phases"], progress=progress, make_plots=make_plots,
                                         rows=rows, workers=workers if backend == "local" else 1,
                                         aggregate=agg["aggregate"])
        result["aggregate_plots"] = [f for f in result["plots"] if f.name.startswith("profile_")]
    result["wall_s"] = time.perf_counter() - t_start
    return result


def _make_backend(name, workers, address):
    return make_backend(name, workers, address)

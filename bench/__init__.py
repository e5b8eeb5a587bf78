"""``quad-gym bench``: AGDI, the baseline controllers and learned policies on one scenario suite.

    quad-gym bench                                   # everything, quick suite: 4 episodes each (about a minute)
    quad-gym bench --suite full                      # the README tables' protocol: 32 episodes each
    quad-gym bench --episodes 64 --full              # more episodes, the paper's 100 s helix
    quad-gym bench --policy runs/ppo_x/best_policy.safetensors:mine --no-shipped --controllers agdi
    quad-gym bench --backend ray --ray-address auto  # the same jobs on a Ray cluster

What runs
---------

*Entrants*: the controllers (``--controllers``, default ``agdi,gdi,pid,se3``, flown by
:func:`baselines.rollout.rollout`), every shipped policy under ``train/policies/<name>/``
(``--no-shipped`` leaves them out) and any ``--policy PATH[:NAME]`` (a policy folder or a
model ``.zip``, see :func:`train.inference.policy.load_policy`). A policy flies in its own action
mode (a residual policy on top of its reference controller, AGDI) with deterministic
actions and its frozen observation normalisation. The env's interface settings
(``action_mode``, ``residual_scale``, ``reference_controller``, ``control_rate``,
``physics_rate``) come from the policy's training config; everything else (task, wind,
randomization, episode length, termination limits) from the scenario, the same for every
entrant. A policy that cannot be loaded (corrupt, missing, incompatible file) is an error
naming the file and the reason (exit 1), unless ``--skip-broken`` reports it as skipped
and runs the rest. Loading a policy never runs code from its files (safetensors + JSON);
a legacy stable-baselines3 ``.zip`` (a pickle) loads only with ``--trust-pickle``.

Policies are evaluated through an exact float64 re-implementation of their MLP actor
(:func:`train.inference.actor.extract_actor`, checked against the torch forward pass to 1e-4 at load time),
computed row by row: a row's action does not depend on the batch around it, so results
do not depend on chunking, and the workers need neither torch nor stable-baselines3.
Architectures it does not recognise fall back to torch in fixed, zero-padded batches of
``POLICY_BATCH`` rows (the entrant's details say which).

*Scenarios*: :mod:`bench.scenarios` (``--scenarios``, default all nine).

*Work unit*: one job = one (scenario, entrant, chunk of up to ``--chunk`` seeds) whose
episodes run together as one batched ``QuadAGDIVectorEnv`` (``num_envs`` = chunk size), beside
their lag twins (the flyable verdict's lag check). A policy set's runs that share one policy
interface share their jobs: the runs' episodes fly in one batch, each run's rows through its own
actor (``RoutedActor``), so the per-step Python work is paid once for the set.
Episode ``e`` of a scenario always has seed ``base + offset + e`` and the vector env is
bit-identical to single envs, so the numbers do not depend on chunking, on which runs fly
together, ``--workers``, the backend, or on resuming.

Outputs (``--out``, default ``results/bench``)
---------------------------------------------

* ``results.jsonl``: one JSON object per episode, appended and flushed as each job
  finishes: ``scenario``, ``entrant``, ``kind``, ``episode``, ``seed``, ``scenario_id`` /
  ``entrant_id`` (fingerprints of the scenario definition and of the policy files),
  ``metrics`` (deterministic: the same command gives the same numbers), ``timing``
  (wall-clock measurements: vary from run to run, never compared), ``versions``.
  NaN is written as ``null``.
* ``traces.jsonl``: per episode, the position error at 10 Hz, and for episode 0 of each
  scenario the path and reference at 20 Hz (for the plots).
* ``summary.csv``: per (scenario, entrant), the mean and 95 % bootstrap CI
  (:func:`quad_gym.stats.bootstrap_ci`, seed 0, over episodes ordered by seed) of every
  metric; the ``timing_*`` columns are measurements, not deterministic.
* ``table.txt`` (the table printed at the end), ``report.md`` and its PNG plots.

Resume: by default rows already in ``results.jsonl`` for the same (scenario definition,
entrant, seed) are kept and only missing episodes are flown (``--fresh`` starts over).
Every line carries a checksum; a line that is not UTF-8, not JSON, has wrong field types
or fails its checksum is skipped, counted in a message and its episode flown again
(:mod:`bench.results`). An interrupted run (Ctrl-C, SIGTERM, a crash, a full disk,
``--stop-after``) loses at most the jobs in flight; the pool's workers exit with the
run, even when it is SIGKILLed. One run at a time per ``--out`` (a lock file).

Metrics per episode (definitions in :mod:`quad_gym.metrics`): position RMSE and max error
over the window ``t >= skip``; attitude RMSE (geodesic angle to the attitude the
reference implies by differential flatness, every entrant) and commanded-attitude RMSE
(against what each controller's inner loop was commanded; learned policies command
none: NaN, shown as "—");
success (no termination, max error <= the scenario's bound and, for ``waypoints``, every
waypoint reached); control effort (mean of (omega / omega_hover)^2 with the plant's own
hover speed, so 1 = hover thrust); saturation (fraction of steps with a rotor command at a
limit); chatter (mean |omega(t) - omega(t - dt)|, rad/s); compute time per control step
per env (controller call, or policy normalisation + forward pass, plus the reference
controller for residual policies; microseconds, wall clock).

Modules: :mod:`bench.cli` (command line), :mod:`bench.run` (``run_bench``),
:mod:`bench.plan` (entrants, jobs to fly), :mod:`bench.jobs` (one job: episodes -> rows),
:mod:`bench.results` (the JSON-lines store and code fingerprint), :mod:`bench.scenarios`,
:mod:`bench.report` (aggregates, table, CSV, ``report.md`` with its termination causes),
:mod:`bench.targets` (``--targets FILE``: bounds on ratios to AGDI, ``targets.txt``), :mod:`bench.plots`,
:mod:`bench.backends` (local processes, Ray).
"""

from .cli import build_parser, main
from .jobs import Entrant, Job, run_job
from .plan import BenchPlan, discover_policies, make_plan, parse_policy_arg, plan_jobs
from .results import BENCH_VERSION, RESULTS_FILE, TRACES_FILE, code_fingerprint, read_jsonl
from .run import BrokenEntrantError, StopRun, run_bench

__all__ = ["Entrant", "Job", "run_job", "run_bench", "BrokenEntrantError", "main", "build_parser", "discover_policies", "make_plan",
           "plan_jobs", "parse_policy_arg", "BenchPlan", "StopRun", "BENCH_VERSION",
           "RESULTS_FILE", "TRACES_FILE", "code_fingerprint", "read_jsonl"]

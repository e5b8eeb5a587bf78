"""Every file name of a run folder, a policy set and a shipped policy, declared once.

A run folder (``quad-gym train``)::

    config.json            TrainConfig of the run (train.config)
    run_info.json          status, steps, timings
    stages.jsonl           the finished stages of a resumed or warm-started run, one JSON line each
    evaluations.csv        one row per validation evaluation
    policy.safetensors     final weights; policy.json the architecture, obs_norm.json the frozen normalisation
    best_policy.*          the validation-best policy (TrainConfig.select_by)
    selected_policy.*      the policy `quad-gym select` chose on the bench scenarios (selection.json says why)
    evaluated/             one policy per validation evaluation (keep_evaluated_policies)
    checkpoints/           last.json, last_policy/state/replay_buffer.safetensors: what resumes a run
    .quad_gym_run          the marker that lets --overwrite delete the folder

A set folder holds ``set.json`` and one run folder per seed. Like ``quad_gym/envs/layout.py`` for
arrays: pure data, importable from every layer that reads or writes these folders.
"""

from pathlib import Path

#: The shipped policies (package data of quad_gym.train): train/policies/<name>/.
SHIPPED_DIR = Path(__file__).resolve().parent / "policies"

CONFIG_FILE = "config.json"
RUN_INFO_FILE = "run_info.json"
STAGES_FILE = "stages.jsonl"
EVALUATIONS_FILE = "evaluations.csv"
SELECTION_FILE = "selection.json"
SET_FILE = "set.json"
RUN_MARKER = ".quad_gym_run"

# A saved policy: weights (safetensors), architecture and normalisation (JSON), optionally behind a prefix.
WEIGHTS_FILE = "policy.safetensors"
ARCH_FILE = "policy.json"
NORM_FILE = "obs_norm.json"
POLICY_FILES = (WEIGHTS_FILE, ARCH_FILE, NORM_FILE)
BEST_PREFIX = "best_"
SELECTED_PREFIX = "selected_"
LEGACY_MODEL_FILE = "model.zip"
LEGACY_VECNORM_FILE = "vecnormalize.pkl"

EVALUATED_DIR = "evaluated"
EVALUATED_STEP_PREFIX = "step_"

CHECKPOINTS_DIR = "checkpoints"
CHECKPOINT_INFO = "last.json"
CHECKPOINT_POLICY = "last_policy.safetensors"
CHECKPOINT_STATE = "last_state.safetensors"
CHECKPOINT_BUFFER = "last_replay_buffer.safetensors"
LEGACY_CHECKPOINT = "last.zip"


def evaluated_prefix(timesteps: int) -> str:
    """``step_<timesteps, 10 digits>_``: the policies kept per evaluation sort by step as text."""
    return f"{EVALUATED_STEP_PREFIX}{int(timesteps):010d}_"

"""Gymnasium environments: the single env and its natively batched twin, and their IDs.

``register_envs`` (run by ``import quad_gym``) registers, as Gymnasium's own envs and
PyFlyt do, one ID per task beside the general ``QuadAGDI-v0``:

=========================== ========= ==================================
ID                          task      ``max_episode_steps`` (100 Hz)
=========================== ========= ==================================
``QuadAGDI-v0``             any       None (the env truncates itself at ``episode_length``)
``QuadAGDI-Hover-v0``       hover     1000 (10 s)
``QuadAGDI-Waypoints-v0``   waypoints 3175 (31.75 s)
``QuadAGDI-Helix-v0``       helix     10000 (100 s)
``QuadAGDI-Random-v0``      random    2000 (20 s)
=========================== ========= ==================================

A per-task ID has every other default of ``QuadAGDI-v0`` (paper wind, -10 % parameters)
and takes the same keywords; ``task=`` another task is a ``ValueError`` naming the ID.
Its spec's ``max_episode_steps`` is the task's default length at the default control
rate, so ``gym.make`` adds a ``TimeLimit`` that ends an episode at the same step as the
env's own truncation and the wrappers that read the spec (``TimeAwareObservation``) work.
With another ``episode_length`` or ``control_rate``, pass the matching
``max_episode_steps`` to ``gym.make`` (``-1``: no ``TimeLimit``, the env still truncates).

The true plant parameters of an episode are ``info["params_true"]`` in both envs (at reset;
the vector env masks it with ``"_params_true"``); the single env's ``params`` is a deprecated
alias (:mod:`quad_gym.envs.info`).

skrl: its Gymnasium vector wrapper treats every step as a transition, so on the vector env's
default ``NextStep`` autoreset it also counts the reset step that follows an episode's end and
logs a 100-step episode as 101 steps. Make the vector env with
``autoreset_mode="SameStep"`` for skrl (its episode lengths and returns are then the env's).

The env classes are imported on first use, so that the low-level modules (``layout``,
used by ``quad_gym.tasks`` and ``quad_gym.wind``) import without the envs.
"""

__all__ = ["QuadAGDIEnv", "QuadAGDIVectorEnv", "TASK_IDS", "register_envs"]

#: Per-task env IDs: ID -> task name (the classes are in :mod:`quad_gym.envs.task_ids`).
TASK_IDS = {"QuadAGDI-Hover-v0": "hover", "QuadAGDI-Waypoints-v0": "waypoints", "QuadAGDI-Helix-v0": "helix",
            "QuadAGDI-Random-v0": "random"}

#: The control rate the per-task specs' ``max_episode_steps`` assume (the envs' default).
DEFAULT_CONTROL_RATE = 100


def register_envs() -> None:
    """Register ``QuadAGDI-v0`` and the per-task IDs of :data:`TASK_IDS` (idempotent)."""
    from gymnasium.envs.registration import register, registry

    from ..tasks import make_task

    if "QuadAGDI-v0" not in registry:
        register(id="QuadAGDI-v0", entry_point="quad_gym.envs.quad_env:QuadAGDIEnv",
                 vector_entry_point="quad_gym.envs.vector_env:QuadAGDIVectorEnv")
    for env_id, task in TASK_IDS.items():
        if env_id in registry:
            continue
        cls = task.capitalize()
        register(id=env_id, entry_point=f"quad_gym.envs.task_ids:QuadAGDI{cls}Env",
                 vector_entry_point=f"quad_gym.envs.task_ids:QuadAGDI{cls}VectorEnv", kwargs={"task": task},
                 max_episode_steps=int(round(make_task(task).duration * DEFAULT_CONTROL_RATE)))


def __getattr__(name):
    if name == "QuadAGDIEnv":
        from .quad_env import QuadAGDIEnv

        return QuadAGDIEnv
    if name == "QuadAGDIVectorEnv":
        from .vector_env import QuadAGDIVectorEnv

        return QuadAGDIVectorEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

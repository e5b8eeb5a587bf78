"""Gymnasium environments: the single env and its natively batched twin.

The env classes are imported on first use, so that the low-level modules (``layout``,
used by ``quad_gym.tasks`` and ``quad_gym.wind``) import without the envs.
"""

__all__ = ["QuadAGDIEnv", "QuadAGDIVectorEnv"]


def __getattr__(name):
    if name == "QuadAGDIEnv":
        from .quad_env import QuadAGDIEnv

        return QuadAGDIEnv
    if name == "QuadAGDIVectorEnv":
        from .vector_env import QuadAGDIVectorEnv

        return QuadAGDIVectorEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

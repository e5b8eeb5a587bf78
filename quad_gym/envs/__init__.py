"""Gymnasium environments: the single env and its natively batched twin."""

from .quad_env import QuadAGDIEnv

__all__ = ["QuadAGDIEnv"]

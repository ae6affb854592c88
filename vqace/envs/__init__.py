"""MuJoCo tasks of the paper as batched TorchRL environments: ``make_env(name, num_envs=N, ...)``."""

# (vqace/__init__.py loads triton, where installed, before MuJoCo can load libOSMesa: see the note there.)
from vqace.envs.base import HandEnv, Physics, ResetSample  # noqa: E402
from vqace.envs.registry import TASKS, available_tasks, make_env  # noqa: E402
from vqace.envs.transforms import ChunkedActionTransform, PlainActionTransform, StableVecNorm  # noqa: E402

__all__ = ["ChunkedActionTransform", "HandEnv", "Physics", "PlainActionTransform", "ResetSample", "StableVecNorm",
           "TASKS", "available_tasks", "make_env"]

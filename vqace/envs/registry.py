"""The task registry: ``make_env(name, ...)`` builds any of the four tasks; task modules are imported on first use."""

from __future__ import annotations

import importlib
from pathlib import Path

import torch

from vqace.errors import InputError

#: task name -> "module:Class". Modules are imported lazily, so a task whose module is missing only fails when asked.
TASKS: dict[str, str] = {
    "ball_rolling": "vqace.envs.tasks.ball_rolling:BallRolling",
    "object_picking": "vqace.envs.tasks.object_picking:ObjectPicking",
    "cube_reorientation": "vqace.envs.tasks.cube_reorientation:CubeReorientation",
    "cube_stacking": "vqace.envs.tasks.cube_stacking:CubeStacking",
}


def registered_name(module: str) -> str:
    """The registry name of the task defined in ``module`` (a task class sets ``NAME = registered_name(__name__)``,
    so the names are spelled only in :data:`TASKS`)."""
    for name, target in TASKS.items():
        if target.split(":")[0] == module:
            return name
    raise KeyError(f"{module} defines no registered task")


def task_class(name: str) -> type:
    """The env class registered as ``name``.

    Raises:
        InputError: unknown name, or its module is not available.
    """
    if name not in TASKS:
        raise InputError(f"task: unknown task {name!r}; expected one of {sorted(TASKS)}")
    module_name, cls_name = TASKS[name].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise InputError(f"task: {name!r} is registered but its module {module_name} is not available") from None
    return getattr(module, cls_name)


def available_tasks() -> list[str]:
    """Names of the registered tasks whose modules import."""
    out = []
    for name in TASKS:
        try:
            task_class(name)
        except InputError:
            continue
        out.append(name)
    return out


def make_env(
    name: str,
    num_envs: int = 1,
    seed: int | None = None,
    hand_model: str | Path | None = None,
    device: str | torch.device = "cpu",
    **kwargs,
):
    """Build task ``name`` as a TorchRL env with ``batch_size=[num_envs]``.

    Args:
        name: a key of :data:`TASKS` (the one place the task names are spelled).
        num_envs: N, simulations stepped together in C threads.
        seed: seed of the reset / goal distribution.
        hand_model: a hand MJCF path (``None``: the project's model).
        device: torch device of the tensors.
        **kwargs: task / base options (``control_hz``, ``frame_skip``, ``max_episode_steps``, ``nthread``,
            ``cost_weights``, ``timestep``, ``emit_state``, ...; see :class:`vqace.envs.base.HandEnv`).

    Returns:
        The env, a :class:`vqace.envs.base.HandEnv`.
    """
    cls = task_class(name)
    env = cls(num_envs=num_envs, seed=seed, hand_model=hand_model, device=device, **kwargs)
    if seed is not None:
        env.set_seed(seed)
    return env

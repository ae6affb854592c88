"""Every position target an env's action spec allows must be reachable: the actuated joint's range covers it.

(Guards against angles read in the wrong unit: MjSpec's compiler defaults to degrees.)
"""

import mujoco
import numpy as np
import pytest

import vqace.envs  # noqa: F401  (imports before mujoco's GL context, see vqace/envs/__init__.py)
from vqace.envs import make_env
from vqace.envs.registry import TASKS as REGISTERED

TASKS = sorted(REGISTERED)


@pytest.mark.parametrize("task", TASKS)
def test_actuated_joint_ranges_cover_ctrlranges(task):
    env = make_env(task, num_envs=1, seed=0)
    m = env.model
    for a in range(m.nu):
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        j = m.actuator_trnid[a, 0]
        if not m.jnt_limited[j]:
            continue
        lo, hi = m.actuator_ctrlrange[a]
        jlo, jhi = m.jnt_range[j]
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        assert jlo <= lo + 1e-6 and hi - 1e-6 <= jhi, f"{task}: {name} ctrlrange {lo, hi} outside joint range {jlo, jhi}"
    assert np.all(np.isfinite(m.jnt_range))

"""The env base class through the ball_rolling task: specs, stepping, partial resets, state, compatibility."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv, TransformedEnv, check_env_specs
from torchrl.envs.transforms import RewardSum, StepCounter

from vqace import keys as K
from vqace.envs import HandEnv, make_env
from vqace.envs.registry import TASKS, task_class
from vqace.errors import CompatibilityError, InputError
from vqace.hand import joints as J


@pytest.fixture(scope="module")
def env():
    e = make_env("ball_rolling", num_envs=4, seed=0)
    yield e
    e.close()


def test_make_env_batch_and_action_spec(env):
    assert isinstance(env, HandEnv)  # not wrapped in a FrameSkipTransform: the substeps are the env's own
    assert env.batch_size == torch.Size([4])
    assert env.frame_skip == 10 and env.dt == pytest.approx(0.02)
    names = [env.model.actuator(i).name for i in range(env.model.nu)]
    assert names[: J.NUM_JOINTS] == list(J.JOINT_NAMES)
    assert names[J.NUM_JOINTS :] == ["wrist_roll", "wrist_pitch", "wrist_yaw"]
    spec = env.action_spec
    assert spec.shape == (4, 14)
    np.testing.assert_allclose(spec.space.low[0, :11].numpy(), J.CTRL_LOW, atol=1e-6)
    np.testing.assert_allclose(spec.space.high[0, :11].numpy(), J.CTRL_HIGH, atol=1e-6)


def test_check_env_specs_plain_transformed_serial(env):
    check_env_specs(env, seed=0)
    check_env_specs(TransformedEnv(make_env("ball_rolling", num_envs=2, seed=1), StepCounter()), seed=0)
    serial = SerialEnv(2, lambda: make_env("ball_rolling", num_envs=2, seed=2))
    try:
        check_env_specs(serial, seed=0)
        assert serial.batch_size == torch.Size([2, 2])
    finally:
        serial.close()


def test_control_rate_sets_frame_skip():
    e = make_env("ball_rolling", num_envs=1, control_hz=25.0)
    assert e.frame_skip == 20
    with pytest.raises(InputError, match="control_hz"):
        make_env("ball_rolling", num_envs=1, control_hz=33.0)


def test_observation_is_physics(env):
    td = env.reset()
    q = env.qpos[:, env._act_qposadr[:11]]
    np.testing.assert_allclose(td[K.HAND_QPOS].numpy(), q, atol=1e-6)
    np.testing.assert_allclose(td[K.OBJECT_POS].numpy(), env.qpos[:, env._obj_qadr : env._obj_qadr + 3], atol=1e-6)
    quat = td[K.OBJECT_QUAT].numpy()
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-5)
    parts = [td[k] for k, _ in env._obs_layout()]
    torch.testing.assert_close(td[K.OBSERVATION], torch.cat(parts, dim=-1))


def test_reward_is_minus_cost_plus_bonus(env):
    td = env.reset()
    td = env.rand_step(td)["next"]
    terms = td[K.COST_TERMS]
    cost = sum(w * terms[name] for name, w in env.cost_weights.items())
    torch.testing.assert_close(td[K.COST], cost, rtol=1e-5, atol=1e-5)
    expected = -td[K.COST] + env.SUCCESS_BONUS * td[K.SUCCESS].float()
    torch.testing.assert_close(td[K.REWARD], expected, rtol=1e-5, atol=1e-5)


def test_object_angular_velocity_in_world_frame(env):
    """The observed angular velocity equals MuJoCo's own world-frame object velocity (mj_objectVelocity)."""
    import mujoco

    env.reset()
    for _ in range(5):
        env.rand_step()
    td = env.current_observation()
    data = env.batch.get_data(1, env._data)
    mujoco.mj_forward(env.model, data)
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(env.model, data, mujoco.mjtObj.mjOBJ_BODY, env.model.body("ball").id, vel, 0)
    np.testing.assert_allclose(td[K.OBJECT_VEL][1, 3:].numpy(), vel[:3], atol=1e-4)


def test_partial_reset_only_touches_masked_envs(env):
    td = env.reset()
    for _ in range(10):
        td = env.rand_step(td)["next"]
    before = env.qpos.copy()
    mask = torch.tensor([[True], [False], [True], [False]])
    out = env.reset(td.set("_reset", mask))
    np.testing.assert_array_equal(env.qpos[[1, 3]], before[[1, 3]])
    assert not np.allclose(env.qpos[0], before[0])
    assert env.step_count[1] == 10 and env.step_count[0] == 0
    np.testing.assert_allclose(out[K.HAND_QPOS][1].numpy(), before[1, env._act_qposadr[:11]], atol=1e-6)


def test_truncation_after_max_episode_steps():
    e = make_env("ball_rolling", num_envs=2, seed=0, max_episode_steps=3)
    td = e.reset()
    flags = []
    for _ in range(3):
        td = e.rand_step(td)
        flags.append(bool(td["next", K.TRUNCATED].all()))
        td = td["next"]
    assert flags == [False, False, True]
    roll = e.rollout(10, break_when_any_done=False)
    assert roll["next", K.DONE].sum() >= 2 * 3  # auto-reset after each truncation


def test_get_set_state_continues_exactly(env):
    env.reset()
    for _ in range(3):
        env.rand_step()
    state = env.get_state()
    action = env.action_spec.rand()
    from tensordict import TensorDict

    step = TensorDict({K.ACTION: action}, batch_size=[4])
    a = env.step(step.clone())["next"]
    qa = env.qpos.copy()
    for _ in range(2):
        env.rand_step()
    env.set_state(state)
    b = env.step(step.clone())["next"]
    np.testing.assert_array_equal(env.qpos, qa)
    torch.testing.assert_close(a[K.OBSERVATION], b[K.OBSERVATION])
    # one env's state into another env
    env.set_state(env.get_state([2]), env_ids=[0])
    np.testing.assert_array_equal(env.batch.state[0], env.batch.state[2])


def test_refuses_other_joint_order(env):
    env.check_compatible(J.compat_record(50.0), "tokenizer.json")
    swapped = list(J.JOINT_NAMES)
    swapped[3], swapped[4] = swapped[4], swapped[3]
    with pytest.raises(CompatibilityError, match="ckpt.safetensors"):
        env.check_compatible({"joint_names": swapped}, "ckpt.safetensors")
    with pytest.raises(CompatibilityError):
        env.check_compatible(list(J.JOINT_NAMES[:10]), "dataset")
    with pytest.raises(CompatibilityError, match="no joint names"):
        env.check_compatible({"fps": 50}, "meta.json")


def test_refuses_tokenizer_config_and_dataset_folder(env, tmp_path):
    import json

    from vqace.policies.vqace.configuration_vqace import VQACEConfig

    cfg = VQACEConfig()
    env.check_compatible(cfg)  # the tokenizer's compatibility record: the joint table
    swapped = list(J.JOINT_NAMES)
    swapped[0], swapped[1] = swapped[1], swapped[0]
    cfg.joint_names = swapped
    with pytest.raises(CompatibilityError, match="VQACEConfig"):
        env.check_compatible(cfg)
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / K.COMPAT_FILE).write_text(json.dumps({**J.compat_record(50.0), "joint_names": swapped}))
    with pytest.raises(CompatibilityError, match=str(root)):
        env.check_compatible(root)
    with pytest.raises(InputError, match="not a vqace dataset"):
        env.check_compatible(tmp_path)


def test_registry_knows_four_tasks():
    assert set(TASKS) == {"ball_rolling", "object_picking", "cube_reorientation", "cube_stacking"}
    with pytest.raises(InputError, match="unknown task"):
        task_class("juggling")


def test_user_hand_model_p0(p0_xml):
    """The real Faive P0 file (MuJoCo-3-era schema, meshes) builds the same task."""
    e = make_env("ball_rolling", num_envs=2, seed=0, hand_model=p0_xml)
    check_env_specs(e, seed=0)
    assert [e.model.actuator(i).name for i in range(11)] == list(J.JOINT_NAMES)


def test_missing_hand_model_is_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        make_env("ball_rolling", hand_model=tmp_path / "nope.xml")


def test_reward_sum_transform(env):
    t = TransformedEnv(make_env("ball_rolling", num_envs=2, seed=3), RewardSum())
    check_env_specs(t, seed=0)
    roll = t.rollout(5)
    assert roll["next", "episode_reward"].shape == (2, 5, 1)


def test_multi_action_chunk_runs_step_by_step():
    """torchrl's MultiAction executes an (H, A) chunk as H env steps, and honours done inside the chunk."""
    from torchrl.envs.transforms import MultiAction

    base = make_env("ball_rolling", num_envs=2, seed=0, max_episode_steps=7)
    env = TransformedEnv(base, MultiAction())
    check_env_specs(env, seed=0)
    td = env.reset()
    chunk = torch.as_tensor(base.u_neutral, dtype=torch.float32).expand(2, 5, -1).clone()
    chunk[:, :, 11] = torch.linspace(-0.2, 0.2, 5)  # wrist roll sweeps through the chunk
    td["action"] = chunk
    out = env.step(td)["next"]
    assert base.step_count.tolist() == [5, 5]
    assert out["reward"].shape == (2, 5, 1)
    np.testing.assert_allclose(base.ctrl[:, 11], 0.2, atol=1e-6)  # the last action of the chunk was applied
    # the next chunk hits max_episode_steps after 2 steps: the remaining 3 are skipped
    td = out.clone().set("action", chunk)
    out = env.step(td)["next"]
    assert base.step_count.tolist() == [7, 7]
    assert out[K.TRUNCATED].all()


def test_partial_step_mask_steps_only_those_envs(env):
    env.reset()
    before = env.qpos.copy()
    td = TensorDict({K.ACTION: env.action_spec.rand(), "_step": torch.tensor([True, False, True, False])},
                    batch_size=[4])
    out = env.step(td)["next"]
    np.testing.assert_array_equal(env.qpos[[1, 3]], before[[1, 3]])
    assert not np.array_equal(env.qpos[0], before[0])
    assert out[K.REWARD][1, 0] == 0.0 and env.step_count.tolist() == [1, 0, 1, 0]


def test_same_seed_same_draws():
    a = make_env("cube_reorientation", num_envs=3, seed=7)
    b = make_env("cube_reorientation", num_envs=3, seed=7)
    c = make_env("cube_reorientation", num_envs=3, seed=8)
    ta, tb, tc = a.reset(), b.reset(), c.reset()
    torch.testing.assert_close(ta[K.GOAL], tb[K.GOAL])
    torch.testing.assert_close(ta[K.OBJECT_POS], tb[K.OBJECT_POS])
    assert not torch.allclose(ta[K.GOAL], tc[K.GOAL])


def test_collector_runs_the_env():
    from torchrl.collectors import Collector

    env = make_env("ball_rolling", num_envs=2, seed=0)
    collector = Collector(env, policy=None, frames_per_batch=20, total_frames=40)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2 and batches[0].batch_size == torch.Size([2, 10])
    assert torch.isfinite(batches[-1]["next", K.REWARD]).all()


def test_non_finite_action_is_refused(env):
    env.reset()
    action = env.action_spec.rand()
    action[2, 5] = float("nan")
    with pytest.raises(InputError, match=r"action: non-finite values in envs \[2\]"):
        env.step(TensorDict({K.ACTION: action}, batch_size=[4]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_device_tensors():
    e = make_env("ball_rolling", num_envs=3, seed=0, device="cuda")
    check_env_specs(e, seed=0)
    roll = e.rollout(5)
    assert roll["next", K.REWARD].device.type == "cuda"


def test_docs_envs_snippet_runs(capsys):
    """The Python example at the top of docs/envs.md runs as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    exec(compile(block, "docs/envs.md", "exec"), {})
    out = capsys.readouterr().out
    assert "(40, 50)" in out


@pytest.mark.parametrize("name", ["ball_rolling", "object_picking"])
def test_emit_state_writes_get_state_rows_and_hand_q(name):
    """emit_state=True: every reset / step output carries get_state()'s physics rows; hand_q_from_state reads q_t."""
    e = make_env(name, num_envs=2, seed=0, emit_state=True)
    try:
        check_env_specs(e, seed=0)
        assert e.observation_spec[K.SIM_STATE].shape == (2, e.nstate)
        td = e.reset()
        for step in range(2):
            out = td if step == 0 else e.rand_step(td)["next"]
            state = out[K.SIM_STATE]
            assert state.dtype == torch.float64 and state.shape == (2, e.nstate)
            torch.testing.assert_close(state, e.get_state()["physics"], rtol=0, atol=0)
            torch.testing.assert_close(e.hand_q_from_state(state).float(), out[K.HAND_QPOS], rtol=0, atol=1e-6)
            np.testing.assert_allclose(e.hand_q_from_state(state.numpy()), e.qpos[:, e._act_qposadr[:11]])
        # the emitted row restarts the simulation exactly (set_state / the evaluator take it)
        e.set_state(TensorDict({"physics": state}, batch_size=[2]))
        torch.testing.assert_close(e.current_observation()[K.HAND_QPOS], out[K.HAND_QPOS])
        with pytest.raises(InputError, match="state"):
            e.hand_q_from_state(torch.zeros(3))
    finally:
        e.close()
    plain = make_env(name, num_envs=1, seed=0)
    assert K.SIM_STATE not in plain.reset().keys()
    plain.close()


@pytest.mark.parametrize("name", sorted(TASKS))
def test_planning_timestep_model_is_stable(name):
    """The 10 ms planning model of every task: 2 physics steps per 20 ms control step, 100 random steps (N = 2)
    without NaN or MuJoCo instability warnings."""
    from vqace.envs.base import UNSTABLE_WARNINGS

    e = make_env(name, num_envs=2, seed=0, timestep=0.01)
    assert e.frame_skip == 2 and e.dt == pytest.approx(0.02)
    e.reset()
    for _ in range(100):
        td = e.rand_step()["next"]
        assert torch.isfinite(td[K.OBSERVATION]).all()
        if td[K.DONE].any():
            e.reset(TensorDict({"_reset": td[K.DONE].clone()}, batch_size=[2]))
    for w in UNSTABLE_WARNINGS:
        assert e.batch.warning[:, w, 0].sum() == 0
    e.close()

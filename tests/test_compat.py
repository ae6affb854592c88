"""vqace.hand.compat: one check of joint names, order and fps for datasets, tokenizers and envs, one message form."""

from __future__ import annotations

import json

import pytest

from vqace import keys as K
from vqace.errors import CompatibilityError, InputError
from vqace.hand import compat
from vqace.hand import joints as J
from vqace.policies.vqace import VQACEConfig, VQACETokenizer


def _swapped():
    names = list(J.JOINT_NAMES)
    names[0], names[1] = names[1], names[0]
    return names


def test_every_kind_of_artefact_is_checked_the_same_way(tmp_path):
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / K.COMPAT_FILE).write_text(json.dumps(compat.compat_record(30.0)))
    tok = VQACETokenizer(VQACEConfig.small()).eval()
    for artefact in (list(J.JOINT_NAMES), compat.compat_record(50.0), VQACEConfig.small(), tok):
        compat.check_compatible(artefact, fps=50.0)
    compat.check_compatible(root)  # no expected fps: names only
    with pytest.raises(CompatibilityError, match=rf"{root}/meta/vqace.json: fps 30.0 does not match the hand's 50.0"):
        compat.check_compatible(root, fps=50.0)
    for artefact in (_swapped(), {"joint_names": _swapped()}, VQACEConfig.small(joint_names=_swapped())):
        with pytest.raises(CompatibilityError, match=r"joint names/order \[.*\] do not match the hand's"):
            compat.check_compatible(artefact)
    with pytest.raises(CompatibilityError, match="no joint names"):
        compat.check_compatible({"fps": 50.0}, where="x.json")
    with pytest.raises(InputError, match="not a vqace dataset"):
        compat.check_compatible(tmp_path)


def test_tokenizer_and_env_use_the_one_check():
    from vqace.envs import make_env

    tok = VQACETokenizer(VQACEConfig.small(fps=25.0)).eval()
    with pytest.raises(CompatibilityError, match="my_env: fps 50.0 does not match the tokenizer's 25.0"):
        tok.check_compatible(J.JOINT_NAMES, fps=50.0, where="my_env")
    env = make_env("ball_rolling", num_envs=1, seed=0)
    try:
        assert env.joint_names == list(J.JOINT_NAMES) and env.control_hz == pytest.approx(50.0)
        env.check_compatible(VQACETokenizer(VQACEConfig.small()))
        with pytest.raises(CompatibilityError, match="fps 25.0 does not match the ball_rolling env's 50.0"):
            env.check_compatible(tok)  # envs check the rate too
        with pytest.raises(CompatibilityError, match="joint names/order"):
            env.check_compatible(_swapped(), "dataset")
    finally:
        env.close()

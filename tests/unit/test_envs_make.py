"""make_vec / make_env: id routing, helpful errors, and the space helpers' JSON form."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from policylab.envs import (
    action_kind,
    action_shape,
    make_env,
    make_vec,
    obs_dim,
    space_from_json,
    space_to_json,
)
from policylab.errors import EnvError, PolicylabError


@pytest.mark.parametrize(
    ("env_id", "kind"),
    [
        ("Pendulum-v1", "native"),
        ("policylab/Acrobot-v1", "native"),
        ("CartPole-v1", "native"),
        ("FrozenLake-v1", "sync"),
    ],
)
def test_ids_route_to_backends(env_id: str, kind: str) -> None:
    venv = make_vec(env_id, num_envs=2, seed=0)
    assert venv.backend.kind == kind and venv.env_id == env_id and venv.num_envs == 2
    venv.close()


def test_existing_vecenv_is_returned_as_is() -> None:
    venv = make_vec("Pendulum-v1", 3)
    assert make_vec(venv) is venv


def test_unknown_id_suggests_close_ids_and_how_to_register() -> None:
    with pytest.raises(EnvError) as info:
        make_vec("CartPol-v1")
    msg = str(info.value)
    assert "'CartPol-v1'" in msg and "'CartPole-v1'" in msg
    assert "gymnasium.register" in msg and "callable" in msg
    assert msg.count(";") == 1 and "\n" not in msg  # one sentence
    with pytest.raises(EnvError, match="unknown environment id"):
        make_env("NoSuchEnvAtAll-v9")


def test_factory_must_return_a_gymnasium_env() -> None:
    with pytest.raises(EnvError, match="returned .object. instead of a gymnasium.Env"):
        make_vec(lambda: object(), num_envs=2)
    with pytest.raises(EnvError, match="cannot make an environment from int"):
        make_vec(42)
    with pytest.raises(EnvError, match="num_envs"):
        make_vec("Pendulum-v1", num_envs=0)
    with pytest.raises(EnvError, match="zero-argument callable"):
        make_vec(gym.make("Pendulum-v1"), num_envs=2)


class _DictObsEnv(gym.Env):
    observation_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,), np.float32)})
    action_space = spaces.Discrete(2)


class _MultiDiscreteActEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (2,), np.float32)
    action_space = spaces.MultiDiscrete([2, 3])


def test_unsupported_spaces_name_the_supported_ones() -> None:
    with pytest.raises(EnvError, match="observation space Dict.*Box and Discrete observation"):
        make_vec(_DictObsEnv)
    with pytest.raises(EnvError, match="action space MultiDiscrete.*Box and Discrete action"):
        make_env(_MultiDiscreteActEnv)
    assert issubclass(EnvError, PolicylabError)


def test_make_env_gives_plain_gymnasium_envs() -> None:
    env = make_env("policylab/Pendulum-v1")
    assert env.spec.max_episode_steps == 200
    assert isinstance(env.unwrapped, gym.envs.classic_control.pendulum.PendulumEnv)
    env2 = gym.make("CartPole-v1")
    assert make_env(env2) is env2
    assert isinstance(make_env(lambda: gym.make("Acrobot-v1")), gym.Env)


def test_infinite_box_actions_need_rescale_off() -> None:
    class Unbounded(gym.Env):
        observation_space = spaces.Box(-1, 1, (1,), np.float32)
        action_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)

    with pytest.raises(EnvError, match="rescale_actions=False"):
        make_vec(Unbounded)
    assert make_vec(Unbounded, rescale_actions=False).single_action_space.shape == (1,)


@pytest.mark.parametrize(
    "space",
    [
        spaces.Discrete(5),
        spaces.Discrete(3, start=-1),
        spaces.Box(-1.0, 1.0, (3,), np.float32),
        spaces.Box(np.array([0.0, -np.inf]), np.array([1.5, np.inf]), dtype=np.float64),
        spaces.Box(0, 255, (4, 4, 3), np.uint8),
        spaces.Box(-np.inf, np.inf, (2, 2), np.float32),
    ],
)
def test_space_json_round_trip(space: gym.Space) -> None:
    d = space_to_json(space)
    text = json.dumps(d, allow_nan=False)  # strict JSON
    back = space_from_json(json.loads(text))
    assert back == space and type(back) is type(space)
    assert np.dtype(back.dtype) == np.dtype(space.dtype)


def test_space_helpers() -> None:
    assert obs_dim(spaces.Box(-1, 1, (2, 3))) == 6 and obs_dim(spaces.Discrete(7)) == 7
    assert action_kind(spaces.Discrete(2)) == "discrete"
    assert action_kind(spaces.Box(-1, 1, (2,))) == "box"
    assert action_shape(spaces.Discrete(2)) == () and action_shape(spaces.Box(-1, 1, (2,))) == (2,)
    with pytest.raises(EnvError, match="Box and Discrete"):
        action_kind(spaces.MultiBinary(3))
    with pytest.raises(EnvError, match="space_to_json"):
        space_from_json({"type": "Tuple"})

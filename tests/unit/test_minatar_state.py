"""MinAtar's games export their exact state (policylab/envs/minatar.py): a copy restored from a
saved state — through JSON and ``.npz``, as a checkpoint stores it — plays on identically, sticky
actions and spawns included; and a DQN run on MinAtar resumes to an uninterrupted run's
parameters."""

from __future__ import annotations

import io
import json
import warnings

import numpy as np
import pytest
import torch

import policylab as pl
from policylab.envs import make_vec
from policylab.envs.minatar import GAMES

pytest.importorskip("minatar")


def _roundtrip(arrays: dict, meta: dict) -> tuple[dict, dict]:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads(json.dumps(meta))


@pytest.mark.parametrize("game", sorted(GAMES))
def test_a_restored_vector_env_plays_on_identically(game):
    env_id = f"MinAtar/{game}-v1"
    venv = make_vec(env_id, num_envs=3, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    n = venv.single_action_space.n
    for _ in range(300):  # past deaths and resets, into the games' spawns and ramps
        venv.step(rng.integers(0, n, 3))
    state = venv.get_state()
    assert state is not None
    arrays, meta = _roundtrip({k: v for k, v in state.items() if k != "json"}, state["json"])
    # another seed and never reset, as a resumed run's env: everything must come back from the
    # state (the seeded games share one generator between sticky actions and spawns)
    other = make_vec(env_id, num_envs=3, seed=123)
    obs = other.set_state({**arrays, "json": meta})
    np.testing.assert_array_equal(obs, state["obs"])
    acts = rng.integers(0, n, (400, 3))
    a_out = [(tr.obs.copy(), tr.rew.copy()) for tr in (venv.step(a) for a in acts)]
    b_out = [(tr.obs.copy(), tr.rew.copy()) for tr in (other.step(a) for a in acts)]
    for (oa, ra), (ob, rb) in zip(a_out, b_out, strict=True):
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
    # the check can fail: a copy seeded otherwise and not restored plays another game
    fresh = make_vec(env_id, num_envs=3, seed=123)
    fresh.reset()
    f_out = [fresh.step(a).obs.copy() for a in acts]
    assert any(not np.array_equal(x, y) for x, (y, _) in zip(f_out, a_out, strict=True))


def test_dqn_on_minatar_resumes_to_the_uninterrupted_parameters(tmp_path):
    kw = dict(preset="minatar-dqn", total_timesteps=1_200, learning_starts=300, seed=0,
              update="numpy", buffer_size=2_000, log_interval=200)
    full = pl.train("dqn", "MinAtar/Breakout-v1", **kw)

    class Kill(Exception):
        pass

    def kill_at_4(run):
        if run.iteration == 4:
            raise Kill

    with pytest.raises(Kill):
        pl.train("dqn", "MinAtar/Breakout-v1", run_dir=tmp_path / "r", checkpoint_every=3,
                 callback=kill_at_4, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "could not export its state"
        resumed = pl.train("dqn", resume=tmp_path / "r", total_timesteps=1_200)
    for (k, v), w in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(v, w), k

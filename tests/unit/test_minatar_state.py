"""MinAtar's games export their exact state (policylab/envs/minatar.py): a copy restored from a
saved state — through JSON and ``.npz``, as a checkpoint stores it — plays on identically, sticky
actions and spawns included (a DQN run on MinAtar resuming to an uninterrupted run's parameters
is a case of tests/determinism/test_resume_offpolicy.py)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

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


"""Same numbers on any machine of our kind, not only on the one where a test was written.

- A short training run of PPO, A2C, DQN and SAC ends at parameters whose SHA-256 is committed in
  ``digests.json``: the suite recomputes them bit for bit, so a change of result on a new CPU
  (or from a library's new code path) fails loudly here instead of silently moving every number.
- A trained agent and its reloaded copy act bit-identically for every batch size 1–64 (Box and
  Discrete, MLP and GRU): the parameters of a trained agent live in an optimizer's flat buffer,
  a reloaded one's in fresh tensors, and BLAS kernels may round by alignment.
- The math libraries run the pinned code paths (policylab/numerics.py).

Regenerate the digests only for a deliberate change of numbers, and say so in the commit:
``POLICYLAB_WRITE_DIGESTS=1 python -m pytest tests/determinism/test_across_machines.py``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

import policylab as pl
from policylab import numerics

DIGESTS = Path(__file__).with_name("digests.json")

# (name, algo, env, total_timesteps, overrides): a few thousand steps, seconds each
RUNS = [
    ("ppo-cartpole", "ppo", "CartPole-v1", 2048, dict(num_envs=4, num_steps=128)),
    ("a2c-cartpole", "a2c", "CartPole-v1", 2000, dict(num_envs=4)),
    ("dqn-cartpole", "dqn", "CartPole-v1", 2000, dict(learning_starts=500)),
    ("sac-pendulum", "sac", "Pendulum-v1", 600, dict(learning_starts=200, batch_size=64)),
]


def _digest(agent) -> str:
    h = hashlib.sha256()
    for name, t in sorted(agent.policy.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()


def test_the_math_libraries_run_the_pinned_code_paths():
    if numerics.mode() == "native":
        pytest.skip("POLICYLAB_NUMERICS=native: the libraries' own dispatch was asked for")
    torch.ones(2, 2) @ torch.ones(2, 2)
    st = numerics.status()
    assert st["MKL_CBWR"] == numerics.MKL_SETTING
    if st["mkl_branch"] is not None:  # torch built with MKL (the x86 wheels)
        assert st["mkl_reproducible"], st
    if numerics.settings().get("ATEN_CPU_CAPABILITY"):
        assert st["aten_capability"] == "AVX2", st
    if numerics.settings().get("NPY_DISABLE_CPU_FEATURES") and os.environ.get(
            "NPY_DISABLE_CPU_FEATURES") == numerics.NUMPY_AVX512:
        assert st["numpy_avx512"] is False, st


_CHILD = """
import os, sys
{first}
import numpy
from policylab import numerics
print(os.environ.get("NPY_DISABLE_CPU_FEATURES", "-"), os.environ.get("OPENBLAS_CORETYPE", "-"),
      numerics.numpy_avx512_in_use(), sep="|")
"""


@pytest.mark.parametrize("first", ["import policylab", "import numpy; import policylab"])
def test_numpys_dispatch_is_pinned_only_when_policylab_loads_first(first):
    import subprocess
    import sys

    if not numerics.settings().get("NPY_DISABLE_CPU_FEATURES"):
        pytest.skip("no AVX2 here: NumPy's dispatch is left alone")
    env = {k: v for k, v in os.environ.items()
           if k not in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", numerics.MODE_VAR)}
    out = subprocess.run([sys.executable, "-c", _CHILD.format(first=first)], env=env,
                         capture_output=True, text=True, check=True).stdout.strip().split("|")
    if first == "import policylab":
        assert out[:2] == [numerics.NUMPY_AVX512, "Haswell"]
        assert out[2] == "False"  # no AVX-512 loop even on a CPU that has AVX-512
    else:  # too late for this process: nothing set that would only mislead its children
        assert out[0] == "-" and out[1] == "-"


@pytest.mark.parametrize("name,algo,env,steps,kw", RUNS, ids=[r[0] for r in RUNS])
def test_short_training_runs_end_at_the_committed_digest(name, algo, env, steps, kw):
    agent = pl.train(algo, env, total_timesteps=steps, seed=0, **kw)
    got = _digest(agent)
    table = json.loads(DIGESTS.read_text()) if DIGESTS.exists() else {}
    if os.environ.get("POLICYLAB_WRITE_DIGESTS") == "1":
        table[name] = got
        tmp = DIGESTS.with_suffix(".tmp")
        tmp.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
        tmp.replace(DIGESTS)
        return
    assert name in table, f"no committed digest for {name}; see this file's docstring"
    assert got == table[name], (
        f"{name}: training with seed 0 ended at different parameters than the committed run "
        f"(numerics: {numerics.status()}); a CPU or library change moved the numbers")


def _batches(space, rng, n):
    lo = np.where(np.isfinite(space.low), space.low, -1.0)
    hi = np.where(np.isfinite(space.high), space.high, 1.0)
    return rng.uniform(lo, hi, size=(n, *space.shape))


@pytest.mark.parametrize("algo,env,kw", [
    ("ppo", "Pendulum-v1", dict(num_envs=2, num_steps=64)),        # Box, MLP
    ("ppo", "CartPole-v1", dict(num_envs=2, num_steps=64)),        # Discrete, MLP
    ("ppo", "Pendulum-v1", dict(num_envs=2, num_steps=32, policy="gru", rnn_hidden=8)),
    ("ppo", "CartPole-v1", dict(num_envs=2, num_steps=32, policy="gru", rnn_hidden=8)),
], ids=["box-mlp", "discrete-mlp", "box-gru", "discrete-gru"])
def test_trained_and_reloaded_agents_act_alike_for_every_batch_size(tmp_path, algo, env, kw):
    agent = pl.train(algo, env, total_timesteps=256, seed=0, update_epochs=1, **kw)
    agent.save(tmp_path / "a")
    again = pl.load(tmp_path / "a")
    rng = np.random.default_rng(0)
    recurrent = "policy" in kw
    for n in range(1, 65):
        obs = _batches(agent.observation_space, rng, n)
        if recurrent:
            starts = np.ones(n, dtype=bool)
            a1, s1 = agent.predict(obs, episode_start=starts)
            a2, s2 = again.predict(obs, episode_start=starts)
            b1, _ = agent.predict(obs, state=s1, episode_start=~starts)
            b2, _ = again.predict(obs, state=s2, episode_start=~starts)
            np.testing.assert_array_equal(s1, s2, err_msg=f"batch {n}")
            np.testing.assert_array_equal(b1, b2, err_msg=f"batch {n}")
        else:
            a1, a2 = agent.predict(obs), again.predict(obs)
        np.testing.assert_array_equal(a1, a2, err_msg=f"batch {n}")

"""The Numba kernels of the rllab basic tasks against the NumPy reference they compile.

``backend="numba"`` (``policylab/envs/rllab/_kernels.py``) must step exactly as
``backend="numpy"`` (the readable code in ``cartpole.py`` / ``acrobot.py``): same operations in
the same order, so on one machine the floats agree bit for bit (asserted to 1e-12 in case a
platform's libm and NumPy's sin/cos ever differ), over hundreds of steps from random states,
with clipped actions, speed clamps, autoresets, SI parameters and both reset modes.
"""

from __future__ import annotations

import pickle
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

import gymnasium as gym  # noqa: E402

import policylab.envs  # noqa: E402, F401  (registers the rllab ids)
from policylab.envs.rllab import base  # noqa: E402
from policylab.envs.rllab.basic import native_class  # noqa: E402
from policylab.errors import EnvError  # noqa: E402

N, STEPS = 12, 240
TOL = 1e-12


def _pair(env_id: str, seed: int = 3, **kw: object) -> dict[str, base.RllabVectorEnv]:
    cls = native_class(env_id)
    envs = {b: cls(num_envs=N, backend=b, **kw) for b in ("numpy", "numba")}
    for e in envs.values():
        e.reset_arrays(seed=seed)
    return envs


def _scramble(envs: dict[str, base.RllabVectorEnv], rng: np.random.Generator) -> None:
    """The same random bodies and warm starts in both envs (fast enough to hit the clamps)."""
    e0 = envs["numpy"]
    p = len(e0.param_names)
    bodies = e0.state[p:] + rng.normal(0.0, 0.3, e0.state[p:].shape)
    # some copies beyond the speed clamps (cart-pole: 40 m/s, 31 rad/s; acrobot: 200, 157)
    bodies[[3, 5, 9, 11]] *= rng.choice([1.0, 60.0, 600.0], size=(4, N))
    warm = {k: rng.normal(0.0, 0.05, N) for k in e0.warm_names}
    for e in envs.values():
        e.state[p:] = bodies
        for k, v in warm.items():
            setattr(e, f"_{k}", v.copy())


def _run(envs: dict[str, base.RllabVectorEnv], rng: np.random.Generator, steps: int) -> float:
    """Step both with the same actions (beyond the bounds too); max |difference| seen."""
    high = envs["numpy"].act_high
    worst = 0.0
    for _ in range(steps):
        a = (rng.uniform(-1.3, 1.3, (N, 1)) * high).astype(np.float32)
        outs = {b: e.step_arrays(a) for b, e in envs.items()}
        for x, y in zip(outs["numpy"], outs["numba"], strict=True):
            if x.dtype == bool:
                assert np.array_equal(x, y)
            else:
                assert x.dtype == y.dtype and x.shape == y.shape
                worst = max(worst, float(np.max(np.abs(x.astype(np.float64) - y))))
        e0, e1 = envs["numpy"], envs["numba"]
        assert np.array_equal(e0.steps, e1.steps)
        worst = max(worst, float(np.max(np.abs(e0.state - e1.state))))
        for k in e0.warm_names + e0._fifo_names:
            worst = max(worst, float(np.max(np.abs(getattr(e0, f"_{k}") - getattr(e1, f"_{k}")))))
    return worst


@pytest.mark.parametrize(
    "env_id,kw",
    [
        ("rllab/CartPoleBalancing-v0", {}),
        ("rllab/CartPoleBalancing-SI-v0", {"reset_mode": "consistent"}),
        ("rllab/CartPoleSwingUp-v0", {}),
        ("rllab/CartPoleSwingUp-SI-v0", {}),
        ("rllab/CartPoleSwingUp-LS-v0", {"reset_mode": "consistent"}),
        ("rllab/CartPoleBalancing-NO-v0", {}),
        ("rllab/AcrobotSwingUp-v0", {}),
        ("rllab/AcrobotSwingUp-SI-v0", {"reset_mode": "consistent"}),
        ("rllab/AcrobotSwingUp-NO-v0", {}),
    ],
)
def test_numba_steps_as_numpy(env_id: str, kw: dict) -> None:
    rng = np.random.default_rng(7)
    max_steps = 50 if "Acrobot" in env_id else None  # acrobot resets only at its horizon
    envs = _pair(env_id, **kw, max_episode_steps=max_steps)
    assert envs["numba"].backend == "numba" and envs["numpy"].backend == "numpy"
    _scramble(envs, rng)
    assert _run(envs, rng, STEPS) <= TOL
    # resets happened on this path (so their draws were compared too)
    assert envs["numba"].steps.max() < STEPS


def test_the_comparison_sees_a_tiny_difference() -> None:
    """The check above can fail: a 1e-9 nudge of one pole angle shows up well above 1e-12."""
    rng = np.random.default_rng(1)
    envs = _pair("rllab/CartPoleSwingUp-v0")
    envs["numba"].state[9, 0] += 1e-9  # θ of copy 0
    assert _run(envs, rng, 20) > 1e-10


@pytest.mark.parametrize("n", [1, 37])
def test_acrobot_groups_tail_and_packed_iterations_step_as_numpy(n: int) -> None:
    """The acrobot kernel steps groups of 16 copies (a short last one padded) and iterates the
    copies its position pass has not solved packed together: each copy still steps as in NumPy."""
    cls = native_class("rllab/AcrobotSwingUp-v0")
    envs = {b: cls(num_envs=n, backend=b, max_episode_steps=None) for b in ("numpy", "numba")}
    rng = np.random.default_rng(5)
    for e in envs.values():
        e.reset_arrays(seed=2)
    # bodies pulled off their joints (~0.3 m): many position iterations, different per copy
    bodies = envs["numpy"].state[1:] + rng.normal(0.0, 0.3, (12, n))
    worst = 0.0
    for e in envs.values():
        e.state[1:] = bodies
    for _ in range(60):
        a = rng.uniform(-60.0, 60.0, (n, 1)).astype(np.float32)
        (o0, r0, *_), (o1, r1, *_) = (e.step_arrays(a) for e in envs.values())
        worst = max(worst, float(np.abs(o0 - o1).max()), float(np.abs(r0 - r1).max()))
    worst = max(worst, float(np.abs(envs["numpy"].state - envs["numba"].state).max()))
    assert worst <= TOL


@pytest.mark.parametrize("env_id", ["rllab/CartPoleBalancing-v0", "rllab/AcrobotSwingUp-SI-v0"])
def test_numba_path_seeded_and_resumes_exactly(env_id: str) -> None:
    cls = native_class(env_id)
    rng = np.random.default_rng(0)
    acts = [(rng.uniform(-1, 1, (N, 1)) * cls.act_high).astype(np.float32) for _ in range(120)]

    def trajectory(env: base.RllabVectorEnv, actions: list[np.ndarray]) -> list[np.ndarray]:
        return [np.concatenate([o.ravel(), r]) for o, r, *_ in map(env.step_arrays, actions)]

    a = cls(num_envs=N, backend="numba", max_episode_steps=40)
    b = cls(num_envs=N, backend="numba", max_episode_steps=40)
    a.reset_arrays(seed=11)
    b.reset_arrays(seed=11)
    assert all(np.array_equal(x, y) for x, y in zip(trajectory(a, acts), trajectory(b, acts),
                                                     strict=True))
    arrays, meta = a.get_state_arrays()
    later = trajectory(a, acts[:60])
    c = cls(num_envs=N, backend="numba", max_episode_steps=40)
    c.set_state_arrays(arrays, meta)
    assert all(np.array_equal(x, y) for x, y in zip(later, trajectory(c, acts[:60]), strict=True))
    # a pickled copy (kernel pointers dropped and rebuilt) and a subset continue the same way
    d, e = pickle.loads(pickle.dumps(c)), pickle.loads(pickle.dumps(c))
    sub = e.subset(np.arange(0, N, 2))  # shares e's generators
    tail_c, tail_d = trajectory(c, acts[60:]), trajectory(d, acts[60:])
    assert all(np.array_equal(x, y) for x, y in zip(tail_c, tail_d, strict=True))
    tail_sub = trajectory(sub, [x[::2] for x in acts[60:]])
    k = cls.obs_size if "-LS" not in env_id else len(cls.position_obs)
    for full, part in zip(tail_c, tail_sub, strict=True):
        obs, rew = full[: N * k].reshape(N, k), full[N * k:]
        assert np.array_equal(np.concatenate([obs[::2].ravel(), rew[::2]]), part)


def test_backend_choice_and_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    cls = native_class("rllab/CartPoleBalancing-v0")
    assert cls(num_envs=2).backend == "numba"  # auto, numba installed
    assert gym.make("rllab/AcrobotSwingUp-v0", backend="numpy").unwrapped.venv.backend == "numpy"
    with pytest.raises(EnvError, match="unknown backend"):
        cls(num_envs=2, backend="cuda")
    mountain = native_class("rllab/MountainCar-v0")
    assert mountain(num_envs=1).backend == "numba"  # its contact code compiled (_contact)
    no_kernel = type("NoKernel", (mountain,), {"has_kernels": False})
    with pytest.raises(EnvError, match="no numba kernel"):
        no_kernel(num_envs=1, backend="numba")
    assert no_kernel(num_envs=1).backend == "numpy"
    monkeypatch.setattr(base, "numba_kernels", lambda: None)  # as without numba
    assert cls(num_envs=2).backend == "numpy"
    with pytest.raises(EnvError, match=r"pip install numba"):
        cls(num_envs=2, backend="numba")


def test_unwritable_cache_falls_back_to_the_temp_dir(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: object) -> None:
    """Numba refuses ``cache=True`` where no cache folder is writable: cache under the temp dir."""
    import importlib

    import numba

    real = importlib.import_module
    calls: list[str] = []

    def refuse_once(name: str) -> object:
        calls.append(name)
        if len(calls) == 1:
            raise RuntimeError("cannot cache function '_clip': no locator available for file")
        return real(name)

    name = "policylab.envs.rllab._kernels"
    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)  # restored after
    monkeypatch.setattr(base.importlib, "import_module", refuse_once)
    monkeypatch.setitem(sys.modules, name, sys.modules[name])  # the module in use, restored after
    monkeypatch.setattr(base.tempfile, "gettempdir", lambda: str(tmp_path))
    base.numba_kernels.cache_clear()
    try:
        kernels = base.numba_kernels()
        assert kernels is not None and hasattr(kernels, "cartpole_step")
        assert calls == [name] * 2
        assert numba.config.CACHE_DIR.startswith(str(tmp_path))
    finally:
        base.numba_kernels.cache_clear()


def test_unpickled_without_numba_steps_in_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    env = native_class("rllab/CartPoleSwingUp-v0")(num_envs=4, backend="numba")
    env.reset_arrays(seed=5)
    blob = pickle.dumps(env)
    monkeypatch.setattr(base, "numba_kernels", lambda: None)  # e.g. a worker without numba
    other = pickle.loads(blob)
    assert other.backend == "numpy"
    a = np.full((4, 1), 3.0, dtype=np.float32)
    for _ in range(30):
        x, y = env.step_arrays(a), other.step_arrays(a)
        assert all(np.array_equal(p, q) for p, q in zip(x, y, strict=True))

"""FrameReplay against a naive buffer of full stacks: same transitions, n-step returns, memory,
checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from policylab.data.frame_replay import FrameReplay
from policylab.errors import CheckpointError, EnvError

K, H, W = 4, 3, 2


def _episodes(num_envs: int, steps: int, seed: int, p_end: float = 0.08):
    """Synthetic frame-stacked copies: yields (obs, act, rew, next_obs, term, trunc) per vector
    step; act holds a unique transition id. A copy's first stack is zeros plus one frame, or
    (every other episode) four arbitrary frames, so no padding convention is assumed."""
    rng = np.random.default_rng(seed)

    def fresh():
        s = rng.integers(0, 256, (K, H, W), dtype=np.uint8)
        if rng.random() < 0.5:
            s[:-1] = 0
        return s

    obs = np.stack([fresh() for _ in range(num_envs)])
    tid = 0
    for _ in range(steps):
        nxt = np.concatenate([obs[:, 1:], rng.integers(0, 256, (num_envs, 1, H, W),
                                                       dtype=np.uint8)], axis=1)
        end = rng.random(num_envs) < p_end
        term = end & (rng.random(num_envs) < 0.6)
        trunc = end & ~term
        act = np.arange(tid, tid + num_envs, dtype=np.int32)
        tid += num_envs
        rew = rng.normal(size=num_envs).astype(np.float32)
        yield obs, act, rew, nxt, term, trunc
        obs = nxt.copy()
        for i in np.flatnonzero(end):
            obs[i] = fresh()


def _fill(buf: FrameReplay, steps: int, seed: int) -> list[list[tuple]]:
    """Add to ``buf``; return each copy's naive list of full transitions."""
    naive: list[list[tuple]] = [[] for _ in range(buf.num_envs)]
    for obs, act, rew, nxt, term, trunc in _episodes(buf.num_envs, steps, seed):
        buf.add(obs, act, rew, nxt, term, trunc)
        for i in range(buf.num_envs):
            naive[i].append((obs[i].copy(), int(act[i]), float(rew[i]), nxt[i].copy(),
                             bool(term[i]), bool(trunc[i])))
    return naive


def _naive_n_step(seq: list[tuple], t: int, n: int, gamma: float):
    """R^(k), the window's last transition, γ^k: stop at an end and at the newest step."""
    ret, k = 0.0, 0
    while True:
        ret += gamma ** k * seq[t + k][2]
        k += 1
        if seq[t + k - 1][4] or seq[t + k - 1][5] or k == n or t + k == len(seq):
            break
    return ret, seq[t + k - 1], gamma ** k


@pytest.mark.parametrize("num_envs,capacity,steps,n_step", [
    (1, 40, 300, 1), (3, 60, 200, 1), (2, 50, 400, 3), (4, 4000, 150, 3)])
def test_matches_naive_buffer_with_boundaries_and_wrap(num_envs, capacity, steps, n_step):
    gamma = 0.9
    buf = FrameReplay(capacity, num_envs, (K, H, W), n_step=n_step, gamma=gamma)
    naive = _fill(buf, steps, seed=capacity + steps)
    by_id = {rec[1]: (i, t) for i, seq in enumerate(naive) for t, rec in enumerate(seq)}
    slots = np.flatnonzero(buf.valid.reshape(-1))
    assert slots.size == len(buf) > 0
    b = buf.gather(slots)
    for act, obs, nxt, rew, term, disc in zip(
            b.act.numpy(), b.obs.numpy(), b.next_obs.numpy(), b.rew.numpy(),
            b.terminated.numpy(), b.discount.numpy()):
        i, t = by_id[int(act)]
        rec = naive[i][t]
        np.testing.assert_array_equal(obs, rec[0])
        ret, last, g = _naive_n_step(naive[i], t, n_step, gamma)
        np.testing.assert_array_equal(nxt, last[3])
        assert term == float(last[4])
        np.testing.assert_allclose(rew, ret, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(disc, g, rtol=1e-6)
    # each copy keeps a suffix of its history: the newest transitions, none skipped
    ids = set(b.act.numpy().tolist())
    for seq in naive:
        kept = [t for t, rec in enumerate(seq) if rec[1] in ids]
        assert kept == list(range(len(seq) - len(kept), len(seq)))
        episodes = 1 + sum(rec[4] or rec[5] for rec in seq[len(seq) - len(kept):])
        if len(seq) + K * episodes > buf.slots:  # wrapped: all but the pads and one window
            assert len(kept) >= buf.slots - K * (episodes + 1)


def test_sampling_is_uniform_over_valid_and_seeded():
    buf = FrameReplay(64, 2, (K, H, W))
    _fill(buf, 300, seed=1)
    a = buf.sample((5, 32), np.random.default_rng(7))
    b = buf.sample((5, 32), np.random.default_rng(7))
    assert a.obs.shape == (5, 32, K, H, W) and a.obs.dtype.is_floating_point is False
    np.testing.assert_array_equal(a.act.numpy(), b.act.numpy())
    idx = buf.sample_indices(20_000, np.random.default_rng(0))
    assert buf.valid.reshape(-1)[idx].all()
    counts = np.bincount(idx, minlength=buf.valid.size)[buf.valid.reshape(-1)]
    assert counts.min() > 0.6 * counts.mean() and counts.max() < 1.4 * counts.mean()


def test_memory_formula():
    buf = FrameReplay(1000, 4, (4, 84, 84))
    assert buf.nbytes == FrameReplay.nbytes_for(1000, 4, (4, 84, 84))
    assert buf.nbytes == 1000 * (84 * 84 + 4 + 4 + 1 + 1)
    one_million = FrameReplay.nbytes_for(1_000_000, 1, (4, 84, 84))
    assert one_million == 7_066_000_000 <= 7.5e9
    naive = 1_000_000 * 2 * 4 * 84 * 84  # full obs and next_obs stacks: 56.4 GB
    assert naive / one_million > 7.9


def test_checkpoint_chunks_resume_exactly(tmp_path, monkeypatch):
    monkeypatch.setattr("policylab.data.frame_replay.CHUNK_BYTES", 200)
    stream = list(_episodes(2, 500, seed=3))
    a = FrameReplay(120, 2, (K, H, W), n_step=3)
    a.checkpoint_dir = tmp_path / "replay"
    for s in stream[:250]:
        a.add(*s)
    state = a.state_dict()
    assert a.num_chunks > 3 and len(state["chunks"]) == a.num_chunks
    files = sorted(p.name for p in (tmp_path / "replay").iterdir())
    a.add(*stream[250])  # one step dirties one chunk per copy: the next save rewrites those
    state2 = a.state_dict()
    changed = [c for c, (x, y) in enumerate(zip(state["chunks"], state2["chunks"])) if x != y]
    assert 1 <= len(changed) < a.num_chunks / 2
    assert set(files) <= {p.name for p in (tmp_path / "replay").iterdir()}  # previous kept
    b = FrameReplay(120, 2, (K, H, W), n_step=3)
    b.checkpoint_dir = tmp_path / "replay"
    b.load_state_dict(state2)
    for s in stream[251:]:
        a.add(*s)
        b.add(*s)
    x, y = a.sample(64, np.random.default_rng(5)), b.sample(64, np.random.default_rng(5))
    for u, v in zip(x, y):
        np.testing.assert_array_equal(u.numpy(), v.numpy())
    # a tampered chunk is refused in one sentence
    victim = tmp_path / "replay" / state2["chunks"][0]["file"]
    raw = bytearray(victim.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    victim.write_bytes(bytes(raw))
    c = FrameReplay(120, 2, (K, H, W), n_step=3)
    c.checkpoint_dir = tmp_path / "replay"
    with pytest.raises(CheckpointError, match="checksum"):
        c.load_state_dict(state2)


def test_in_memory_state_roundtrip():
    a = FrameReplay(80, 1, (K, H, W))
    _fill(a, 120, seed=9)
    b = FrameReplay(80, 1, (K, H, W))
    b.load_state_dict(a.state_dict())
    for u, v in zip(a.sample(16, np.random.default_rng(1)), b.sample(16, np.random.default_rng(1))):
        np.testing.assert_array_equal(u.numpy(), v.numpy())


def test_refuses_observations_that_are_not_shifting_stacks():
    buf = FrameReplay(40, 1, (K, H, W))
    obs = np.zeros((1, K, H, W), np.uint8)
    nxt = np.ones((1, K, H, W), np.uint8)
    with pytest.raises(EnvError, match="shift by one frame"):
        buf.add(obs, np.zeros(1), np.zeros(1), nxt, np.zeros(1, bool))


def test_a_restarted_copy_cuts_its_episode_as_truncated():
    buf = FrameReplay(60, 1, (K, H, W), n_step=3, gamma=0.5)
    stream = list(_episodes(1, 40, seed=4, p_end=0.0))
    for s in stream[:10]:
        buf.add(*s)
    fresh = list(_episodes(1, 5, seed=99, p_end=0.0))  # another episode, no end reported
    for s in fresh:
        buf.add(*s)
    b = buf.gather(np.flatnonzero(buf.valid.reshape(-1)))
    ids = b.act.numpy()
    last_old = int(np.flatnonzero(ids == stream[9][1][0])[0])
    # the cut episode's last step bootstraps from its own final observation, one step deep
    np.testing.assert_array_equal(b.next_obs[last_old].numpy(), stream[9][3][0])
    assert b.terminated[last_old] == 0 and b.discount[last_old] == pytest.approx(0.5)
    assert len(buf) == 15

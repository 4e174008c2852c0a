"""Atari 2600 games (the Arcade Learning Environment, through ``ale-py``) as policylab envs.

Two paths give the same preprocessed observations, uint8 stacks ``(4, 84, 84)``:

- :func:`make_atari_vec` — what ``make_vec("ALE/Breakout-v5", num_envs=8)`` returns: ale-py's
  C++ ``AtariVectorEnv`` (one thread pool steps the N games and does the preprocessing);
- :func:`make_atari_env` — one ``gymnasium.Env``: Gymnasium's ``AtariPreprocessing`` and
  ``FrameStackObservation`` around the game (what ``make_env`` returns for an Atari id).

The preprocessing (Mnih et al. 2015; Machado et al. 2018 for the v5 protocol): up to
``noop_max`` no-ops at reset, FIRE pressed once at reset in games that need it (and, by default
when a lost life ends the learner's episode, in place of the next action after each lost life:
``fire_on_life_loss``), every action
repeated for ``frame_skip = 4`` emulator frames with the max over the last two, 84 × 84 grayscale
(INTER_AREA), the last ``stack = 4`` frames stacked (zeros before the first). Sticky actions and
the episode cap come from the id: ``ALE/<Game>-v5`` repeats the previous action with
probability 0.25 on every frame and truncates after 108,000 frames (27,000 steps); the
``<Game>NoFrameskip-v4`` ids have no sticky actions. Every default and its source is in
docs/envs.md, "Atari and MinAtar".

The env reports the game's own score: ``Transition.episode_return`` is the full game's raw,
unclipped return, over all lives — what the Atari literature reports. What the *learner* sees is
set apart by :func:`configure`: rewards clipped to their sign (on by default, as every DQN/PPO
Atari setting does) and, optionally, the loss of a life marked ``terminated`` while the game goes
on (SB3's and CleanRL's EpisodicLifeEnv). So evaluation needs no other env than training.
"""

from __future__ import annotations

import difflib
import re
from typing import Any

import gymnasium as gym
import numpy as np

from policylab.envs.vector import Transition, VecEnv
from policylab.errors import EnvError

__all__ = ["AtariBackend", "AtariVecEnv", "DEFAULTS", "FRAME_RATE", "FireOnLifeLoss", "configure",
           "fires_on_life_loss", "game_of", "is_atari_id", "make_atari_env", "make_atari_vec",
           "make_recording_env"]

DEFAULTS: dict[str, Any] = {
    "noop_max": 30,
    "frame_skip": 4,
    "screen_size": 84,
    "stack": 4,
    "fire_reset": True,
    "fire_on_life_loss": None,
}
"""Preprocessing defaults shared by both paths (AtariVectorEnv's constructor defaults; the
Nature DQN's and SB3's AtariWrapper's too: 30 no-ops, skip 4, 84 × 84, 4 frames).

``fire_on_life_loss``: after a lost life (the game going on), the copy's next step presses FIRE
instead of the agent's action, in games with a FIRE action, and so does the first step of each
game (AtariVectorEnv's reset presses FIRE for one frame only, which v5's sticky actions replace
by the previous action one time in four: the ball of such a Breakout game never comes unless
the agent fires). None (the default) does so exactly
when a lost life ends the learner's episode (``terminal_on_life_loss``): SB3's AtariWrapper and
CleanRL's Atari scripts put FireResetEnv above EpisodicLifeEnv, so FIRE comes with every
learner reset -- each lost life with episodic life, only the game's start without. The single
env path has no learner signal, so None is False there."""

FRAME_RATE = 60.0
"""The Atari 2600's (NTSC) frames per second; one agent step is ``frame_skip`` of them."""

_ATARI_ENTRY = "ale_py.env:AtariEnv"
_LOOKS_ATARI = re.compile(r"^(ALE/\w+-v5|\w+(NoFrameskip)?-v[04]|\w+(Deterministic)?-v[04])$")
_INSTALL = "install it with pip install 'policylab[atari]' (ale-py ships the game ROMs)"


def _register_ale() -> bool:
    """Register ale-py's ids with Gymnasium (Gymnasium 1.x does not load them by itself)."""
    try:
        import ale_py
    except ImportError:
        return False
    gym.register_envs(ale_py)
    return True


def is_atari_id(env_id: str) -> bool:
    """True when ``env_id`` is (or, once ale-py is imported, would be) an ALE game id.

    Raises :class:`EnvError` for an id of Atari's form whose game ale-py does not have, or when
    ale-py is missing.
    """
    if env_id in gym.registry:
        return gym.spec(env_id).entry_point == _ATARI_ENTRY
    if not _LOOKS_ATARI.match(env_id):
        return False
    if not _register_ale():
        if env_id.startswith("ALE/"):
            raise EnvError(f"{env_id!r} is an Atari game but ale-py is not installed; {_INSTALL}")
        return False
    if env_id in gym.registry:
        return gym.spec(env_id).entry_point == _ATARI_ENTRY
    if not env_id.startswith("ALE/"):
        return False
    games = sorted(k for k in gym.registry if k.startswith("ALE/") and k.endswith("-v5"))
    close = difflib.get_close_matches(env_id, games, n=3, cutoff=0.6)
    hint = f" (closest: {', '.join(repr(c) for c in close)})" if close else ""
    raise EnvError(
        f"ale-py has no Atari game {env_id!r}{hint}; fix the spelling, e.g. 'ALE/Pong-v5' "
        f"(the {len(games)} games are the ALE/<Game>-v5 ids in gymnasium.registry)"
    )


def game_of(env_id: str) -> tuple[str, dict[str, Any]]:
    """(ROM name in snake_case, the id's registered kwargs) for an ALE id."""
    if not is_atari_id(env_id):
        raise EnvError(f"{env_id!r} is not an Atari id; pass e.g. 'ALE/Pong-v5'")
    kw = dict(gym.spec(env_id).kwargs)
    if not isinstance(kw.get("frameskip", 1), int):
        raise EnvError(
            f"{env_id!r} skips a random number of frames {kw['frameskip']}, which the standard "
            f"preprocessing does not do; use {_suggest(env_id)} instead"
        )
    return str(kw.pop("game")), kw


def _suggest(env_id: str) -> str:
    name = env_id.split("/")[-1].split("-")[0].replace("Deterministic", "").replace(
        "NoFrameskip", "")
    return f"'ALE/{name}-v5' (sticky actions) or '{name}NoFrameskip-v4' (none)"


def _options(env_id: str, repeat_action_probability: float | None,
             max_episode_frames: int | None) -> tuple[str, float, int, bool]:
    game, kw = game_of(env_id)
    p = kw.get("repeat_action_probability", 0.0) if repeat_action_probability is None else (
        repeat_action_probability)
    frames = kw.get("max_num_frames_per_episode", 108_000) if max_episode_frames is None else (
        max_episode_frames)
    if not 0.0 <= float(p) <= 1.0:
        raise EnvError(f"repeat_action_probability={p} is outside [0, 1]; pass e.g. 0.25")
    return game, float(p), int(frames), bool(kw.get("full_action_space", False))


# ---------------------------------------------------------------------------- vector path
class AtariBackend:
    """``ale_py.vector_env.AtariVectorEnv`` as a policylab backend (same-step autoreset).

    The vector env runs with ``reward_clipping=False`` and no life-loss signal, so the rewards
    and ends it reports are the game's; :class:`AtariVecEnv` derives the learner's from them.
    ``lives`` ``(N,)`` is the lives counter after the last step and ``life_lost`` ``(N,)``
    where it fell without the game ending.
    """

    kind = "atari"

    def __init__(self, game: str, num_envs: int, *, repeat_action_probability: float,
                 max_episode_frames: int, full_action_space: bool, noop_max: int,
                 frame_skip: int, screen_size: int, stack: int, fire_reset: bool,
                 fire_on_life_loss: bool | None = None, num_threads: int = 0) -> None:
        from ale_py import Action
        from ale_py.vector_env import AtariVectorEnv

        self.options = {"game": game, "repeat_action_probability": repeat_action_probability,
                        "max_num_frames_per_episode": max_episode_frames,
                        "full_action_space": full_action_space, "noop_max": noop_max,
                        "frameskip": frame_skip, "img_height": screen_size, "stack_num": stack,
                        "use_fire_reset": fire_reset}
        """The AtariVectorEnv arguments that vary (the others are fixed: grayscale, max-pool,
        same-step autoreset, no reward clipping or life-loss signal)."""
        self.env = AtariVectorEnv(
            game=game, num_envs=num_envs, num_threads=num_threads,
            max_num_frames_per_episode=max_episode_frames,
            repeat_action_probability=repeat_action_probability,
            full_action_space=full_action_space,
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, img_height=screen_size,
            img_width=screen_size, grayscale=True, stack_num=stack, frameskip=frame_skip,
            maxpool=True, noop_max=noop_max, episodic_life=False, life_loss_info=False,
            reward_clipping=False, use_fire_reset=fire_reset)
        self.num_envs = int(num_envs)
        actions = list(self.env.ale.get_action_set())
        self.fire_action = actions.index(Action.FIRE) if Action.FIRE in actions else None
        """FIRE's index in the game's action set (None where the game has none)."""
        self.fire_on_life_loss = fire_on_life_loss
        self.single_observation_space = self.env.single_observation_space
        self.single_action_space = self.env.single_action_space
        self.lives = np.zeros(self.num_envs, dtype=np.int64)
        self.life_lost = np.zeros(self.num_envs, dtype=bool)
        self.new_game = np.ones(self.num_envs, dtype=bool)
        """Where the last step (or the reset) started a new game."""

    def reset(self, seed: int | None) -> np.ndarray:
        obs, info = self.env.reset(seed=seed)
        self.lives = np.asarray(info["lives"], dtype=np.int64)
        self.life_lost = np.zeros(self.num_envs, dtype=bool)
        self.new_game = np.ones(self.num_envs, dtype=bool)
        return obs

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        obs, rew, terminated, truncated, info = self.env.step(actions)
        done = terminated | truncated
        lives = np.asarray(info["lives"], dtype=np.int64)
        # where a game ended, ``lives`` is already the next game's
        self.life_lost = (lives < self.lives) & ~done
        self.new_game = done
        self.lives = lives
        final_obs = obs
        if done.any():
            # info["final_obs"] is filled only at the rows that ended
            final_obs = obs.copy()
            final_obs[done] = info["final_obs"][done]
        return obs, rew, terminated, truncated, final_obs

    def get_state(self) -> None:
        return None  # AtariVectorEnv exposes no emulator snapshot

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        raise EnvError(
            "ale-py's AtariVectorEnv cannot restore a saved emulator state; a resumed Atari "
            "run starts fresh games (train in one go for bit-identical results)"
        )

    def close(self) -> None:
        self.env.close()


class AtariVecEnv(VecEnv):
    """A :class:`VecEnv` over :class:`AtariBackend` whose ``Transition.rew`` and
    ``terminated`` are the learner's signal (see :func:`configure`); ``episode_return`` and
    ``episode_length`` stay the full game's raw score and length."""

    clip_reward: bool = True
    terminal_on_life_loss: bool = False

    @property
    def fires_on_life_loss(self) -> bool:
        """Whether a copy's next step after a lost life presses FIRE (see :data:`DEFAULTS`)."""
        b = self._backend
        if b.fire_action is None:
            return False
        return self.terminal_on_life_loss if b.fire_on_life_loss is None else b.fire_on_life_loss

    def step(self, actions: np.ndarray) -> Transition:
        b = self._backend
        fire = b.life_lost | b.new_game
        if fire.any() and self.fires_on_life_loss:
            # the vector env steps every copy at once, so FIRE takes the copy's next step
            actions = np.array(actions, copy=True)
            actions[fire] = b.fire_action
        tr = super().step(actions)
        rew, terminated = tr.rew, tr.terminated
        if self.clip_reward:
            rew = np.sign(rew).astype(np.float32)  # Mnih et al. 2015: r ∈ {−1, 0, 1}
        if self.terminal_on_life_loss:
            # a lost life ends the learner's episode (no bootstrap); the game goes on
            terminated = terminated | self._backend.life_lost
        if rew is tr.rew and terminated is tr.terminated:
            return tr
        return tr._replace(rew=rew, terminated=terminated)


def make_atari_vec(env_id: str, num_envs: int = 1, seed: int | None = None, *,
                   repeat_action_probability: float | None = None,
                   max_episode_frames: int | None = None, num_threads: int = 0,
                   **preprocessing: Any) -> AtariVecEnv:
    """N copies of an ALE game on ``AtariVectorEnv``, ``(N, 4, 84, 84)`` uint8 observations.

    ``repeat_action_probability`` and ``max_episode_frames`` default to the id's registration
    (v5: 0.25 and 108,000; NoFrameskip-v4: 0.0 and 108,000); ``preprocessing`` overrides
    :data:`DEFAULTS` (``noop_max``, ``frame_skip``, ``screen_size``, ``stack``, ``fire_reset``,
    ``fire_on_life_loss``). ``num_threads`` 0 lets ale-py pick.
    """
    game, p, frames, full = _options(env_id, repeat_action_probability, max_episode_frames)
    opts = _preprocessing(preprocessing)
    backend = AtariBackend(game, num_envs, repeat_action_probability=p,
                           max_episode_frames=frames, full_action_space=full,
                           num_threads=num_threads, **opts)
    return AtariVecEnv(backend, env_id=env_id, seed=seed, rescale_actions=True)


def _preprocessing(options: dict[str, Any]) -> dict[str, Any]:
    bad = sorted(set(options) - set(DEFAULTS))
    if bad:
        raise EnvError(f"unknown Atari preprocessing option(s) {bad}; use {sorted(DEFAULTS)}")
    return {**DEFAULTS, **options}


def configure(venv: Any, cfg: Any) -> None:
    """Set the learner's signal of an Atari env from a Config's ``clip_reward`` and
    ``terminal_on_life_loss`` (no effect on other envs; ``venv`` may be wrapped). The latter
    also decides ``fire_on_life_loss`` where the env left it None; a Config that has a
    ``fire_on_life_loss`` field sets it outright."""
    inner = getattr(venv, "unwrapped", venv)
    if isinstance(inner, AtariVecEnv):
        inner.clip_reward = bool(getattr(cfg, "clip_reward", True))
        inner.terminal_on_life_loss = bool(getattr(cfg, "terminal_on_life_loss", False))
        if getattr(cfg, "fire_on_life_loss", None) is not None:
            inner.backend.fire_on_life_loss = bool(cfg.fire_on_life_loss)


def fires_on_life_loss(cfg: Any, option: bool | None = None) -> bool:
    """Whether an env made for a run with Config ``cfg`` presses FIRE after a lost life (games
    with FIRE): ``option`` where given, else the Config's own field, else its
    ``terminal_on_life_loss`` (the rule of :data:`DEFAULTS`)."""
    if option is None:
        option = getattr(cfg, "fire_on_life_loss", None)
    if option is None:
        option = getattr(cfg, "terminal_on_life_loss", False)
    return bool(option)


# ---------------------------------------------------------------------------- single env path
class FireReset(gym.Wrapper):
    """Press FIRE for one emulator frame after every reset, as AtariVectorEnv's
    ``use_fire_reset`` does (Gymnasium's AtariPreprocessing has no such option); it wraps the
    frameskip-1 game, below the preprocessing. Some games (Breakout) wait for FIRE to start."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._fire = env.unwrapped.get_action_meanings().index("FIRE")

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        obs, _, terminated, truncated, info = self.env.step(self._fire)
        if terminated or truncated:  # a game over on the first FIRE: start again
            obs, info = self.env.reset()
        return obs, info


class FireOnLifeLoss(gym.Wrapper):
    """After a lost life (the game going on) and at a game's first step press FIRE in place of
    the action, as :class:`AtariVecEnv` does with ``fire_on_life_loss``; it wraps the
    preprocessed env, so the press lasts one agent step (``frame_skip`` frames), the same on
    both paths."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._fire = env.unwrapped.get_action_meanings().index("FIRE")
        self._lives = 0
        self._lost = False

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._lives, self._lost = int(info["lives"]), True  # a new game: fire first
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, rew, terminated, truncated, info = self.env.step(self._fire if self._lost else action)
        lives = int(info["lives"])
        self._lost = lives < self._lives and not (terminated or truncated)
        self._lives = lives
        return obs, rew, terminated, truncated, info


def make_atari_env(env_id: str, *, repeat_action_probability: float | None = None,
                   max_episode_frames: int | None = None, render_mode: str | None = None,
                   **preprocessing: Any) -> gym.Env:
    """One ALE game with Gymnasium's ``AtariPreprocessing`` and ``FrameStackObservation``
    (zero padding, as the vector env), the same defaults as :func:`make_atari_vec`.

    Rewards are the game's (no clipping) and no life-loss signal is added (so
    ``fire_on_life_loss=None`` is False here). ``render_mode="rgb_array"`` makes ``render()``
    return the game's screen, ``(210, 160, 3)``, after each step's last frame. Against the vector
    env: the same frames for the same actions when ``noop_max=0`` (tests/unit/test_atari.py);
    the random no-op counts differ (Gymnasium draws 1..noop_max from the env's generator, ale-py
    0..noop_max−1 from its own), and so do the sticky-action draws' random streams.
    """
    from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

    _register_ale()
    game_of(env_id)  # the id checks
    _, p, frames, _ = _options(env_id, repeat_action_probability, max_episode_frames)
    opts = _preprocessing(preprocessing)
    base = gym.make(env_id, frameskip=1, repeat_action_probability=p,
                    max_num_frames_per_episode=frames, render_mode=render_mode)
    if opts["fire_reset"] and "FIRE" in base.unwrapped.get_action_meanings():
        base = FireReset(base)
    try:
        env: gym.Env = AtariPreprocessing(base, noop_max=opts["noop_max"],
                                          frame_skip=opts["frame_skip"],
                                          screen_size=opts["screen_size"],
                                          terminal_on_life_loss=False, grayscale_obs=True)
    except gym.error.DependencyNotInstalled:
        raise EnvError("Gymnasium's AtariPreprocessing needs OpenCV, which is not installed; "
                       f"{_INSTALL}, or use make_vec (ale-py's vector env needs none)") from None
    if opts["fire_on_life_loss"] and "FIRE" in base.unwrapped.get_action_meanings():
        env = FireOnLifeLoss(env)
    return FrameStackObservation(env, opts["stack"], padding_type="zero")


def make_recording_env(env_id: str, cfg: Any = None) -> gym.Env:
    """The single env that shows a trained agent playing ``env_id``: the game's screen through
    ``render()`` (``render_mode="rgb_array"``), observations preprocessed as in training, FIRE
    after a lost life as the run with Config ``cfg`` had it (:func:`fires_on_life_loss`)."""
    return make_atari_env(env_id, render_mode="rgb_array",
                          fire_on_life_loss=fires_on_life_loss(cfg))

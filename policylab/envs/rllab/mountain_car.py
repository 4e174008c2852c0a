"""rllab's Box2D Mountain Car (Duan et al. 2016), with Box2D's contact step ported (float64).

The model (rllab ``envs/box2d/models/mountain_car.xml.mako``): a 0.4 × 0.2 m box of density 5
(0.4 kg, I = m (0.4² + 0.2²) / 12), friction 0.0005, starts at (0, 0.05) on a static chain of 201
vertices ``y = 1 + sin((2x/W − 0.5)π)`` for x ∈ [−W/2, W/2] (track width W = 4, height 1: a
valley 0 … 2 m deep; chain friction 0.2, mixed √(0.0005 · 0.2) = 0.01), gravity (0, −10), time
step 0.05 s, 8 + 3 iterations. A force u ∈ [−1, 1] N pushes along the car's own x axis through
its centre. Observation (x, ẋ) of the car's centre; reward after the step ``−1 + y`` (the
centre's height); ends when ``x ≥ 0.6`` or ``|x| ≥ 2``; reset puts the car back at (0, 0.05), at
rest, with ẋ ~ U(−1, 1). The start pose overlaps the track by 0.05 m, so the first steps' contact
impulses push the car up and it hops.

The car moves by contact, so the step is Box2D's contact pipeline for this one case, ported in
:mod:`policylab.envs.rllab._contact`: broad phase (fat AABBs, displacement prediction), the
edge-polygon collider with the chain's ghost vertices, contact persistence and warm starting by
feature id, the sequential-impulse solver with friction and the two-point block solver, speed
clamps, the Baumgarte position passes, sleeping, and continuous collision (TOI sub-steps, which
do fire here: in about 1 step in 100 under random actions, more in the first steps' hop and
on landings; Box2D's trajectories change when its continuous collision is switched off).

Fidelity (measured against the ``Box2D`` package, ``tests/unit/test_rllab_mountain_car.py``):
one step from Box2D's exact state (pose, velocities, fat AABB, contacts with their impulses)
lands within 4e-4 of Box2D's next state (median 2e-6: Box2D computes in float32), through
contact switches, TOI sub-steps, sleeping and flight. Free-running
from the same start under the same actions, those differences are amplified where the car rocks
between its corners or bounces on a steep flank: over 50 steps 9 runs in 10 stay within
(1e-4 m, 1e-3 rad/s), the worst of 120 (a fast run on the narrowest track) within 7 mm in x
but 1.2 rad/s in ω (:data:`TRAJECTORY_TOL`, :data:`TRAJECTORY_TOL_P90`).

Exact state. Each copy's contact state (fat AABB, contact list, per contact its manifold's point
count, feature ids and accumulated impulses) is part of the env state, so ``get_state`` /
``set_state`` / ``subset`` are exact. Every reset builds a fresh world for that copy (no contacts,
no warm start), as the Box2D-backed version did (rllab keeps one world across episodes: its first
contacts of an episode may start warm; rllab's SI variant rebuilds the world as here).

Backends: ``"numpy"`` runs the plain-Python reference of :mod:`~policylab.envs.rllab._contact`
copy by copy (~1.2 ms per copy-step, ~0.8k steps/s); ``"numba"`` (default where numba is
installed) runs the same source compiled, with the same floats (~2.8 µs per copy-step in the
kernel, ~0.33M steps/s from 100 copies on one core, 1.2-1.3x the kernel before its exact culls
in the same run; the Box2D-backed version stepped ~40k). Of those ~2.8 µs (1,024 copies, random
actions), continuous collision takes ~0.8 µs (bounding the time of impact against the ~24
edges within reach of the car's path, a full TOI query for ~0.7 of them), the 8 velocity
sweeps over the ~3 touching contacts ~0.6 µs (a serial chain of sequential impulses), the face
test for the ~40 pointless contacts ~0.15 µs, the rest the full collider for ~5 contacts, the
solver's set-up, the position passes, broad phase and bookkeeping.
``tests/unit/test_rllab_mountain_car.py`` holds both backends to a recorded trajectory bit for
bit, so such speed-ups change no float.
The ``Box2D`` package is needed only by the tests that cross-check against it.
"""

from __future__ import annotations

import functools
import logging
import math
from types import ModuleType
from typing import Any, ClassVar

import numpy as np

from policylab.envs.render import BLACK, FLAG, GROUND, LIMIT, Canvas
from policylab.envs.rllab import _contact as ct
from policylab.envs.rllab.base import RllabVectorEnv
from policylab.errors import EnvError

_log = logging.getLogger(__name__)

GOAL_X, MAX_X = 0.6, 2.0
HEIGHT_BONUS = 1.0
# |native − Box2D| of (x, y, angle, ẋ, ẏ, ω) (m, rad, m/s, rad/s) over 50 steps from the same
# start under the same actions, 120 runs (tests/unit/test_rllab_mountain_car.py): the worst run
# (tolerance ~2x its measured (7e-3, 3e-3, 0.06, 0.12, 0.53, 1.2)) and the 90th percentile of
# the runs (~10x its measured (1e-4, 3e-5, 3e-4, 2e-4, 1e-4, 1e-3)); one step from Box2D's
# exact state: ~3x the worst measured 3.7e-4 (7,200 steps)
TRAJECTORY_TOL = (0.02, 0.01, 0.15, 0.3, 1.0, 2.5)
TRAJECTORY_TOL_P90 = (1e-3, 3e-4, 3e-3, 2e-3, 1e-3, 1e-2)
ONE_STEP_TOL = 1e-3

# contact-state arrays per copy: name -> (shape after N, dtype)
_CONTACT = {
    "fat": ((4,), np.float64),  # the car's fat AABB: lower x, lower y, upper x, upper y
    "order": ((ct.NE,), np.int64),  # the contact list, head first (edge indices)
    "ncon": ((), np.int64),  # its length
    "npts": ((ct.NE,), np.int64),  # per edge: manifold point count
    "cid": ((ct.NE, 2), np.int64),  # per edge and point: contact feature id (b2ContactID.key)
    "cimp": ((ct.NE, 4), np.float64),  # per edge: normal impulses (2), tangent impulses (2)
}


@functools.cache
def _warn_slow_once() -> None:
    _log.warning("MountainCar steps its plain-Python contact code (~1k steps/s); "
                 "install numba (a policylab dependency) for its compiled kernel (~300x faster)")


class MountainCarVectorEnv(RllabVectorEnv):
    """rllab ``MountainCarEnv``: drive the car out of the valley to x ≥ 0.6."""

    param_names = ("track_width",)
    nominal_params = (4.0,)
    # rllab's mountain_car.xml.mako with noise: track_width = 4 + U(−1, 1)
    param_ranges: ClassVar[dict[str, tuple[float, float]]] = {"track_width": (3.0, 5.0)}
    body_names = ("x", "y", "angle", "x_dot", "y_dot", "omega", "sleep_time")
    obs_size = 2
    position_obs = (0,)
    act_high = 1.0
    has_kernels = True
    metadata: ClassVar[dict[str, Any]] = {**RllabVectorEnv.metadata, "render_fps": 20}  # 0.05 s

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.backend == "numba" and ct.compiled() is None:
            if kwargs.get("backend") == "numba":
                raise EnvError("the numba contact kernels could not be compiled; pass "
                               "backend='numpy'")
            self.backend = "numpy"
        if self.backend == "numpy" and kwargs.get("backend", "auto") == "auto":
            _warn_slow_once()

    def _alloc(self, n: int) -> None:
        super()._alloc(n)
        for name, (shape, dtype) in _CONTACT.items():
            setattr(self, f"_{name}", np.zeros((n, *shape), dtype=dtype))

    def _mod(self) -> ModuleType:
        """The contact code: compiled (numba backend) or the plain reference."""
        if self.backend == "numba":
            mod = ct.compiled()
            if mod is not None:
                return mod
        return ct

    def _initial_bodies(self, rng: np.random.Generator, params: np.ndarray) -> np.ndarray:
        xvel = float(rng.uniform(-1.0, 1.0))
        return np.array([0.0, ct.START_Y, 0.0, xvel, 0.0, 0.0, 0.0])

    def _on_reset(self, idx: np.ndarray) -> None:
        super()._on_reset(idx)
        # a fresh world per reset copy: no contacts yet, the creation fat AABB, first pairs
        self._mod().reset_copies(self.state, self._fat, self._order, self._ncon, self._npts,
                                 self._cid, self._cimp, np.asarray(idx, dtype=np.int64))

    def _physics(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.num_envs
        rew, done = np.empty(n), np.empty(n, dtype=bool)
        if getattr(self, "_scratch", None) is None:  # kept across steps: ~60 kB not re-zeroed
            self._scratch = ct.scratch()
        self._mod().physics_loop(self.state, self._fat, self._order, self._ncon, self._npts,
                                 self._cid, self._cimp, np.ascontiguousarray(u, dtype=np.float64),
                                 GOAL_X, MAX_X, rew, done, *self._scratch)
        return rew, done

    def _kernel_step(self, u: np.ndarray, horizon: int, rew: np.ndarray, term: np.ndarray,
                     trunc: np.ndarray, obs: np.ndarray) -> int:
        u = np.minimum(np.maximum(u, -self.act_high), self.act_high)
        rew[:], term[:] = self._physics(u)
        self.steps += 1
        trunc[:] = False if horizon < 0 else self.steps >= horizon
        obs[:] = self._full_obs(self.state)[:, self._obs_idx]
        return int(np.count_nonzero(term | trunc))

    def _full_obs(self, state: np.ndarray) -> np.ndarray:
        return state[[1, 4]].T

    def render_copy(self, i: int) -> np.ndarray:
        """Copy ``i`` as a 600 × 400 picture: the sine chain of its track width, the goal flag
        at x = 0.6, the limit x = −2, and the car's box at its pose (x, y, angle)."""
        s = self.state[:, i]
        width, x, y, angle = s[0], s[1], s[2], s[3]
        widest = self.param_ranges["track_width"][1] if self.randomize_params else width
        half = max(0.5 * max(widest, width), MAX_X) + 0.25
        cv = Canvas(600, 400, (-half, half), ycenter=1.0)
        k = np.arange(-ct.M_HALF, ct.M_HALF + 1) / ct.M_HALF
        chain = np.stack([0.5 * k * width, ct.TRACK_Y + np.sin((k - 0.5) * np.pi)], axis=1)
        bottom = ct.TRACK_Y - 3.0
        cv.polygon([*chain, (chain[-1, 0], bottom), (chain[0, 0], bottom)], GROUND)
        cv.line(chain, BLACK, width=2)
        cv.line([(-MAX_X, 0.0), (-MAX_X, 2.2)], LIMIT, width=2)
        gy = ct.TRACK_Y + math.sin((2.0 * GOAL_X / width - 0.5) * math.pi)
        cv.line([(GOAL_X, gy), (GOAL_X, gy + 0.45)], BLACK, width=2)
        cv.polygon([(GOAL_X, gy + 0.45), (GOAL_X, gy + 0.33), (GOAL_X + 0.22, gy + 0.39)], FLAG)
        cv.box(x, y, angle, 2.0 * ct.HX, 2.0 * ct.HY, BLACK)
        return cv.frame()

    # --- exact state: the contact arrays are (N, ...) extras ------------------------------------
    def _extra_state(self) -> dict[str, np.ndarray]:
        extra = super()._extra_state()
        for name in _CONTACT:
            extra[name] = getattr(self, f"_{name}").copy()
        return extra

    def set_state_arrays(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        missing = [k for k in _CONTACT if k not in arrays]
        if missing:
            raise EnvError(
                f"the saved MountainCar state has no {', '.join(missing)} (saved by an older "
                "Box2D-backed version?); restore a state saved by this version"
            )
        super().set_state_arrays({k: v for k, v in arrays.items() if k not in _CONTACT}, meta)
        for name, (shape, dtype) in _CONTACT.items():
            setattr(self, f"_{name}",
                    np.array(arrays[name], dtype=dtype).reshape(self.num_envs, *shape))

"""rllab's Box2D cart-poles (Duan et al. 2016): Cart-Pole Balancing and Cart-Pole Swing Up.

The model (rllab ``envs/box2d/models/cartpole.xml.mako``): a cart, a box 4/√12 × 3/√12 m of
density 1 (m_c = 1 kg, I_c = m_c (w² + h²) / 12), slides on a static track through a prismatic
joint along (1, 0) (which also holds its angle); a pole, a 0.1 × ℓ rectangle of density 1
(m_p = 0.1 ℓ, I_p = m_p (ℓ² + 0.1²) / 12 about its centre, ℓ = 1), hangs on a revolute joint at
the cart's top centre. Gravity (0, −10) (pybox2d ignores rllab's ``allow_sleeping`` argument and
keeps its default), time step 0.05 s, 8 velocity and 3 position iterations, warm starting; the
force u ∈ [−10, 10] N acts through the cart's centre along the cart's x axis. No contact ever
acts (the pole and the track share collision group −1; jointed bodies do not collide).

θ is the pole's Box2D angle: 0 upright, counter-clockwise positive (θ > 0 leans toward −x), not
wrapped; observation (x, ẋ, θ, θ̇).

The step is Box2D's, ported (:mod:`policylab.envs.rllab._solver`): island order pole, cart;
joint order revolute, prismatic. With the track static the prismatic joint's rows reduce to
"cancel the cart's vertical and angular velocity" (velocity pass) and "put the cart back on
the track at angle 0" (position pass), with Box2D's impulses and early-exit tests kept.

Reset (rllab's ``reset``): every body goes back to its construction pose and rest, then only the
cart's x and ẋ and the pole's θ and θ̇ are overwritten. The pole's pivot stays at x = 0 with its
centre of mass at rest, so the joint starts violated by x₀ and by the pivot's velocity; the first
step's impulses and position correction repair it (in Balancing θ moves by ~1.44 x₀, up to
0.17 rad). ``reset_mode="rllab"`` (default) reproduces it: the paper's numbers were most likely
produced with it. ``reset_mode="consistent"`` puts the pivot on the cart and gives the pole the
rigid-body velocity of (ẋ, θ̇) instead.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from policylab.envs.render import AXLE, BLACK, LIMIT, POLE, TRACK, Canvas
from policylab.envs.rllab._solver import ANGULAR_SLOP, LINEAR_SLOP, MAX_ROTATION, MAX_TRANSLATION
from policylab.envs.rllab.base import RllabVectorEnv, numba_kernels

CART_W = 4.0 / math.sqrt(12.0)
CART_H = 3.0 / math.sqrt(12.0)
CART_M = 1.0 * CART_W * CART_H  # density 1
CART_I = CART_M * (CART_W**2 + CART_H**2) / 12.0
POLE_W = 0.1
DT = 0.05
VEL_ITERS, POS_ITERS = 8, 3
GRAVITY = -10.0

# rows of state after the parameter row (pole_length)
_X, _CY, _CA, _XD, _CVY, _CW, _PX, _PY, _TH, _PVX, _PVY, _THD = range(1, 13)


def pole_mass(length: Any) -> Any:
    """m_p = density · width · ℓ (density 1)."""
    return POLE_W * length


def pole_inertia(length: Any) -> Any:
    """I_p about the pole's centre: m_p (ℓ² + w²) / 12."""
    return pole_mass(length) * (length * length + POLE_W * POLE_W) / 12.0


def _clamp_speeds(cvx: np.ndarray, pvx: np.ndarray, pvy: np.ndarray, pw: np.ndarray) -> None:
    """Box2D's limits of 2 m and π/2 rad per step (rarely reached: 40 m/s, 31 rad/s)."""
    vmax = MAX_TRANSLATION / DT
    cvx *= np.where(np.abs(cvx) > vmax, vmax / np.maximum(np.abs(cvx), vmax), 1.0)
    speed = np.sqrt(pvx * pvx + pvy * pvy)
    ratio = np.where(speed > vmax, vmax / np.maximum(speed, vmax), 1.0)
    pvx *= ratio
    pvy *= ratio
    wmax = MAX_ROTATION / DT
    pw *= np.where(np.abs(pw) > wmax, wmax / np.maximum(np.abs(pw), wmax), 1.0)


class CartPoleVectorEnv(RllabVectorEnv):
    """Shared model of Balancing and Swing Up; subclasses give reset, reward and termination."""

    param_names = ("pole_length",)
    nominal_params = (1.0,)
    # rllab's cartpole.xml.mako with noise: pole_height += (U(0, 1) − 0.5) · pole_height
    param_ranges: ClassVar[dict[str, tuple[float, float]]] = {"pole_length": (0.5, 1.5)}
    body_names = ("x", "cart_cy", "cart_angle", "x_dot", "cart_vy", "cart_omega",
                  "pole_cx", "pole_cy", "theta", "pole_vx", "pole_vy", "theta_dot")
    warm_names = ("rev_px", "rev_py", "pri_perp", "pri_angular")
    obs_size = 4
    position_obs = (0, 2)  # rllab's position_only: xpos of the cart, apos of the pole
    act_high = 10.0
    reset_modes = ("rllab", "consistent")
    has_kernels = True
    _task: ClassVar[int] = 0  # the kernels' task code (_kernels.BALANCING / SWINGUP)
    # U(low, high) of (x, ẋ, θ, θ̇) at reset
    reset_low: ClassVar[tuple[float, ...]] = ()
    reset_high: ClassVar[tuple[float, ...]] = ()
    x_limit: ClassVar[float] = 2.4  # |x| past which the episode ends (drawn on the track)
    metadata: ClassVar[dict[str, Any]] = {**RllabVectorEnv.metadata, "render_fps": round(1 / DT)}

    def _initial_bodies(self, rng: np.random.Generator, params: np.ndarray) -> np.ndarray:
        ell = float(params[0])
        # rng.uniform(low, high) is low + (high − low) · random(): the same draws, without its
        # per-call argument checks (resets dominate a quickly failing random policy's step)
        lo, hi = self.reset_low, self.reset_high
        u0, u1, u2, u3 = rng.random(4).tolist()
        x, xd = lo[0] + (hi[0] - lo[0]) * u0, lo[1] + (hi[1] - lo[1]) * u1
        th, thd = lo[2] + (hi[2] - lo[2]) * u2, lo[3] + (hi[3] - lo[3]) * u3
        h = 0.5 * ell
        pivot_x, pvx, pvy = 0.0, 0.0, 0.0
        if self.reset_mode == "consistent":
            # pivot on the cart; pole centre moves with the cart plus ω × r
            pivot_x, pvx, pvy = x, xd - thd * h * math.cos(th), -thd * h * math.sin(th)
        px = pivot_x - h * math.sin(th)
        py = CART_H + h * math.cos(th)
        return [x, CART_H / 2, 0.0, xd, 0.0, 0.0, px, py, th, pvx, pvy, thd]  # type: ignore

    def _physics(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One Box2D step, with the prismatic joint's rows solved in closed form.

        Between steps the prismatic joint leaves the cart exactly on the track (y = h/2, angle
        0, v_y = ω = 0: each of its passes ends the velocity and position phases), so the
        revolute arm on the cart is the constant r_A = (0, h/2). Within a velocity sweep the
        prismatic row then cancels what the revolute row just gave the cart's v_y and ω, and
        adds exactly that to its own accumulated impulse; in sweeps 2-8 only the relative
        velocity ``v_pole,x − v_cart,x`` enters the revolute row. The arithmetic is Box2D's
        sequence of impulses (same values in exact arithmetic), with fewer array operations.
        """
        if self.backend == "numba":  # the same step, compiled (policylab.envs.rllab._kernels)
            rew, done = np.empty(self.num_envs), np.empty(self.num_envs, dtype=bool)
            numba_kernels().cartpole_physics(self.state, self._rev_px, self._rev_py,
                                             self._pri_perp, self._pri_angular, u, self._task,
                                             rew, done)
            return rew, done
        s = self.state
        ell = s[0]
        h = 0.5 * ell
        mc, ic, ra = 1.0 / CART_M, 1.0 / CART_I, CART_H / 2  # cart inverses, |r_A|
        mp, ip = 1.0 / pole_mass(ell), 1.0 / pole_inertia(ell)
        x, cvx = s[_X], s[_XD]
        pcx, pcy, pa, pvx, pvy, pw = s[_PX], s[_PY], s[_TH], s[_PVX], s[_PVY], s[_THD]
        jx, jy, kx, ky = self._rev_px, self._rev_py, self._pri_perp, self._pri_angular
        c0, c1 = mc + mp + ic * ra * ra, mc + mp  # K's constant parts

        # 1. forces (the cart's angle is 0: u acts along x) and gravity
        cvx += DT * (mc * u)
        pvy += DT * GRAVITY
        cvy = DT * GRAVITY
        # 2. revolute: arms, K⁻¹ (negated, so impulse = b · Cdot), warm start; then prismatic's
        rbx, rby = h * np.sin(pa), -h * np.cos(pa)
        k11, k12, k22 = c0 + ip * rby * rby, -ip * rby * rbx, c1 + ip * rbx * rbx
        det = 1.0 / (k11 * k22 - k12 * k12)
        b11, b12, b22 = -det * k22, det * k12, -det * k11
        qbx, qby = ip * rbx, ip * rby
        cvx -= mc * jx
        cvy = cvy - mc * jy + mc * kx
        cw = ic * ra * jx + ic * ky
        pvx += mp * jx
        pvy += mp * jy
        pw += qbx * jy - qby * jx
        # 3. sweep 1: the cart still moves vertically and turns
        cdx = pvx - pw * rby - cvx + cw * ra  # Cdot = v_B + ω_B × r_B − v_A − ω_A × r_A
        cdy = pvy + pw * rbx - cvy
        ix, iy = b11 * cdx + b12 * cdy, b12 * cdx + b22 * cdy
        jx += ix
        jy += iy
        cvx -= mc * ix
        pvx += mp * ix
        pvy += mp * iy
        pw += qbx * iy - qby * ix
        kx -= (cvy - mc * iy) * CART_M  # prismatic: df = K⁻¹(−Cdot) = −(v_y m, ω I)
        ky -= (cw + ic * ra * ix) * CART_I
        # sweeps 2..8: prismatic takes iy into its perpendicular and −r_A ix into its angular
        # impulse; only rel = v_pole,x − v_cart,x enters the revolute row
        rel = pvx - cvx
        sx, sy = np.zeros_like(pvx), np.zeros_like(pvx)
        ms = mp + mc
        for _ in range(VEL_ITERS - 1):
            cdx = rel - pw * rby
            cdy = pvy + pw * rbx
            ix = b11 * cdx + b12 * cdy
            iy = b12 * cdx + b22 * cdy
            rel += ms * ix
            pvy += mp * iy
            pw += qbx * iy - qby * ix
            sx += ix
            sy += iy
        jx += sx
        jy += sy
        kx += sy
        ky -= ra * sx
        cvx -= mc * sx
        pvx += mp * sx
        # 4. positions (the cart's y and angle stay: v_y = ω = 0); Box2D's speed clamps
        if (np.abs(cvx) > MAX_TRANSLATION / DT).any() or (
            (pvx * pvx + pvy * pvy > (MAX_TRANSLATION / DT) ** 2).any()
            or (np.abs(pw) > MAX_ROTATION / DT).any()
        ):
            _clamp_speeds(cvx, pvx, pvy, pw)
        pcx += DT * pvx
        pcy += DT * pvy
        pa += DT * pw
        x += DT * cvx
        # 5. position correction; per copy until both joints are within the slop
        active: np.ndarray | None = None
        for _ in range(POS_ITERS):
            rbx, rby = h * np.sin(pa), -h * np.cos(pa)
            cx = pcx + rbx - x  # C = c_B + r_B − c_A − r_A, c_A + r_A = (x, cart height)
            cy = pcy + rby - CART_H
            ok = cx * cx + cy * cy <= LINEAR_SLOP * LINEAR_SLOP
            k11, k12, k22 = c0 + ip * rby * rby, -ip * rby * rbx, c1 + ip * rbx * rbx
            det = 1.0 / (k11 * k22 - k12 * k12)
            ix = -det * (k22 * cx - k12 * cy)
            iy = -det * (k11 * cy - k12 * cx)
            if active is not None:
                ix *= active
                iy *= active
            x -= mc * ix
            # the revolute moved the cart by (−m⁻¹ iy) in y and (I⁻¹ r_A ix) in angle: the
            # prismatic's error test, then its correction puts both back
            ok &= (np.abs(mc * iy) <= LINEAR_SLOP) & (np.abs(ic * ra * ix) <= ANGULAR_SLOP)
            pcx += mp * ix
            pcy += mp * iy
            pa += ip * (rbx * iy - rby * ix)
            active = ~ok if active is None else active & ~ok
            if not active.any():
                break
        return self._reward_done(u)

    def _full_obs(self, state: np.ndarray) -> np.ndarray:
        return state[[_X, _XD, _TH, _THD]].T

    def render_copy(self, i: int) -> np.ndarray:
        """Copy ``i`` as a 600 × 400 picture: the track bar through the cart's centre with the
        x limits marked, the cart at its pose, the pole hinged at the cart's top centre at θ.

        The pole is drawn from the hinge at the observed θ: right after an rllab-mode reset its
        body still sits off the hinge (the first step's joint correction moves it there).
        """
        s = self.state[:, i]
        ell, x, cy, ca, th = s[0], s[_X], s[_CY], s[_CA], s[_TH]
        half = self.x_limit + 1.0
        cv = Canvas(600, 400, (-half, half), ycenter=1.0)
        cv.box(0.0, CART_H / 2, 0.0, 2 * half + 1.0, 0.2, TRACK)  # the static track body
        for lim in (-self.x_limit, self.x_limit):
            cv.line([(lim, CART_H / 2 - 0.3), (lim, CART_H / 2 + 0.3)], LIMIT, width=3)
        cv.box(x, cy, ca, CART_W, CART_H, BLACK)
        px, py = x - 0.5 * CART_H * math.sin(ca), cy + 0.5 * CART_H * math.cos(ca)
        cv.bar((px, py), (px - ell * math.sin(th), py + ell * math.cos(th)), POLE_W, POLE)
        cv.circle(px, py, 0.06, AXLE)
        return cv.frame()

    def _kernel_step(self, u: np.ndarray, horizon: int, rew: np.ndarray, term: np.ndarray,
                     trunc: np.ndarray, obs: np.ndarray) -> int:
        return numba_kernels().cartpole_step(
            self.state, self._rev_px, self._rev_py, self._pri_perp, self._pri_angular, u,
            self.act_high, self._task, self._obs_idx, self.steps, horizon, rew, term, trunc, obs)

    def _kernel_reset(self, idx: np.ndarray, obs: np.ndarray) -> bool:
        ptrs = self._rng_pointers()
        if ptrs is None:
            return False
        lo, hi = self.param_ranges["pole_length"]
        numba_kernels().cartpole_reset(
            self.state, self._rev_px, self._rev_py, self._pri_perp, self._pri_angular,
            self.steps, idx, ptrs[0], ptrs[1], self.reset_low, self.reset_high,
            bool(self.randomize_params), lo, hi, self.nominal_params[0],
            self.reset_mode == "consistent", self._obs_idx, obs)
        return True

    def _reward_done(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class CartPoleBalancingVectorEnv(CartPoleVectorEnv):
    """rllab ``CartpoleEnv``: keep the pole up.

    Reward after the step ``10 − (1 − cos θ) − 10⁻⁵ u²`` (0 on the terminal step); ends when
    ``|x| > 2.4`` or ``|θ| > 0.2``; reset ``(x, ẋ, θ, θ̇) ~ U(−0.05 b, 0.05 b)``,
    ``b = (2.4, 4, 0.2, 4)``.
    """

    reset_low = (-0.12, -0.2, -0.01, -0.2)
    reset_high = (0.12, 0.2, 0.01, 0.2)

    def _reward_done(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, th = self.state[_X], self.state[_TH]
        done = (np.abs(x) > 2.4) | (np.abs(th) > 0.2)
        notdone = 1.0 - done
        reward = notdone * 10.0 - notdone * (1.0 - np.cos(th)) - notdone * (1e-5 * u * u)
        return reward, done


class CartPoleSwingUpVectorEnv(CartPoleVectorEnv):
    """rllab ``CartpoleSwingupEnv`` (Duan et al.'s "Inverted Pendulum"): swing the pole up.

    Reward after the step ``cos θ``, ``−100`` on termination; ends when ``|x| > 3``; reset
    ``x ~ U(−1, 1)``, ``ẋ ~ U(−2, 2)``, ``θ ~ U(π − 1, π + 1)``, ``θ̇ ~ U(−3, 3)``.
    """

    reset_low = (-1.0, -2.0, math.pi - 1.0, -3.0)
    reset_high = (1.0, 2.0, math.pi + 1.0, 3.0)
    x_limit = 3.0
    _task = 1  # _kernels.SWINGUP

    def _reward_done(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, th = self.state[_X], self.state[_TH]
        done = np.abs(x) > 3.0
        return np.where(done, -100.0, np.cos(th)), done

"""rllab's Box2D double pendulum, Duan et al.'s "Acrobot Swing Up" (``DoublePendulumEnv``).

The model (rllab ``envs/box2d/models/double_pendulum.xml.mako``): two links, each a 0.1 × ℓ
rectangle of density 5 (m = 0.5 ℓ, I = m (ℓ² + 0.1²) / 12 about its centre, ℓ = 1); link 1 hangs
from a revolute joint at the origin on the static ground, link 2 from a revolute joint at link 1's
far end (the elbow). Only the elbow is driven: rllab's torque control enables the elbow motor at
speed ±10⁵ rad/s with maximum torque ``|u|``, u ∈ [−50, 50] N·m, so the motor always pushes
with ``|u|`` in the sign of u. Gravity (0, −10); time step 0.01 s with 20 velocity and 20 position
iterations, 2 Box2D steps per env step (``frame_skip=2``: 0.02 s). No contacts act.

Angles are Box2D's absolute body angles (0 hanging down, counter-clockwise positive). The
observation is rllab's ``(sin θ₁, cos θ₁, θ̇₁, sin θ₂, cos θ₂, θ̇₂)``; its position entries (LS)
are the four sin/cos. The reward after the step is rllab's ``−‖tip − (0, 2ℓ)‖`` where rllab's
``get_tip_pos`` computes the tip as ``elbow + (−ℓ sin θ₂, −ℓ cos θ₂)``: the true tip mirrored in
x about the elbow (the true one is ``elbow + (ℓ sin θ₂, −ℓ cos θ₂)``). Both agree when link 2 is
vertical; the reward is kept as rllab computes it, since the paper's numbers come from it.
Never terminates; reset θ ~ N(0, 0.1²), θ̇ ~ N(0, 0.01²) per link.

The step is Box2D's, ported (:mod:`policylab.envs.rllab._solver`): island body order link 2,
link 1; joint order elbow, shoulder. rllab's reset writes the links' angles and angular
velocities but leaves their positions and linear velocities at the hanging construction pose, so
the elbow joint starts violated by up to ~0.1 ℓ (``reset_mode="rllab"``, the default);
``reset_mode="consistent"`` places and moves the links as the drawn angles and rates imply.

The step's sin and cos (arms, observation, reward) are :func:`policylab.envs.rllab._trig.sincos`,
a polynomial within 1 ulp that the Numba kernel runs too, so the two backends agree bit for bit
(the reset's draws use ``math.sin`` / ``math.cos``: both backends reset here).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from policylab.envs.render import JOINT, LIMIT, LINK, TRACK, Canvas
from policylab.envs.rllab._solver import (
    LINEAR_SLOP,
    Body,
    integrate_position,
    integrate_velocity,
)
from policylab.envs.rllab._trig import sincos
from policylab.envs.rllab.base import RllabVectorEnv, numba_kernels
from policylab.errors import EnvError

DENSITY, WIDTH = 5.0, 0.1
DT, FRAME_SKIP = 0.01, 2
VEL_ITERS, POS_ITERS = 20, 20
GRAVITY = -10.0
GROUND = (0.0, -0.1)  # the static track's centre; the shoulder is at the origin
MAX_TORQUE = 50.0
MOTOR_SPEED = 1e5
_RESET_STD = np.array([0.1, 0.1, 0.01, 0.01])  # θ₁, θ₂, θ̇₁, θ̇₂

_C1X, _C1Y, _A1, _V1X, _V1Y, _W1, _C2X, _C2Y, _A2, _V2X, _V2Y, _W2 = range(1, 13)


def link_mass(length: np.ndarray | float) -> np.ndarray | float:
    return DENSITY * WIDTH * length


def link_inertia(length: np.ndarray | float) -> np.ndarray | float:
    return link_mass(length) * (length * length + WIDTH * WIDTH) / 12.0


class AcrobotVectorEnv(RllabVectorEnv):
    """rllab ``DoublePendulumEnv``: swing the tip of the two-link pendulum up to (0, 2ℓ)."""

    param_names = ("link_length",)
    nominal_params = (1.0,)
    # rllab's DoublePendulumEnv with noise: link_len = (U(0, 1) − 0.5) + 1
    param_ranges: ClassVar[dict[str, tuple[float, float]]] = {"link_length": (0.5, 1.5)}
    body_names = ("link1_cx", "link1_cy", "theta1", "link1_vx", "link1_vy", "theta1_dot",
                  "link2_cx", "link2_cy", "theta2", "link2_vx", "link2_vy", "theta2_dot")
    warm_names = ("elbow_px", "elbow_py", "shoulder_px", "shoulder_py")
    obs_size = 6
    position_obs = (0, 1, 3, 4)  # rllab's position_only: the apos entries (sin and cos)
    act_high = MAX_TORQUE
    reset_modes = ("rllab", "consistent")
    has_kernels = True
    metadata: ClassVar[dict[str, Any]] = {**RllabVectorEnv.metadata,
                                          "render_fps": round(1 / (DT * FRAME_SKIP))}

    def __init__(self, *args: Any, max_torque: float = MAX_TORQUE, **kwargs: Any) -> None:
        # rllab's released model drives the elbow with |u| <= 50 N m; its file keeps a
        # commented-out +-3 range, which the paper's random acrobot matches (bench/differences.yaml)
        if not (isinstance(max_torque, (int, float)) and math.isfinite(max_torque)
                and max_torque > 0):
            raise EnvError(f"max_torque must be a positive number of N m, got {max_torque!r}; "
                           f"pass e.g. {MAX_TORQUE} (rllab's released model) or 3.0.")
        self.act_high = float(max_torque)  # the action space and the clip follow it
        super().__init__(*args, **kwargs)

    def _initial_bodies(self, rng: np.random.Generator, params: np.ndarray) -> list[float]:
        ell = float(params[0])
        th1, th2, w1, w2 = (rng.standard_normal(4) * _RESET_STD).tolist()
        h = 0.5 * ell
        c1 = (h * math.sin(th1), -h * math.cos(th1))
        v1 = v2 = (0.0, 0.0)
        if self.reset_mode == "consistent":
            elbow = (ell * math.sin(th1), -ell * math.cos(th1))
            v1 = (-w1 * c1[1], w1 * c1[0])
            r2 = (h * math.sin(th2), -h * math.cos(th2))
            c2 = (elbow[0] + r2[0], elbow[1] + r2[1])
            ve = (-w1 * elbow[1], w1 * elbow[0])
            v2 = (ve[0] - w2 * r2[1], ve[1] + w2 * r2[0])
        else:  # origins stay at the hanging pose: link 2's origin (the elbow) at (0, −ℓ)
            c2 = (h * math.sin(th2), -ell - h * math.cos(th2))
        return [c1[0], c1[1], th1, v1[0], v1[1], w1, c2[0], c2[1], th2, v2[0], v2[1], w2]

    def _physics(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.backend == "numba":  # the same step, compiled (policylab.envs.rllab._kernels)
            rew = np.empty(self.num_envs)
            numba_kernels().acrobot_physics(self.state, self._elbow_px, self._elbow_py,
                                            self._shoulder_px, self._shoulder_py, u, rew)
            return rew, self._never
        s = self.state
        ell = s[0]
        mi, ii = 1.0 / link_mass(ell), 1.0 / link_inertia(ell)
        link1 = Body(s[_C1X], s[_C1Y], s[_A1], s[_V1X], s[_V1Y], s[_W1], mi, ii)
        link2 = Body(s[_C2X], s[_C2Y], s[_A2], s[_V2X], s[_V2Y], s[_W2], mi, ii)
        h = 0.5 * ell
        motor = DT * u  # the elbow motor's impulse per Box2D step (see _velocity_phase)
        for _ in range(FRAME_SKIP):
            integrate_velocity(link2, DT, 0.0, GRAVITY)
            integrate_velocity(link1, DT, 0.0, GRAVITY)
            self._velocity_phase(link1, link2, h, mi, ii, motor)
            integrate_position(link2, DT)
            integrate_position(link1, DT)
            self._position_phase(link1, link2, h, mi, ii)
        return -self.tip_distance(s), self._never

    @staticmethod
    def _position_phase(l1: Body, l2: Body, h: np.ndarray, m: Any, i: Any) -> None:
        """Box2D's position iterations (elbow, then shoulder), per copy until both are solved.

        ``b2RevoluteJoint::SolvePositionConstraints`` for these two joints: each pass corrects by
        ``−K⁻¹ C`` with fresh arms, and a copy stops once both errors, measured before their
        corrections, are within 0.005 m.
        """
        active: np.ndarray | None = None
        slop2 = LINEAR_SLOP * LINEAR_SLOP
        for _ in range(POS_ITERS):
            # elbow: r_A = R(θ₁)(0, −h), r_B = R(θ₂)(0, h), C = c₂ + r_B − c₁ − r_A
            s1, c1 = sincos(l1.a)
            s2, c2 = sincos(l2.a)
            rax, ray = h * s1, -h * c1
            rbx, rby = -h * s2, h * c2
            cx = l2.cx + rbx - l1.cx - rax
            cy = l2.cy + rby - l1.cy - ray
            ok = cx * cx + cy * cy <= slop2
            k11 = 2 * m + i * (ray * ray + rby * rby)
            k12 = -i * (rax * ray + rbx * rby)
            k22 = 2 * m + i * (rax * rax + rbx * rbx)
            det = 1.0 / (k11 * k22 - k12 * k12)
            ix = det * (k12 * cy - k22 * cx)
            iy = det * (k12 * cx - k11 * cy)
            if active is not None:
                ix *= active
                iy *= active
            l1.cx -= m * ix
            l1.cy -= m * iy
            l1.a -= i * (rax * iy - ray * ix)
            l2.cx += m * ix
            l2.cy += m * iy
            l2.a += i * (rbx * iy - rby * ix)
            # shoulder (ground anchor at the origin): r₁ = R(θ₁)(0, h), C = c₁ + r₁
            s1, c1 = sincos(l1.a)
            r1x, r1y = -h * s1, h * c1
            cx = l1.cx + r1x
            cy = l1.cy + r1y
            ok &= cx * cx + cy * cy <= slop2
            k11 = m + i * r1y * r1y
            k12 = -i * r1x * r1y
            k22 = m + i * r1x * r1x
            det = 1.0 / (k11 * k22 - k12 * k12)
            ix = det * (k12 * cy - k22 * cx)
            iy = det * (k12 * cx - k11 * cy)
            if active is not None:
                ix *= active
                iy *= active
            l1.cx += m * ix
            l1.cy += m * iy
            l1.a += i * (r1x * iy - r1y * ix)
            active = ~ok if active is None else active & ~ok
            if not active.any():
                break

    def _velocity_phase(self, l1: Body, l2: Body, h: np.ndarray, m: Any, i: Any,
                        motor: np.ndarray) -> None:
        """Warm start and 20 sequential-impulse sweeps (elbow row, then shoulder row).

        Same impulses as Box2D's in exact arithmetic, with fewer array operations:

        - the motor (speed ±10⁵ rad/s, |impulse| ≤ h |u|) saturates in the first sweep and
          stays saturated, so whatever its warm start was, it delivers exactly h·u per step;
          that is applied once, before the first sweep (additive changes commute);
        - each shoulder row leaves link 1's pivot at rest, so from sweep 2 on link 1's linear
          velocity is ``−ω₁ × r₁`` and a sweep is a linear map of (ω₁, v₂, ω₂) whose
          coefficients are fixed within the Box2D step; the shoulder's impulse is a fixed 2×2
          map of the elbow's (summed at the end).
        """
        # arms: elbow on link 1 r_A = R(θ₁)(0, −h), on link 2 r_B = R(θ₂)(0, h); shoulder r₁ = −r_A
        (s1, c1), (s2, c2) = sincos(l1.a), sincos(l2.a)
        rax, ray = h * s1, -h * c1
        rbx, rby = -h * s2, h * c2
        r1x, r1y = -rax, -ray
        # elbow K and b = −K⁻¹;  shoulder (static A) K_s and d = −K_s⁻¹
        k11 = 2 * m + i * (ray * ray + rby * rby)
        k12 = -i * (ray * rax + rby * rbx)
        k22 = 2 * m + i * (rax * rax + rbx * rbx)
        det = 1.0 / (k11 * k22 - k12 * k12)
        b11, b12, b22 = -det * k22, det * k12, -det * k11
        q11, q12, q22 = m + i * r1y * r1y, -i * r1y * r1x, m + i * r1x * r1x
        dets = 1.0 / (q11 * q22 - q12 * q12)
        d11, d12, d22 = -dets * q22, dets * q12, -dets * q11
        ex, ey = self._elbow_px, self._elbow_py
        sx, sy = self._shoulder_px, self._shoulder_py
        # warm start (elbow, shoulder) and the motor's h·u
        l1.vx -= m * ex
        l1.vy -= m * ey
        l1.w -= i * (rax * ey - ray * ex) + i * motor
        l2.vx += m * ex
        l2.vy += m * ey
        l2.w += i * (rbx * ey - rby * ex) + i * motor
        l1.vx += m * sx
        l1.vy += m * sy
        l1.w += i * (r1x * sy - r1y * sx)
        # sweep 1, general: elbow row
        cdx = l2.vx - l2.w * rby - l1.vx + l1.w * ray
        cdy = l2.vy + l2.w * rbx - l1.vy - l1.w * rax
        lx, ly = b11 * cdx + b12 * cdy, b12 * cdx + b22 * cdy
        ex += lx
        ey += ly
        l1.vx -= m * lx
        l1.vy -= m * ly
        l1.w -= i * (rax * ly - ray * lx)
        l2.vx += m * lx
        l2.vy += m * ly
        l2.w += i * (rbx * ly - rby * lx)
        # shoulder row: the pivot's velocity p = v₁ + ω₁ × r₁
        px, py = l1.vx - l1.w * r1y, l1.vy + l1.w * r1x
        tx, ty = d11 * px + d12 * py, d12 * px + d22 * py
        sx += tx
        sy += ty
        l1.w += i * (r1x * ty - r1y * tx)
        # sweeps 2..20 on (ω₁, v₂, ω₂). Elbow row: Cdot = v₂ + ω₂ × r_B + ω₁ × (r₁ − r_A)·(−1)
        # (link 1's elbow point moves as ω₁ × (r_A − r₁)); λ = b · Cdot. Shoulder row: the
        # elbow row moved the pivot by p = −m λ − (i (r_A × λ)) × r₁, and its impulse d · p
        # (= G λ) cancels that. Net ω₁ change per sweep: (c1, c2) · λ.
        p11, p12 = -m - i * ray * r1y, i * rax * r1y  # p = P λ
        p21, p22 = i * ray * r1x, -m - i * rax * r1x
        g11, g12 = d11 * p11 + d12 * p21, d11 * p12 + d12 * p22  # G = d P
        g21, g22 = d12 * p11 + d22 * p21, d12 * p12 + d22 * p22
        # Δω₁ = −i (r_A × λ) + i (r₁ × λ_s),  λ_s = G λ
        cc1 = i * ray + i * (r1x * g21 - r1y * g11)
        cc2 = -i * rax + i * (r1x * g22 - r1y * g12)
        eax, eay = 2.0 * rax, 2.0 * ray  # r_A − r₁
        f1, f2 = i * rbx, i * rby
        w1, v2x, v2y, w2 = l1.w, l2.vx, l2.vy, l2.w
        lsx, lsy = np.zeros_like(w1), np.zeros_like(w1)
        for _ in range(VEL_ITERS - 1):
            cdx = v2x - w2 * rby + w1 * eay
            cdy = v2y + w2 * rbx - w1 * eax
            lx = b11 * cdx + b12 * cdy
            ly = b12 * cdx + b22 * cdy
            w1 += cc1 * lx + cc2 * ly
            v2x += m * lx
            v2y += m * ly
            w2 += f1 * ly - f2 * lx
            lsx += lx
            lsy += ly
        ex += lsx
        ey += lsy
        sx += g11 * lsx + g12 * lsy
        sy += g21 * lsx + g22 * lsy
        # link 1's linear velocity: its pivot is at rest, v₁ = −ω₁ × r₁
        l1.vx[:] = w1 * r1y
        l1.vy[:] = -w1 * r1x

    @staticmethod
    def tip_distance(s: np.ndarray) -> np.ndarray:
        """rllab's ``‖get_tip_pos() − (0, 2ℓ)‖`` from a state ``(S, k)``."""
        ell, c2x, c2y, a2 = s[0], s[_C2X], s[_C2Y], s[_A2]
        h = 0.5 * ell
        sa, ca = sincos(a2)
        ox, oy = c2x - h * sa, c2y + h * ca  # link 2's origin: centre − R(θ₂)(0, −ℓ/2)
        dx, dy = ox - ell * sa, oy - ell * ca - 2.0 * ell
        return np.sqrt(dx * dx + dy * dy)

    def _kernel_step(self, u: np.ndarray, horizon: int, rew: np.ndarray, term: np.ndarray,
                     trunc: np.ndarray, obs: np.ndarray) -> int:
        # resets (at the horizon only) stay in Python: standard_normal is NumPy's ziggurat
        return numba_kernels().acrobot_step(
            self.state, self._elbow_px, self._elbow_py, self._shoulder_px, self._shoulder_py, u,
            self.act_high, self._obs_idx, self.steps, horizon, rew, term, trunc, obs)

    def render_copy(self, i: int) -> np.ndarray:
        """Copy ``i`` as a 500 × 500 picture: both links from the shoulder at their angles θ₁,
        θ₂, the joints, and rllab's goal point (0, 2ℓ) for the tip (the links are drawn from
        the angles, hinged: rllab's reset leaves the elbow open by up to ~0.1 ℓ for a step)."""
        s = self.state[:, i]
        ell, th1, th2 = s[0], s[_A1], s[_A2]
        longest = self.param_ranges["link_length"][1] if self.randomize_params else ell
        half = 2.0 * max(longest, ell) + 0.4
        cv = Canvas(500, 500, (-half, half), ycenter=0.0)
        cv.line([(-half, 2.0 * ell), (half, 2.0 * ell)], TRACK)  # the goal's height
        cv.circle(0.0, 2.0 * ell, 0.08, LIMIT)
        elbow = (ell * math.sin(th1), -ell * math.cos(th1))
        tip = (elbow[0] + ell * math.sin(th2), elbow[1] - ell * math.cos(th2))
        cv.bar((0.0, 0.0), elbow, WIDTH, LINK)
        cv.bar(elbow, tip, WIDTH, LINK)
        cv.circle(0.0, 0.0, 0.07, JOINT)
        cv.circle(*elbow, 0.07, JOINT)
        return cv.frame()

    def _full_obs(self, state: np.ndarray) -> np.ndarray:
        if self.backend == "numba":  # the same sincos, compiled (NumPy runs it as ~40 passes)
            out = np.empty((state.shape[1], self.obs_size))
            numba_kernels().acrobot_obs(np.ascontiguousarray(state), out)
            return out
        (s1, c1), (s2, c2) = sincos(state[_A1]), sincos(state[_A2])
        return np.stack([s1, c1, state[_W1], s2, c2, state[_W2]], axis=1)

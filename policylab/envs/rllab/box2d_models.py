"""rllab's Box2D models rebuilt with the ``Box2D`` package (pybox2d), as rllab's XML parser builds
them: bodies, fixtures and joints created in the files' order, default world (gravity (0, −10),
warm starting, continuous physics, sleeping allowed).

They are the oracle the native ports (cart-poles, acrobot, and Mountain Car's contact step in
:mod:`policylab.envs.rllab._contact`) are tested against; no env steps them. ``Box2D`` is
imported on first use (the ``box2d`` extra, needed by those tests only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from policylab.errors import EnvError


def box2d() -> Any:
    """The ``Box2D`` module, or a clear error naming the extra to install."""
    try:
        import Box2D
    except ImportError as e:  # pragma: no cover - depends on the install
        raise EnvError(
            "this task needs the Box2D package; install it with pip install 'policylab[box2d]' "
            "(or pip install box2d)"
        ) from e
    return Box2D


def _rect(p0: tuple[float, float], p1: tuple[float, float], r: float) -> list[tuple[float, float]]:
    """rllab's ``compute_rect_vertices`` for an axis-aligned segment (the models' links)."""
    (x1, y1), (x2, y2) = p0, p1
    dx, dy = (0.0, r) if abs(y1 - y2) < 1e-6 else (r, 0.0)
    return [(x1 + dx, y1 + dy), (x2 + dx, y2 + dy), (x2 - dx, y2 - dy), (x1 - dx, y1 - dy)]


@dataclass
class Model:
    """A built world: ``bodies`` and ``joints`` by rllab's names, the step's settings."""

    world: Any
    bodies: dict[str, Any]
    joints: dict[str, Any] = field(default_factory=dict)
    dt: float = 0.05
    vel_iters: int = 8
    pos_iters: int = 3
    frame_skip: int = 1

    def initial_state(self) -> list[tuple[Any, ...]]:
        """Every body's (position, angle, linear velocity, angular velocity), as rllab saves it."""
        return [(tuple(b.position), b.angle, tuple(b.linearVelocity), b.angularVelocity)
                for b in self.world.bodies]

    def set_state(self, state: list[tuple[Any, ...]]) -> None:
        """rllab's ``_set_state``: write every body's pose and velocities back."""
        for b, (pos, ang, vel, w) in zip(self.world.bodies, state, strict=True):
            b.position = pos
            b.angle = ang
            b.linearVelocity = vel
            b.angularVelocity = w


def cartpole(pole_length: float = 1.0) -> Model:
    """rllab's ``cartpole.xml.mako``."""
    B = box2d()
    w = B.b2World()
    cw, ch = 4.0 / 12**0.5, 3.0 / 12**0.5
    cart = w.CreateBody(type=B.b2_dynamicBody)
    cart.position = (0.0, ch / 2)
    cart.CreatePolygonFixture(box=(cw / 2, ch / 2), density=1.0, friction=0.0005)
    pole = w.CreateBody(type=B.b2_dynamicBody)
    pole.position = (0.0, ch)
    pole.CreatePolygonFixture(vertices=_rect((0, 0), (0, pole_length), 0.05), density=1.0,
                              friction=0.000002, groupIndex=-1)
    track = w.CreateBody(type=B.b2_staticBody)
    track.position = (0.0, ch / 2)
    track.CreatePolygonFixture(box=(100, 0.1), friction=0.000002, groupIndex=-1)
    rev = w.CreateJoint(type=B.b2RevoluteJoint, bodyA=cart, bodyB=pole, anchor=(0.0, ch))
    pri = w.CreateJoint(type=B.b2PrismaticJoint, bodyA=track, bodyB=cart)
    return Model(w, {"cart": cart, "pole": pole, "track": track},
                 {"pole_joint": rev, "track_cart": pri})


def double_pendulum(link_len: float = 1.0) -> Model:
    """rllab's ``double_pendulum.xml.mako`` (the acrobot): time step 0.01, 20 + 20 iterations,
    frame skip 2 (``DoublePendulumEnv``)."""
    B = box2d()
    w = B.b2World()
    link1 = w.CreateBody(type=B.b2_dynamicBody)
    link1.position = (0.0, 0.0)
    link1.CreatePolygonFixture(vertices=_rect((0, 0), (0, -link_len), 0.05), density=5.0,
                               groupIndex=-1)
    link2 = w.CreateBody(type=B.b2_dynamicBody)
    link2.position = (0.0, -link_len)
    link2.CreatePolygonFixture(vertices=_rect((0, 0), (0, -link_len), 0.05), density=5.0,
                               groupIndex=-1)
    track = w.CreateBody(type=B.b2_staticBody)
    track.position = (0.0, -0.1)
    track.CreatePolygonFixture(box=(100, 0.1), groupIndex=-1)
    j1 = w.CreateJoint(type=B.b2RevoluteJoint, bodyA=track, bodyB=link1, anchor=(0.0, 0.0))
    j2 = w.CreateJoint(type=B.b2RevoluteJoint, bodyA=link1, bodyB=link2,
                       anchor=(0.0, -link_len))
    return Model(w, {"link1": link1, "link2": link2, "track": track},
                 {"link_joint_1": j1, "link_joint_2": j2}, dt=0.01, vel_iters=20,
                 pos_iters=20, frame_skip=2)


def sine_chain(width: float, height: float, m: int = 100) -> list[tuple[float, float]]:
    """rllab's ``sine_chain`` fixture: the 2m + 1 vertices ``(0.5/m · i · w, h sin((i/m − 0.5)π))``,
    i = −m … m, i.e. ``y = −h cos(2πx / w)`` for x ∈ [−w/2, w/2] (in the track body's frame)."""
    return [(0.5 / m * i * width, height * math.sin((1.0 / m * i - 0.5) * math.pi))
            for i in range(-m, m + 1)]


def mountain_car(track_width: float = 4.0) -> Model:
    """rllab's ``mountain_car.xml.mako``: a 0.4 × 0.2 m box of density 5 on a sine chain."""
    B = box2d()
    w = B.b2World()
    cart = w.CreateBody(type=B.b2_dynamicBody)
    cart.position = (0.0, 0.05)
    cart.CreatePolygonFixture(box=(0.2, 0.1), density=5.0, friction=0.0005)
    track = w.CreateBody(type=B.b2_staticBody)
    track.position = (0.0, 1.0)
    track.CreateChainFixture(vertices_chain=sine_chain(track_width, 1.0))
    return Model(w, {"cart": cart, "track": track})


def push(model: Model, body: str, force: float) -> None:
    """rllab's ``force`` control: ``force`` N along the body's local x axis, at its origin."""
    b = model.bodies[body]
    b.ApplyForce(b.GetWorldVector((float(force), 0.0)), b.GetWorldPoint((0.0, 0.0)), True)


def motor(model: Model, joint: str, torque: float) -> None:
    """rllab's ``torque`` control: a motor at ±1e5 rad/s limited to ``|torque|``."""
    j = model.joints[joint]
    j.motorEnabled = True
    j.motorSpeed = 1e5 if torque > 0 else -1e5
    j.maxMotorTorque = abs(float(torque))


def step(model: Model) -> None:
    """One ``world.Step`` with the model's settings."""
    model.world.Step(model.dt, model.vel_iters, model.pos_iters)


def cartpole_reset(model: Model, x: float, xd: float, th: float, thd: float,
                   initial: list[tuple[Any, ...]]) -> None:
    """rllab's ``CartpoleEnv.reset`` with the drawn values (x, ẋ, θ, θ̇)."""
    model.set_state(initial)
    cart, pole = model.bodies["cart"], model.bodies["pole"]
    cart.position = (x, cart.position[1])
    cart.linearVelocity = (xd, cart.linearVelocity[1])
    pole.angle = th
    pole.angularVelocity = thd


def cartpole_obs(model: Model) -> np.ndarray:
    cart, pole = model.bodies["cart"], model.bodies["pole"]
    return np.array([cart.position[0], cart.linearVelocity[0], pole.angle, pole.angularVelocity])

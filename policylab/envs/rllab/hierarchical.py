"""rllab's hierarchical tasks (Duan et al. 2016, §Hierarchical): Swimmer/Ant + Gather, + Maze.

They follow rllab's ``envs/mujoco/gather/gather_env.py`` and ``envs/mujoco/maze/maze_env.py`` as
released with the paper (rll/rllab@450f0f7, April 2016), on the rllab Swimmer and Ant of
:mod:`.locomotion` (their models, steps and reset noise); the robot's own reward is not used.

**Gather** (``rllab/SwimmerGather-v0``, ``rllab/AntGather-v0``). At every reset 8 apples, then 8
bombs, are placed on distinct points ``(2i, 2j)``, ``i, j ∈ {−3, …, 2}`` (rllab's
``randint(−3, 3) · 2``), redrawn while within 2 m of the origin (before the robot's own reset).
Four walls (boxes) enclose the square ``|x|, |y| ≤ 6.5`` (centres at ±7, half-length 7.5, height
2). An object is collected when the torso's centre of mass is within 1 m: +1 for an apple, −1
for a bomb; the episode ends when none is left, or when the robot's own task ends (the Ant falls:
reward −10 on that step). Observation: the robot's (13 for the Swimmer, 125 for the Ant) plus 10
apple and 10 bomb range sensors over the half-plane ahead (span π, range 6 m, 10 bins): a bin
reads ``1 − d/6`` of the nearest uncollected object of its kind in it.

**Maze** (``rllab/SwimmerMaze-v0``, ``rllab/AntMaze-v0``): rllab's 5 × 5 maze ::

    1 1 1 1 1
    1 r 0 0 1
    1 1 1 0 1
    1 g 0 0 1
    1 1 1 1 1

of box blocks (cell size 4 m and block height 2 m for the Swimmer, whose contacts with the blocks
are the explicit pairs rllab adds; 3 m and 6 m for the Ant), shifted so the robot starts at
the origin. Reward 1 and the end of the episode when the torso's centre of mass is inside the
goal cell; the episode also ends when the robot's own task ends (reward 0). Observation: the
robot's plus 20 wall and 20 goal range sensors (rays spread over π, range 10 m, reading
``(10 − d)/10`` of the nearest block or goal-cell edge each ray hits).

The heading is rllab's ``qpos[ORI_IND]``: the Swimmer's rotation angle, and for the Ant
``qpos[6]``, the z component of the torso's quaternion — what the paper-era code read (rllab
replaced it by the true yaw in November 2016); ``heading="yaw"`` gives the yaw instead.
Horizon 500, rllab's default path length (the paper does not state one for these tasks).

Differences from rllab besides those of the robots (:mod:`.locomotion`): a gather object at
exactly +π/2 (rllab: an index error) goes to the last bin; the maze's edges are all
axis-aligned, so a ray's distance to an edge is computed as ``r = (c − p)/cos θ`` instead of
rllab's general line intersection (equal up to rounding; tested against it), and where two
edges coincide exactly (the goal cell's edges shared with blocks, seen only from inside the
goal cell on the final step) the edge rllab lists first wins, where rllab's own choice hangs on
last-bit rounding.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from policylab.envs.rllab.locomotion import AntVectorEnv, SwimmerVectorEnv
from policylab.envs.rllab.mujoco_vec import RllabMujocoEnv, import_mujoco
from policylab.errors import ConfigError

APPLE, BOMB = 0, 1
MAZE = (
    (1, 1, 1, 1, 1),
    (1, "r", 0, 0, 1),
    (1, 1, 1, 0, 1),
    (1, "g", 0, 0, 1),
    (1, 1, 1, 1, 1),
)


def _heading(env: Any, f: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) rllab's orientation reading (see the module docstring)."""
    q = f["qpos"]
    if env.ori_ind == 2:  # the swimmer's rotation angle
        return q[:, 2]
    if env.heading == "qpos":
        return q[:, 6]
    # yaw: where the torso's x axis points (q x q*, rllab's later get_ori; |q| need not be 1)
    w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
    return np.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)


class _Hierarchical:
    """Shared by both families: the heading option and the robot's own termination."""

    has_scene = True
    ori_ind: ClassVar[int] = 2
    heading: str = "qpos"

    def _init_heading(self, heading: str) -> None:
        if heading not in ("qpos", "yaw"):
            raise ConfigError(f"heading must be 'qpos' (rllab's) or 'yaw', got {heading!r}")
        self.heading = heading


# --- gather ------------------------------------------------------------------------------------
class _Gather(_Hierarchical):
    n_apples: ClassVar[int] = 8
    n_bombs: ClassVar[int] = 8
    activity_range: ClassVar[float] = 6.0
    robot_object_spacing: ClassVar[float] = 2.0
    catch_range: ClassVar[float] = 1.0
    n_bins: ClassVar[int] = 10
    sensor_range: ClassVar[float] = 6.0
    sensor_span: ClassVar[float] = math.pi
    dying_cost: ClassVar[float] = -10.0

    @classmethod
    def add_scene(cls, spec: Any) -> None:
        mj = import_mujoco()
        d = cls.activity_range + 1
        for name, pos, size in (
            ("wall1", (0, -d, 0), (d + 0.5, 0.5, 1)),
            ("wall2", (0, d, 0), (d + 0.5, 0.5, 1)),
            ("wall3", (-d, 0, 0), (0.5, d + 0.5, 1)),
            ("wall4", (d, 0, 0), (0.5, d + 0.5, 1)),
        ):
            spec.worldbody.add_geom(
                name=name, type=mj.mjtGeom.mjGEOM_BOX, pos=list(pos), size=list(size),
                conaffinity=1, condim=3, rgba=[0.8, 0.9, 0.8, 1],
            )  # fmt: skip

    # the whole walled square from above
    camera: ClassVar[dict[str, Any]] = {"type": "fixed", "lookat": (0.0, 0.0, 0.0),
                                        "distance": 19.0, "elevation": -90.0, "azimuth": 90.0}

    def _decorate(self, i: int, scene: Any) -> None:
        """The uncollected objects as spheres: apples green, bombs red."""
        for (x, y), kind in zip(self._obj_xy[i][self._obj_alive[i]],
                                self._obj_type[i][self._obj_alive[i]], strict=True):
            rgba = (0.2, 0.8, 0.2, 1.0) if kind == APPLE else (0.9, 0.15, 0.15, 1.0)
            _add_marker(scene, "sphere", (x, y, 0.3), (0.3, 0.3, 0.3), rgba)

    def _alloc(self, n: int) -> None:
        super()._alloc(n)  # type: ignore[misc]
        k = self.n_apples + self.n_bombs
        self._obj_xy = np.zeros((n, k, 2))
        self._obj_type = np.zeros((n, k), dtype=np.int64)
        self._obj_alive = np.zeros((n, k), dtype=bool)

    def _extra_state(self) -> dict[str, np.ndarray]:
        return {
            **super()._extra_state(),  # type: ignore[misc]
            "obj_xy": self._obj_xy.copy(),
            "obj_type": self._obj_type.copy(),
            "obj_alive": self._obj_alive.copy(),
        }

    def _new_physics(self, i: int) -> None:
        """rllab's reset: apples, then bombs, on distinct grid points away from the origin."""
        rng = self.rngs[i]  # type: ignore[attr-defined]
        half = int(self.activity_range / 2)
        placed: list[tuple[int, int]] = []
        while len(placed) < self.n_apples + self.n_bombs:
            x = int(rng.integers(-half, half)) * 2
            y = int(rng.integers(-half, half)) * 2
            if x**2 + y**2 < self.robot_object_spacing**2 or (x, y) in placed:
                continue
            placed.append((x, y))
        self._obj_xy[i] = placed
        self._obj_type[i] = [APPLE] * self.n_apples + [BOMB] * self.n_bombs
        self._obj_alive[i] = True

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        _, died = super()._reward_done(f, ctrl)  # type: ignore[misc]
        xy = self.com(f)[:, None, :2]  # type: ignore[attr-defined]
        d2 = np.square(self._obj_xy - xy).sum(axis=2)  # (N, K)
        caught = self._obj_alive & (d2 < self.catch_range**2) & ~died[:, None]
        value = np.where(self._obj_type == APPLE, 1.0, -1.0)
        rew = np.where(died, self.dying_cost, (caught * value).sum(axis=1))
        self._obj_alive &= ~caught
        return rew, died | ~self._obj_alive.any(axis=1)

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        inner = super()._observe_fields(f, idx)  # type: ignore[misc]
        n, k = len(idx), self._obj_xy.shape[1]
        xy = self.com(f)[:, None, :2]  # type: ignore[attr-defined]
        dx = self._obj_xy[idx] - xy  # (n, K, 2)
        dist = np.sqrt(np.square(dx[..., 1]) + np.square(dx[..., 0]))
        angle = np.arctan2(dx[..., 1], dx[..., 0]) - _heading(self, f)[:, None]
        angle = np.mod(angle, 2 * np.pi)  # Python's %: in [0, 2π)
        angle = np.where(angle > np.pi, angle - 2 * np.pi, angle)
        half = self.sensor_span * 0.5
        seen = self._obj_alive[idx] & (dist <= self.sensor_range) & (np.abs(angle) <= half)
        bins = ((angle + half) / (self.sensor_span / self.n_bins)).astype(np.int64)
        bins = np.clip(bins, 0, self.n_bins - 1)
        intensity = 1.0 - dist / self.sensor_range
        # the nearest object of a kind in a bin wins (rllab draws far to near): the largest
        readings = np.zeros((n, 2, self.n_bins))
        rows = np.broadcast_to(np.arange(n)[:, None], (n, k))
        np.maximum.at(
            readings, (rows[seen], self._obj_type[idx][seen], bins[seen]), intensity[seen]
        )
        return np.concatenate([inner, readings.reshape(n, -1)], axis=1)


class SwimmerGatherVectorEnv(_Gather, SwimmerVectorEnv):
    """Swimmer + Gather: obs 13 + 10 + 10 = 33, 2 actions (see the module docstring)."""

    obs_dim = 33
    ori_ind = 2

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 render_mode: str | None = None, autoreset: bool = True,
                 heading: str = "qpos") -> None:  # fmt: skip
        self._init_heading(heading)
        super().__init__(num_envs, max_episode_steps, render_mode, autoreset)


class AntGatherVectorEnv(_Gather, AntVectorEnv):
    """Ant + Gather: obs 125 + 10 + 10 = 145, 8 actions (see the module docstring)."""

    obs_dim = 145
    ori_ind = 6

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 render_mode: str | None = None, autoreset: bool = True,
                 heading: str = "qpos") -> None:  # fmt: skip
        self._init_heading(heading)
        super().__init__(num_envs, max_episode_steps, render_mode, autoreset)


# --- maze --------------------------------------------------------------------------------------
def maze_segments(
    scaling: float,
) -> tuple[np.ndarray, np.ndarray, tuple[float, ...], np.ndarray]:
    """The sensed edges of rllab's maze, in rllab's order (cell by cell, row-major; per cell
    bottom, right, top, left): segments ``(S, 2, 2)``, is-goal flags ``(S,)``, the goal cell's
    ``(minx, maxx, miny, maxy)`` with the robot's cell at the origin, and ``visible (S,)``: the
    edges a ray from free space can reach first (a block's face towards a free cell, and the
    goal cell's edges); a block's faces towards another block or out of the maze lie behind
    a visible face, so dropping them changes no reading while the torso is not inside a block.
    """
    ri, rj = next((i, j) for i, row in enumerate(MAZE) for j, c in enumerate(row) if c == "r")
    tx, ty = rj * scaling, ri * scaling
    rows, cols = len(MAZE), len(MAZE[0])

    def free(i: int, j: int) -> bool:
        return 0 <= i < rows and 0 <= j < cols and MAZE[i][j] != 1

    segs, goal, visible = [], [], []
    goal_range: tuple[float, ...] = ()
    for i, row in enumerate(MAZE):
        for j, c in enumerate(row):
            if c not in (1, "g"):
                continue
            cx, cy = j * scaling - tx, i * scaling - ty
            x1, x2, y1, y2 = cx - scaling / 2, cx + scaling / 2, cy - scaling / 2, cy + scaling / 2
            for seg, (di, dj) in (
                (((x1, y1), (x2, y1)), (-1, 0)),
                (((x2, y1), (x2, y2)), (0, 1)),
                (((x2, y2), (x1, y2)), (1, 0)),
                (((x1, y2), (x1, y1)), (0, -1)),
            ):
                segs.append(seg)
                goal.append(c == "g")
                visible.append(c == "g" or free(i + di, j + dj))
            if c == "g":
                goal_range = (x1, x2, y1, y2)
    return np.array(segs, dtype=np.float64), np.array(goal), goal_range, np.array(visible)


class _Maze(_Hierarchical):
    maze_height: ClassVar[float] = 0.5
    maze_scaling: ClassVar[float] = 4.0
    make_contacts: ClassVar[bool] = False
    n_bins: ClassVar[int] = 20
    sensor_range: ClassVar[float] = 10.0
    sensor_span: ClassVar[float] = math.pi

    @classmethod
    def add_scene(cls, spec: Any) -> None:
        mj = import_mujoco()
        s, h = cls.maze_scaling, cls.maze_height
        ri, rj = next((i, j) for i, row in enumerate(MAZE) for j, c in enumerate(row) if c == "r")
        robot = [g for b in _subtree(spec.body("torso")) for g in b.geoms]
        for k, g in enumerate(robot):
            if not g.name:
                g.name = f"robot_geom_{k}"
        for i, row in enumerate(MAZE):
            for j, c in enumerate(row):
                if c != 1:
                    continue
                name = f"block_{i}_{j}"
                spec.worldbody.add_geom(
                    name=name, type=mj.mjtGeom.mjGEOM_BOX,
                    pos=[(j - rj) * s, (i - ri) * s, h / 2 * s],
                    size=[0.5 * s, 0.5 * s, h / 2 * s],
                    contype=1, conaffinity=1, rgba=[0.4, 0.4, 0.4, 1],
                )  # fmt: skip
                if cls.make_contacts:  # rllab pairs every robot geom with every block
                    for g in robot:
                        spec.add_pair(geomname1=g.name, geomname2=name)

    @property
    def camera(self) -> dict[str, Any]:  # type: ignore[override]
        """The whole maze from above (its centre cell is one cell up and right of the start)."""
        s = self.maze_scaling
        return {"type": "fixed", "lookat": (s, s, 0.0), "distance": 6.5 * s + self.maze_height * s,
                "elevation": -90.0, "azimuth": 90.0}

    def _decorate(self, i: int, scene: Any) -> None:
        """The goal cell as a flat green tile."""
        minx, maxx, miny, maxy = self._goal_range
        _add_marker(scene, "box", (0.5 * (minx + maxx), 0.5 * (miny + maxy), 0.02),
                    (0.5 * (maxx - minx), 0.5 * (maxy - miny), 0.02), (0.2, 0.8, 0.2, 0.6))

    def setup(self) -> None:
        super().setup()  # type: ignore[misc]
        segs, goal, self._goal_range, visible = maze_segments(self.maze_scaling)
        self._segs, self._goal_seg = segs[visible], goal[visible]  # still in rllab's order
        a, b = self._segs[:, 0], self._segs[:, 1]
        vertical = a[:, 0] == b[:, 0]
        self._edges, self._edge_len, cols = [], [], []
        for axis, sel in enumerate((vertical, ~vertical)):  # (c, lo, hi) per edge
            other = 1 - axis
            idx = np.flatnonzero(sel)
            lo = np.minimum(a[idx, other], b[idx, other])
            hi = np.maximum(a[idx, other], b[idx, other])
            self._edges.append((a[idx, axis], lo, hi))
            self._edge_len.append(hi - lo)
            cols.append(idx)
        self._edge_order = np.argsort(np.concatenate(cols))  # concatenated -> rllab's order

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        _, died = super()._reward_done(f, ctrl)  # type: ignore[misc]
        x, y = self.com(f)[:, 0], self.com(f)[:, 1]  # type: ignore[attr-defined]
        minx, maxx, miny, maxy = self._goal_range
        at_goal = (minx <= x) & (x <= maxx) & (miny <= y) & (y <= maxy)
        return at_goal.astype(np.float64), died | at_goal

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        inner = super()._observe_fields(f, idx)  # type: ignore[misc]
        p = self.com(f)[:, :2]  # type: ignore[attr-defined]  (n, 2)
        k = np.arange(self.n_bins)
        span = self.sensor_span
        theta = _heading(self, f)[:, None] - span / 2 + (2 * k + 1) / (2 * self.n_bins) * span
        # Every edge is axis-aligned, so rllab's line_intersect of the ray p + r (cos θ, sin θ)
        # with an edge at x = c (or y = c) spanning [lo, hi] reduces to r = (c − p_x) / cos θ,
        # hit where r ≥ 0 and p_y + r sin θ ∈ [lo, hi]; r is the distance (a unit direction).
        dirs = (np.cos(theta)[..., None], np.sin(theta)[..., None])  # (n, R, 1) each
        parts = []
        for axis, (c, lo, hi) in enumerate(self._edges):  # 0: vertical edges, 1: horizontal
            along, across = dirs[axis], dirs[1 - axis]
            with np.errstate(divide="ignore", invalid="ignore"):
                r = (c - p[:, None, None, axis]) / along
            w = p[:, None, None, 1 - axis] + r * across
            ok = (np.abs(along) * self._edge_len[axis] >= 1e-8) & (r >= 0)
            parts.append(np.where(ok & (w >= lo) & (w <= hi), r, np.inf))
        # back to rllab's edge order, so ties go to the edge rllab lists first
        dist = np.concatenate(parts, axis=2)[..., self._edge_order]
        first = np.argmin(dist, axis=2)  # (n, R): the nearest edge each ray hits
        d = np.take_along_axis(dist, first[..., None], axis=2)[..., 0]
        reading = np.where(d <= self.sensor_range, (self.sensor_range - d) / self.sensor_range, 0.0)
        is_goal = self._goal_seg[first]
        walls = np.where(is_goal, 0.0, reading)
        goals = np.where(is_goal, reading, 0.0)
        return np.concatenate([inner, walls, goals], axis=1)


def _add_marker(scene: Any, kind: str, pos: Any, size: Any, rgba: Any) -> None:
    """Append a visual-only geom (no physics) to a ``mujoco.MjvScene`` before it is drawn."""
    mj = import_mujoco()
    if scene.ngeom >= scene.maxgeom:
        return
    geom_type = mj.mjtGeom.mjGEOM_SPHERE if kind == "sphere" else mj.mjtGeom.mjGEOM_BOX
    mj.mjv_initGeom(scene.geoms[scene.ngeom], geom_type, np.asarray(size, dtype=np.float64),
                    np.asarray(pos, dtype=np.float64), np.eye(3).ravel(),
                    np.asarray(rgba, dtype=np.float32))
    scene.ngeom += 1


def _subtree(body: Any) -> list[Any]:
    out, todo = [], [body]
    while todo:
        b = todo.pop()
        out.append(b)
        todo.extend(b.bodies)
    return out


class SwimmerMazeVectorEnv(_Maze, SwimmerVectorEnv):
    """Swimmer + Maze: obs 13 + 20 + 20 = 53, 2 actions (see the module docstring)."""

    obs_dim = 53
    ori_ind = 2
    maze_height = 0.5
    maze_scaling = 4.0
    make_contacts = True

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 render_mode: str | None = None, autoreset: bool = True,
                 heading: str = "qpos") -> None:  # fmt: skip
        self._init_heading(heading)
        super().__init__(num_envs, max_episode_steps, render_mode, autoreset)


class AntMazeVectorEnv(_Maze, AntVectorEnv):
    """Ant + Maze: obs 125 + 20 + 20 = 165, 8 actions (see the module docstring)."""

    obs_dim = 165
    ori_ind = 6
    maze_height = 2.0
    maze_scaling = 3.0

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 render_mode: str | None = None, autoreset: bool = True,
                 heading: str = "qpos") -> None:  # fmt: skip
        self._init_heading(heading)
        super().__init__(num_envs, max_episode_steps, render_mode, autoreset)


class SwimmerGatherEnv(RllabMujocoEnv):
    vector_class = SwimmerGatherVectorEnv


class AntGatherEnv(RllabMujocoEnv):
    vector_class = AntGatherVectorEnv


class SwimmerMazeEnv(RllabMujocoEnv):
    vector_class = SwimmerMazeVectorEnv


class AntMazeEnv(RllabMujocoEnv):
    vector_class = AntMazeVectorEnv


TASKS: dict[str, tuple[str, str, int, dict[str, Any]]] = {
    name: (f"hierarchical:{name}Env", f"hierarchical:{name}VectorEnv", 500, {})
    for name in ("SwimmerGather", "AntGather", "SwimmerMaze", "AntMaze")
}


def register() -> None:
    """Register ``rllab/SwimmerGather-v0``, ``AntGather``, ``SwimmerMaze``, ``AntMaze``."""
    from policylab.envs.rllab.locomotion import register_tasks

    register_tasks(TASKS)

r"""Gridworlds from ASCII maps, as a :class:`TabularMDP`, with terminal and PNG pictures.

Map characters (one per cell, rows of equal width):

    #  wall          not a state; moving into it (or off the grid) leaves you where you are
    .  free cell     entering it costs ``step_reward`` (default −1, the lectures' gridworld)
    S  start         a free cell; ρ0 is concentrated there (no S: uniform over non-goal states)
    G  goal          entering it costs ``step_reward`` and ends the episode: G is absorbing
                     (every action self-loops with probability 1 and reward 0)
    ~  sand          a free cell whose entry costs SAND_REWARD = −5 per step entered
    X  trap / cliff  not a state: stepping into it gives TRAP_REWARD = −100 and sends you back
                     to S (Sutton & Barto 2018, Example 6.6 "cliff walking"); needs an S

``rewards={"~": -2.0, "$": 10.0}`` overrides the entry reward of a character or adds a new free
character. The reward of a transition is the entry reward of the cell you end up in (a bump
into a wall re-enters your own cell).

Actions (seed 000's gridworld): 0 = N (up), 1 = E (right), 2 = S (down), 3 = W (left). With
``slip`` > 0 the intended move happens with probability 1 − slip and each of the two
perpendicular moves with probability slip / 2:

    P(s'|s, a) = (1 − slip) 1[s' = move(s, a)] + slip/2 (1[s' = move(s, a⁺)] + 1[s' = move(s, a⁻)])

States are the non-wall, non-trap cells numbered row-major. Building the MDP is vectorized
over cells (``GridWorld.open_grid(1000, 1000)`` builds a 10⁶-state MDP in about a second).
"""

from __future__ import annotations

import io
import os
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from policylab.errors import MDPError
from policylab.io import atomic_write_bytes
from policylab.tabular.mdp import TabularMDP

__all__ = ["GridWorld", "BUILTIN_MAPS", "ACTION_NAMES", "ARROWS", "SAND_REWARD", "TRAP_REWARD"]

ACTION_NAMES = ("N", "E", "S", "W")
ARROWS = ("↑", "→", "↓", "←")
_DELTAS = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])   # (drow, dcol) of N, E, S, W

WALL, FREE, START, GOAL, SAND, TRAP = "#", ".", "S", "G", "~", "X"
SAND_REWARD = -5.0
TRAP_REWARD = -100.0

BUILTIN_MAPS: dict[str, str] = {
    # The lectures' maze (seed 001 slide 4): 6 wide, 27 open cells, start top-left, goal
    # bottom-left.
    "maze": """\
S..#.#
#.....
......
###...
......
G..###
""",
    # Sutton & Barto (2018) Example 4.1 / seed 000: 4x4, −1 per step, two terminal corners.
    "gridworld4x4": """\
G...
....
....
...G
""",
    # Sutton & Barto (2018) Example 6.6: 4x12 cliff walking, the cliff between S and G.
    "cliff": """\
............
............
............
SXXXXXXXXXXG
""",
}


class GridWorld:
    """A gridworld MDP built from a character grid; see the module docstring for the rules.

    Build one with :meth:`from_ascii`, :meth:`from_file`, :meth:`builtin` or :meth:`open_grid`.

    Attributes:
        mdp: the :class:`TabularMDP` (S states, A = 4 actions).
        shape: (rows, cols) of the grid.
        start: the state of the S cell, or None.
        step_reward, slip: as given.
    """

    def __init__(self, grid: np.ndarray, *, step_reward: float = -1.0, slip: float = 0.0,
                 rewards: Mapping[str, float] | None = None, gamma: float = 1.0) -> None:
        codes = np.asarray(grid, dtype=np.uint8)
        if codes.ndim != 2 or codes.size == 0:
            raise MDPError("the map is empty; give at least one row of cells.")
        if not np.isfinite(step_reward):
            raise MDPError(f"step_reward={step_reward} is not finite; pass a finite number.")
        if not 0.0 <= float(slip) <= 1.0:
            raise MDPError(f"slip={slip} is outside [0, 1]; pass a slip probability in [0, 1].")
        self.step_reward, self.slip = float(step_reward), float(slip)
        self._codes = codes
        self._lut = self._reward_table(rewards)
        self._validate_chars()
        self._build(float(gamma))

    # -- construction ----------------------------------------------------------------
    @classmethod
    def from_ascii(cls, text: str, step_reward: float = -1.0, slip: float = 0.0,
                   rewards: Mapping[str, float] | None = None, gamma: float = 1.0) -> GridWorld:
        """Parse a map (see the module docstring); common indentation and blank edges are
        ignored. MDPError names an unknown character with its row and column."""
        lines = textwrap.dedent(text).strip("\n").split("\n")
        lines = [ln.rstrip("\r") for ln in lines]
        if not lines or lines == [""]:
            raise MDPError("the map is empty; give at least one row of cells such as 'S..G'.")
        width = len(lines[0])
        for r, ln in enumerate(lines):
            if len(ln) != width:
                raise MDPError(f"map row {r} has {len(ln)} cells but row 0 has {width}; make "
                               "every row the same width (pad with '#').")
        allowed = cls._allowed(rewards)
        for r, ln in enumerate(lines):
            for c, ch in enumerate(ln):
                if ch not in allowed:
                    raise MDPError(
                        f"unknown map character {ch!r} at row {r}, column {c}; allowed are "
                        f"{' '.join(repr(a) for a in sorted(allowed))} (add new ones with "
                        "rewards={char: reward})."
                    )
        grid = np.frombuffer("".join(lines).encode("ascii"), dtype=np.uint8)
        return cls(grid.reshape(len(lines), width), step_reward=step_reward, slip=slip,
                   rewards=rewards, gamma=gamma)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **kwargs: Any) -> GridWorld:
        """:meth:`from_ascii` on the text of a file (FileNotFoundError if it does not exist)."""
        return cls.from_ascii(Path(path).read_text(encoding="utf-8"), **kwargs)

    @classmethod
    def builtin(cls, name: str, **kwargs: Any) -> GridWorld:
        """One of :data:`BUILTIN_MAPS` ("maze", "gridworld4x4", "cliff")."""
        if name not in BUILTIN_MAPS:
            raise MDPError(f"unknown builtin map {name!r}; choose one of "
                           f"{', '.join(sorted(BUILTIN_MAPS))}.")
        return cls.from_ascii(BUILTIN_MAPS[name], **kwargs)

    @classmethod
    def open_grid(cls, rows: int, cols: int, **kwargs: Any) -> GridWorld:
        """A rows × cols room without walls, goal in the bottom-right corner, built without
        the ASCII parser (for large benchmark MDPs)."""
        if int(rows) < 1 or int(cols) < 1:
            raise MDPError(f"open_grid needs rows, cols >= 1, got {rows} x {cols}.")
        grid = np.full((int(rows), int(cols)), ord(FREE), dtype=np.uint8)
        grid[-1, -1] = ord(GOAL)
        return cls(grid, **kwargs)

    @staticmethod
    def _allowed(rewards: Mapping[str, float] | None) -> set[str]:
        return {WALL, FREE, START, GOAL, SAND, TRAP} | set(rewards or {})

    def _reward_table(self, rewards: Mapping[str, float] | None) -> np.ndarray:
        """Entry reward per character code (256,), NaN for characters that are not cells."""
        lut = np.full(256, np.nan)
        table = {FREE: self.step_reward, START: self.step_reward, GOAL: self.step_reward,
                 SAND: SAND_REWARD, TRAP: TRAP_REWARD}
        for ch, value in (rewards or {}).items():
            if not isinstance(ch, str) or len(ch) != 1 or not ch.isascii() or ch.isspace() \
                    or ch == WALL:
                raise MDPError(f"rewards key {ch!r} is not a usable map character; use single "
                               "printable ASCII characters other than '#'.")
            if not np.isfinite(value):
                raise MDPError(f"rewards[{ch!r}] = {value} is not finite; pass a finite reward.")
            table[ch] = float(value)
        for ch, value in table.items():
            lut[ord(ch)] = value
        return lut

    def _validate_chars(self) -> None:
        codes = self._codes
        known = ~np.isnan(self._lut[codes]) | (codes == ord(WALL))
        if not known.all():
            r, c = (int(i) for i in np.argwhere(~known)[0])
            allowed = sorted(self._allowed(None) | {chr(i) for i in np.flatnonzero(
                ~np.isnan(self._lut))})
            raise MDPError(f"unknown map character {chr(codes[r, c])!r} at row {r}, column {c}; "
                           f"allowed are {' '.join(repr(a) for a in allowed)}.")

    def _build(self, gamma: float) -> None:
        codes = self._codes
        H, W = codes.shape
        is_wall = codes == ord(WALL)
        is_trap = codes == ord(TRAP)
        is_state = ~(is_wall | is_trap)
        S = int(is_state.sum())
        if S == 0:
            raise MDPError("the map has no open cell; add at least one '.', 'S' or 'G'.")
        index_dtype = np.int32 if 3 * 4 * H * W < np.iinfo(np.int32).max else np.int64
        index = np.full((H, W), -1, dtype=np.int64)
        index[is_state] = np.arange(S)                     # row-major numbering
        rs, cs = np.nonzero(is_state)                       # (S,) each, same order
        starts = np.argwhere(codes == ord(START))
        if len(starts) > 1:
            raise MDPError(f"the map has {len(starts)} start cells 'S' (first at row "
                           f"{starts[0][0]}, column {starts[0][1]}); keep exactly one.")
        start = int(index[tuple(starts[0])]) if len(starts) else None
        if is_trap.any() and start is None:
            r, c = np.argwhere(is_trap)[0]
            raise MDPError(f"the trap 'X' at row {r}, column {c} sends the agent back to the "
                           "start, but the map has no 'S'; add a start cell.")
        cell_reward = self._lut[codes].ravel()               # (H·W,), NaN on walls
        flat = rs * W + cs                                   # (S,) flat cell of each state
        own_reward = cell_reward[flat]
        wall_flat, trap_flat, index_flat = is_wall.ravel(), is_trap.ravel(), index.ravel()
        goal = codes.ravel()[flat] == ord(GOAL)              # (S,)
        here = np.arange(S)
        # Where each of the 4 moves leads from every state, and the reward of getting there.
        moves = []
        for d in range(4):
            tr, tc = rs + _DELTAS[d, 0], cs + _DELTAS[d, 1]
            inside = (tr >= 0) & (tr < H) & (tc >= 0) & (tc < W)
            target = np.where(inside, tr * W + tc, flat)
            blocked = ~inside | wall_flat[target]
            trapped = ~blocked & trap_flat[target]
            to = np.where(blocked, here, index_flat[target])
            if start is not None:
                to = np.where(trapped, start, to)
            reward = np.where(blocked, own_reward, cell_reward[target])
            to[goal], reward[goal] = here[goal], 0.0         # goals absorb: stay, reward 0
            moves.append((to.astype(index_dtype), reward))
        slip = self.slip
        P, R = [], np.zeros((S, 4))
        for a in range(4):                                   # vectorized over states
            outcomes = [(a, 1.0 - slip)]
            if slip > 0.0:
                outcomes += [((a + 1) % 4, slip / 2.0), ((a + 3) % 4, slip / 2.0)]
            k = len(outcomes)
            dest = np.stack([moves[d][0] for d, _ in outcomes], axis=1)          # (S, k)
            prob = np.broadcast_to(np.array([p for _, p in outcomes]), (S, k))   # (S, k)
            R[:, a] = sum(p * moves[d][1] for d, p in outcomes)
            P.append(sp.csr_matrix(
                (prob.ravel(), dest.ravel(), np.arange(0, S * k + 1, k, dtype=index_dtype)),
                shape=(S, S)))
        if start is not None:
            init = np.zeros(S)
            init[start] = 1.0
        else:
            pool = ~goal if (~goal).any() else np.ones(S, dtype=bool)
            init = pool / pool.sum()
        self.mdp = TabularMDP(P, R, gamma, initial=init)
        self.start = start
        self._index = index
        self._cells = np.stack([rs, cs], axis=1)             # (S, 2)

    # -- geometry --------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return (int(self._codes.shape[0]), int(self._codes.shape[1]))

    @property
    def lines(self) -> list[str]:
        """The map as text rows."""
        return [row.tobytes().decode("ascii") for row in self._codes]

    def cell_of(self, state: int) -> tuple[int, int]:
        """(row, col) of a state."""
        if not 0 <= int(state) < self.mdp.num_states:
            raise MDPError(f"state {state} does not exist; states are 0.."
                           f"{self.mdp.num_states - 1}.")
        r, c = self._cells[int(state)]
        return int(r), int(c)

    def state_of(self, row: int, col: int) -> int:
        """The state of cell (row, col); MDPError for walls, traps and cells off the grid."""
        H, W = self.shape
        if not (0 <= row < H and 0 <= col < W):
            raise MDPError(f"cell ({row}, {col}) is outside the {H}x{W} grid; pass a cell "
                           "inside it.")
        s = int(self._index[row, col])
        if s < 0:
            raise MDPError(f"cell ({row}, {col}) is {chr(self._codes[row, col])!r}, not a "
                           "state; pick an open cell.")
        return s

    # -- pictures --------------------------------------------------------------------
    def _actions(self, policy: Any) -> np.ndarray | None:
        if policy is None:
            return None
        pi = np.asarray(policy)
        S = self.mdp.num_states
        if pi.shape == (S, 4):
            return pi.argmax(axis=1)
        if pi.shape != (S,):
            raise MDPError(f"policy has shape {pi.shape} but must be (S,) or (S, 4) with "
                           f"S={S}; pass one action per state.")
        return pi.astype(np.int64)

    def _values(self, V: Any) -> np.ndarray | None:
        if V is None:
            return None
        V = np.asarray(V, dtype=np.float64)
        if V.shape != (self.mdp.num_states,):
            raise MDPError(f"V has shape {V.shape} but must be (S,) = ({self.mdp.num_states},); "
                           "pass one value per state.")
        return V

    def render(self, V: Any = None, policy: Any = None, precision: int = 1) -> str:
        """A text picture: each open cell shows V(s) and the policy's arrow (↑→↓←); walls are
        ██, traps X, goals G."""
        V, acts = self._values(V), self._actions(policy)
        absorbing = self.mdp.absorbing
        texts = ([f"{v:.{precision}f}" for v in V] if V is not None
                 else [""] * self.mdp.num_states)
        vw = max(len(t) for t in texts)
        w = max(vw + (1 if acts is not None else 0), 2)
        out = []
        for r, row in enumerate(self._codes):
            cells = []
            for c, code in enumerate(row):
                ch = chr(code)
                s = int(self._index[r, c])
                if ch == WALL:
                    cells.append("█" * (w + 1))
                elif ch == TRAP:
                    cells.append(" " + "X".center(w))
                elif absorbing[s] and ch == GOAL:
                    cells.append(" " + "G".center(w))
                else:
                    arrow = ARROWS[acts[s]] if acts is not None and not absorbing[s] else ""
                    body = (texts[s].rjust(vw) + arrow) if V is not None else (arrow or ch)
                    cells.append(" " + body.rjust(w))
            out.append("".join(cells))
        return "\n".join(out)

    def plot(self, V: Any = None, policy: Any = None, path: str | os.PathLike[str] = "grid.png",
             title: str | None = None) -> Path:
        """Write a PNG heat map of V with policy arrows (matplotlib's Agg canvas, no pyplot and
        no global backend switch); written atomically, parent directories created."""
        from matplotlib import colormaps
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        V, acts = self._values(V), self._actions(policy)
        H, W = self.shape
        rs, cs = self._cells[:, 0], self._cells[:, 1]
        img = np.full((H, W), np.nan)
        img[rs, cs] = V if V is not None else 0.0
        fig = Figure(figsize=(min(0.6 * W + 2.0, 16.0), min(0.6 * H + 1.2, 12.0)), dpi=110)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        cmap = colormaps["viridis"].with_extremes(bad="#2b2b2b")   # walls and traps
        im = ax.imshow(np.ma.masked_invalid(img), cmap=cmap, interpolation="nearest")
        if V is not None:
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="V(s)")
        trap = self._codes == ord(TRAP)
        if trap.any():
            overlay = np.zeros((H, W, 4))
            overlay[trap] = (0.8, 0.1, 0.1, 1.0)
            ax.imshow(overlay, interpolation="nearest")
        if H * W <= 900:                                     # annotate small grids only
            absorbing = self.mdp.absorbing
            lo, hi = (np.nanmin(img), np.nanmax(img)) if V is not None else (0.0, 1.0)
            for s, (r, c) in enumerate(self._cells):
                light = V is not None and hi > lo and (img[r, c] - lo) / (hi - lo) > 0.6
                color = "black" if light else "white"
                ch = chr(self._codes[r, c])
                if absorbing[s] and ch == GOAL:
                    ax.text(c, r, "G", ha="center", va="center", color=color, weight="bold")
                    continue
                value = f"{V[s]:.1f}" if V is not None else ""
                if ch == START:
                    value = f"S {value}"
                if value:
                    ax.text(c, r - 0.22, value, ha="center", va="center", color=color,
                            fontsize=7)
                if acts is not None:
                    ax.text(c, r + 0.18, ARROWS[acts[s]], ha="center", va="center",
                            color=color, fontsize=13)
            for r, c in np.argwhere(trap):
                ax.text(c, r, "X", ha="center", va="center", color="white", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        if title:
            ax.set_title(title)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        out = Path(path)
        atomic_write_bytes(out, buf.getvalue())
        return out

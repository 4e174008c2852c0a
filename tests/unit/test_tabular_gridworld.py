"""policylab.tabular.gridworld: parsing, dynamics, builtin maps, render and plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from policylab.errors import MDPError
from policylab.tabular import BUILTIN_MAPS, GridWorld, value_iteration
from policylab.tabular.gridworld import ARROWS, SAND_REWARD, TRAP_REWARD

N, E, S, W = 0, 1, 2, 3


def test_builtin_maze_is_the_lecture_map() -> None:
    world = GridWorld.builtin("maze")
    assert world.shape == (6, 6)
    assert world.mdp.num_states == 27 and world.mdp.num_actions == 4
    assert world.lines == ["S..#.#", "#.....", "......", "###...", "......", "G..###"]
    assert world.cell_of(world.start) == (0, 0)
    assert world.mdp.initial[world.start] == 1.0
    np.testing.assert_array_equal(np.flatnonzero(world.mdp.absorbing), [world.state_of(5, 0)])


def test_builtin_gridworld4x4_and_cliff() -> None:
    g = GridWorld.builtin("gridworld4x4")
    assert g.mdp.num_states == 16 and g.start is None
    np.testing.assert_array_equal(np.flatnonzero(g.mdp.absorbing), [0, 15])
    # no S: ρ0 uniform over the 14 non-terminal cells
    np.testing.assert_allclose(g.mdp.initial[1:15], 1 / 14)
    V = value_iteration(g.mdp).V.reshape(4, 4)
    r, c = np.indices((4, 4))
    np.testing.assert_allclose(V, -np.minimum(r + c, 6 - r - c))   # steps to the nearer corner
    cliff = GridWorld.builtin("cliff")
    assert cliff.shape == (4, 12) and cliff.mdp.num_states == 3 * 12 + 2   # X is not a state
    assert set(BUILTIN_MAPS) == {"maze", "gridworld4x4", "cliff"}
    with pytest.raises(MDPError, match="unknown builtin map 'nope'; choose one of cliff, "
                                       "gridworld4x4, maze"):
        GridWorld.builtin("nope")


def test_moves_walls_and_edges() -> None:
    world = GridWorld.from_ascii("""
        .#.
        ...
    """)
    mdp = world.mdp
    s00, s02, s10, s11 = (world.state_of(*rc) for rc in ((0, 0), (0, 2), (1, 0), (1, 1)))

    def dest(s: int, a: int) -> int:
        row = mdp.transition(a)[s]
        assert row.nnz == 1 and row.data[0] == 1.0
        return int(row.indices[0])

    assert dest(s00, N) == s00 and dest(s00, W) == s00       # off the grid: stay
    assert dest(s00, E) == s00                                # into the wall: stay
    assert dest(s00, S) == s10 and dest(s10, E) == s11 and dest(s11, N) == s11
    assert dest(s02, S) == world.state_of(1, 2)
    np.testing.assert_array_equal(mdp.R, -1.0)                # every move costs a step


def test_slip_probabilities() -> None:
    world = GridWorld.from_ascii("""
        ...
        ...
        ...
    """, slip=0.2)
    P = world.mdp.P
    c = world.state_of(1, 1)
    up, right, down, left = (world.state_of(*rc) for rc in ((0, 1), (1, 2), (2, 1), (1, 0)))
    expected = {N: {up: 0.8, right: 0.1, left: 0.1}, E: {right: 0.8, up: 0.1, down: 0.1},
                S: {down: 0.8, right: 0.1, left: 0.1}, W: {left: 0.8, up: 0.1, down: 0.1}}
    for a, row in expected.items():
        want = np.zeros(9)
        for s2, p in row.items():
            want[s2] = p
        np.testing.assert_allclose(P[a, c], want, atol=1e-15)
    # in a corner the blocked outcomes stay put: N from (0, 0) stays w.p. 0.8 + 0.1 (west)
    corner = world.state_of(0, 0)
    assert P[N, corner, corner] == pytest.approx(0.9)
    assert P[N, corner, world.state_of(0, 1)] == pytest.approx(0.1)
    np.testing.assert_allclose(P.sum(axis=2), 1.0)
    with pytest.raises(MDPError, match=r"slip=1.5 is outside \[0, 1\]"):
        GridWorld.from_ascii("..", slip=1.5)


def test_rewards_sand_goal_and_custom_cells() -> None:
    world = GridWorld.from_ascii("S~G$", step_reward=-2.0, rewards={"$": 10.0})
    mdp = world.mdp
    s, sand, goal, bonus = range(4)
    assert mdp.R[s, E] == SAND_REWARD and mdp.R[sand, E] == -2.0     # entering G costs a step
    assert mdp.R[sand, W] == -2.0 and mdp.R[s, W] == -2.0            # bump: re-enter own cell
    assert mdp.R[sand, N] == SAND_REWARD                              # bumping on sand
    assert mdp.R[bonus, N] == 10.0 and mdp.R[goal, W] == 0.0          # absorbing goal: reward 0
    np.testing.assert_array_equal(mdp.absorbing, [False, False, True, False])
    assert GridWorld.from_ascii("S~G", rewards={"~": -7.0}).mdp.R[0, E] == -7.0


def test_trap_sends_back_to_start() -> None:
    world = GridWorld.builtin("cliff")
    mdp = world.mdp
    start = world.start
    assert world.cell_of(start) == (3, 0)
    row = mdp.transition(E)[start]                   # step into the cliff
    assert row.indices.tolist() == [start] and mdp.R[start, E] == TRAP_REWARD
    above = world.state_of(2, 5)
    assert mdp.transition(S)[above].indices.tolist() == [start]
    assert mdp.R[above, S] == TRAP_REWARD
    with pytest.raises(MDPError, match="cell \\(3, 4\\) is 'X', not a state"):
        world.state_of(3, 4)
    # the optimal undiscounted path walks along the cliff edge: 13 steps
    assert value_iteration(mdp).V[start] == -13.0


@pytest.mark.parametrize("text, match", [
    ("S.?\n..G", r"unknown map character '\?' at row 0, column 2; allowed are '#' '\.' 'G' 'S' "
                 r"'X' '~'"),
    ("S..\n.\tG", r"unknown map character '\\t' at row 1, column 1"),
    ("S..\n..", r"map row 1 has 2 cells but row 0 has 3"),
    ("", "the map is empty"),
    ("###", "the map has no open cell"),
    ("S.S", r"2 start cells 'S' \(first at row 0, column 0\); keep exactly one"),
    ("..X.G", r"trap 'X' at row 0, column 2 .* no 'S'"),
])
def test_map_errors(text: str, match: str) -> None:
    with pytest.raises(MDPError, match=match):
        GridWorld.from_ascii(text)


def test_reward_key_errors() -> None:
    with pytest.raises(MDPError, match="rewards key '#' is not a usable map character"):
        GridWorld.from_ascii("S.G", rewards={"#": 1.0})
    with pytest.raises(MDPError, match="rewards key 'ab'"):
        GridWorld.from_ascii("S.G", rewards={"ab": 1.0})
    with pytest.raises(MDPError, match=r"rewards\['\$'\] = nan is not finite"):
        GridWorld.from_ascii("S$G", rewards={"$": float("nan")})


def test_cells_and_states_round_trip() -> None:
    world = GridWorld.builtin("maze")
    for s in range(world.mdp.num_states):
        assert world.state_of(*world.cell_of(s)) == s
    with pytest.raises(MDPError, match="cell \\(0, 3\\) is '#', not a state"):
        world.state_of(0, 3)
    with pytest.raises(MDPError, match="outside the 6x6 grid"):
        world.state_of(6, 0)
    with pytest.raises(MDPError, match="state 27 does not exist"):
        world.cell_of(27)


def test_open_grid_equals_the_parsed_map() -> None:
    built = GridWorld.open_grid(3, 4, slip=0.1, gamma=0.9)
    parsed = GridWorld.from_ascii("....\n....\n...G", slip=0.1, gamma=0.9)
    np.testing.assert_allclose(built.mdp.P, parsed.mdp.P)
    np.testing.assert_array_equal(built.mdp.R, parsed.mdp.R)
    np.testing.assert_array_equal(built.mdp.initial, parsed.mdp.initial)


def test_render_shows_values_arrows_walls_and_goal() -> None:
    world = GridWorld.builtin("maze")
    res = value_iteration(world.mdp)
    text = world.render(res.V, res.policy)
    lines = text.split("\n")
    assert len(lines) == 6 and len({len(ln) for ln in lines}) == 1
    assert "-11.0→" in lines[0] and "█" in lines[0] and "G" in lines[5]
    assert set(ARROWS) >= {ch for ch in text if ch in "↑→↓←"} and "↓" in text and "←" in text
    # a stochastic policy is drawn by its most likely action
    assert world.render(res.V, np.eye(4)[res.policy]) == text
    plain = world.render()
    assert plain.split("\n")[0].split() == ["S", ".", ".███", ".███"]
    assert "X" in GridWorld.builtin("cliff").render()
    with pytest.raises(MDPError, match=r"V has shape \(3,\)"):
        world.render(np.zeros(3))


def test_plot_writes_a_png_atomically(tmp_path: Path) -> None:
    world = GridWorld.builtin("cliff", slip=0.1, gamma=0.9)
    res = value_iteration(world.mdp)
    out = world.plot(res.V, res.policy, tmp_path / "new" / "dir" / "cliff.png", title="cliff")
    data = out.read_bytes()
    assert out == tmp_path / "new" / "dir" / "cliff.png"
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert [p.name for p in out.parent.iterdir()] == ["cliff.png"]   # no temporary left over
    # values-only and policy-only pictures work too
    assert world.plot(res.V, None, tmp_path / "v.png").stat().st_size > 0
    assert world.plot(None, res.policy, tmp_path / "p.png").stat().st_size > 0

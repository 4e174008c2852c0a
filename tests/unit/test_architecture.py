"""The layering rules over the imports (tools/import_graph.py): no layer imports one above it,
algorithm files import building blocks (or a listed algorithm they are built on), the CLI's
dependency goes one way, speed paths are reached through one selection line, and the diagram
in docs/architecture.md is the one the imports give."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "tools" / "import_graph.py"
_spec = importlib.util.spec_from_file_location("import_graph", _PATH)
graph = importlib.util.module_from_spec(_spec)
sys.modules["import_graph"] = graph  # dataclasses look their module up there
_spec.loader.exec_module(graph)


@pytest.fixture(scope="module")
def edges() -> list:
    return graph.imports()


def test_every_module_has_a_layer(edges) -> None:
    for name in graph.module_names():
        graph.layer_of(name)  # raises for a module no layer claims


def test_the_layering_rules_hold(edges) -> None:
    problems = graph.check(edges)
    assert not problems, "\n".join(problems)


def test_the_committed_diagram_is_current(edges) -> None:
    text = graph.DOC.read_text("utf-8")
    assert graph._doc_with(text, graph.block(edges)) == text, (
        "docs/architecture.md's diagram is stale: run `.venv/bin/python tools/import_graph.py "
        "--write`")


def test_the_imports_are_read_as_they_run(edges) -> None:
    pairs = {(e.source, e.target): e for e in edges}
    assert ("policylab.algos.tnpg", "policylab.algos.trpo") in pairs
    # `from policylab.nn import ActorCritic` is the package; `... import fastmlp` the module
    assert ("policylab.algos.trpo", "policylab.nn") in pairs
    assert pairs[("policylab.cli", "policylab.bench.cli_bench")].lazy  # inside build_parser
    # `if TYPE_CHECKING:` imports are types only
    assert ("policylab.algos.acer", "policylab.run") not in pairs
    assert graph.layer_of("policylab.tabular.cli") == "cli"
    assert graph.layer_of("policylab.tabular.mdp") == "tabular"


def _edge(source: str, target: str, *, names: tuple[str, ...] = ("x",), statement: int = 0,
          lazy: bool = False):
    return graph.Import(source, target, 10 + statement, lazy, names, statement)


def test_each_rule_can_fail(edges) -> None:
    """A broken rule of each kind, added to today's imports, is named."""
    def problems(*extra) -> str:
        return "\n".join(graph.check([*edges, *extra]))

    assert "imports policylab.algos.ppo (layer algos, above it)" in problems(
        _edge("policylab.envs.make", "policylab.algos.ppo"))
    assert "algos/sac.py (line 10) imports algos/td3.py" in problems(
        _edge("policylab.algos.sac", "policylab.algos.td3"))
    assert "imports policylab.cli" in problems(
        _edge("policylab.bench.cli_bench", "policylab.cli"))
    fast = problems(_edge("policylab.algos.sac", "policylab.nn.fastmlp", names=()),
                    _edge("policylab.algos.td3", "policylab.optim.fused", statement=1),
                    _edge("policylab.algos.td3", "policylab.nn.fisher", statement=2))
    assert "algos/sac.py reaches speed paths" in fast and "imports the module" in fast
    assert "algos/td3.py reaches speed paths outside one selection line: 2 import statements" \
        in fast
    assert "inside a function" in problems(
        _edge("policylab.algos.sac", "policylab.nn.fisher", lazy=True))
    # one selection line is fine
    assert "algos/sac.py" not in problems(_edge("policylab.algos.sac", "policylab.nn.fisher"))
    # an exception that is no longer needed is named too
    kept = [e for e in edges if not (e.source == "policylab.algos.tnpg"
                                     and e.target == "policylab.algos.trpo")]
    assert "lists tnpg -> trpo, which no longer happens" in "\n".join(graph.check(kept))


def test_a_speed_path_exception_that_is_not_needed_is_named(edges, monkeypatch) -> None:
    monkeypatch.setitem(graph.FAST_PATH_EXCEPTIONS, "ppo", "a stale entry")
    assert "algos/ppo.py now keeps the speed-path rule" in "\n".join(graph.check(edges))


def test_algorithm_files_reach_fast_through_one_line(edges) -> None:
    """The moves of issue 24 stay made: PPO and DQN reach policylab/fast/ through choose_step,
    RWR and REPS take their fits from nn/fit, not from another algorithm's file."""
    pairs = {(e.source, e.target): e for e in edges}
    for algo in ("ppo", "dqn"):
        e = pairs[(f"policylab.algos.{algo}", f"policylab.fast.{algo}")]
        assert e.names == ("choose_step",) and not e.lazy
    assert ("policylab.algos.rwr", "policylab.nn.fit") in pairs
    assert ("policylab.algos.reps", "policylab.nn.fit") in pairs
    assert graph.layer_of("policylab.fast.ppo") == "fast"
    # a fast/ module reaching up into an algorithm file is a layering error
    assert "(layer fast, line 10) imports policylab.algos.ppo" in "\n".join(graph.check(
        [*edges, _edge("policylab.fast.ppo", "policylab.algos.ppo")]))

"""The import graph of policylab, read from the source with ``ast``: the layers, the rules they
keep, and the diagram in ``docs/architecture.md``.

    .venv/bin/python tools/import_graph.py            # print the layer diagram (Mermaid)
    .venv/bin/python tools/import_graph.py --write    # rewrite the diagram in docs/architecture.md
    .venv/bin/python tools/import_graph.py --check    # exit 1 if the diagram or a rule is broken

An import counts where it runs: at module level or inside a function (a lazy import is still a
dependency); imports under ``if TYPE_CHECKING:`` are types only and do not count.
``tests/unit/test_architecture.py`` runs the checks.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "policylab"
DOC = ROOT / "docs" / "architecture.md"
BEGIN, END = "<!-- import-graph:begin -->", "<!-- import-graph:end -->"

# The layers from the bottom up; a module belongs to the first layer with a matching prefix
# (a prefix matches the module and its submodules). A module may import its own layer and the
# layers below it, nothing above (exceptions: ALLOWED_UPWARD).
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("core", ("policylab.errors", "policylab.io", "policylab.config", "policylab.numerics",
              "policylab.registry", "policylab.explore", "policylab.checkpoint",
              "policylab.logging", "policylab.plotting")),
    ("tabular", ("policylab.tabular",)),
    ("envs", ("policylab.envs",)),
    ("optim", ("policylab.optim",)),
    ("data", ("policylab.data",)),
    ("nn", ("policylab.nn",)),
    ("blackbox", ("policylab.blackbox",)),
    ("fast", ("policylab.fast",)),
    ("run", ("policylab.run", "policylab.agent", "policylab.recording")),
    ("algos", ("policylab.algos",)),
    ("api", ("policylab.api", "policylab.presets", "policylab")),
    ("bench", ("policylab.bench",)),
    ("cli", ("policylab.cli", "policylab.__main__", "policylab.tabular.cli",
             "policylab.tabular.__main__", "policylab.bench.cli_bench",
             "policylab.bench.cli_report")),
)
"""Bottom-up. ``policylab`` itself (``import policylab as pl``) sits with the api."""

ALLOWED_UPWARD: dict[tuple[str, str], str] = {}
"""Module → module imports that go up a layer, each with the reason it is allowed for now."""

ALGORITHM_ON_ALGORITHM: dict[tuple[str, str], str] = {
    ("tnpg", "trpo"): "TNPG is TRPO's natural-gradient step without the line search",
    ("a3c", "a2c"): "A3C is A2C's loss with asynchronous workers",
    ("qprop", "trpo"): "Q-Prop's policy step is TRPO's, on a control-variate advantage",
}
"""Algorithm files that import another algorithm file: (importer, imported) → why."""

FAST_PATH_MODULES: tuple[str, ...] = ("policylab.fast", "policylab.nn.fastmlp",
                                      "policylab.nn.fisher", "policylab.nn.score",
                                      "policylab.optim.fused")
"""Speed paths (closed-form gradients, NumPy MLPs, fused steps): an algorithm file reaches them
through one selection line (FAST_PATH_RULE)."""

FAST_PATH_EXCEPTIONS: dict[str, str] = {}
"""Algorithm files that break FAST_PATH_RULE today, each with why; a file that keeps the rule
must leave this list (the check says so)."""

FAST_PATH_RULE = (
    "an algorithm file imports speed-path modules in at most one statement, at module level, "
    "of the form `from <speed module> import <names>` where no name is itself a module (the "
    "selection line, e.g. `from policylab.nn.fisher import FVP_MODES, choose_fvp`)")


@dataclass(frozen=True)
class Import:
    """One import statement's edge: ``source`` imports ``target`` (a policylab module)."""

    source: str
    target: str
    line: int
    lazy: bool
    """Inside a function (runs when called)."""
    names: tuple[str, ...]
    """``from target import names``; () for ``import target``."""
    statement: int
    """Index of the statement in its file (edges of one statement share it)."""


def module_names() -> dict[str, Path]:
    """policylab module name → source file."""
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _statements(tree: ast.AST) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Import statements that run, with whether they sit inside a function."""
    def walk(node: ast.AST, lazy: bool) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for sub in child.orelse:
                    yield from walk(sub, lazy)
                continue
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, lazy
            yield from walk(child, lazy or isinstance(
                child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))
    yield from walk(tree, False)


def imports() -> list[Import]:
    """Every policylab → policylab import edge that runs."""
    mods = module_names()
    out = []
    for source, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for k, (node, lazy) in enumerate(_statements(ast.parse(path.read_text("utf-8")))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "policylab":
                        out.append(Import(source, a.name, node.lineno, lazy, (), k))
                continue
            if node.level:
                base = source.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "policylab":
                continue
            plain = tuple(a.name for a in node.names if f"{target}.{a.name}" not in mods)
            for a in node.names:  # `from policylab.nn import fastmlp` imports a module
                if f"{target}.{a.name}" in mods:
                    out.append(Import(source, f"{target}.{a.name}", node.lineno, lazy, (), k))
            if plain or not node.names:
                out.append(Import(source, target, node.lineno, lazy, plain, k))
    # every module's parent package is imported before it, so `from policylab import
    # __version__` adds no dependency of its own
    return [e for e in out if e.target != "policylab"]


def layer_of(module: str) -> str:
    best, best_len = "", -1
    for name, prefixes in LAYERS:
        for p in prefixes:
            sub = p != "policylab" and module.startswith(p + ".")  # the package: itself only
            if (module == p or sub) and len(p) > best_len:
                best, best_len = name, len(p)
    if not best:
        raise KeyError(f"{module} is in no layer; add it to LAYERS in tools/import_graph.py")
    return best


def layer_edges(edges: list[Import]) -> dict[tuple[str, str], int]:
    """(from layer, to layer) → number of module pairs."""
    pairs = {(e.source, e.target) for e in edges}
    out: dict[tuple[str, str], int] = {}
    for a, b in pairs:
        la, lb = layer_of(a), layer_of(b)
        if la != lb:
            out[(la, lb)] = out.get((la, lb), 0) + 1
    return out


def check(edges: list[Import]) -> list[str]:
    """Every broken rule, one sentence each."""
    order = {name: i for i, (name, _) in enumerate(LAYERS)}
    problems = []
    seen: set[tuple[str, str]] = set()
    used_upward: set[tuple[str, str]] = set()
    for e in edges:
        la, lb = layer_of(e.source), layer_of(e.target)
        if order[lb] > order[la] and (e.source, e.target) not in seen:
            seen.add((e.source, e.target))
            if (e.source, e.target) in ALLOWED_UPWARD:
                used_upward.add((e.source, e.target))
            else:
                problems.append(f"{e.source} (layer {la}, line {e.line}) imports {e.target} "
                                f"(layer {lb}, above it): move the shared part down or the "
                                "importer up")
    for pair in sorted(set(ALLOWED_UPWARD) - used_upward):
        problems.append(f"ALLOWED_UPWARD lists {pair[0]} -> {pair[1]}, which no longer "
                        "happens: remove the entry")
    # the CLI: subcommand modules register into policylab.cli, never the other way round
    for e in edges:
        if e.target == "policylab.cli" and e.source != "policylab.__main__":
            problems.append(f"{e.source} (line {e.line}) imports policylab.cli: a subcommand "
                            "module offers register(sub) and cli.build_parser calls it")
    # algorithm files: building blocks only, or a listed algorithm they are built on
    used_algo: set[tuple[str, str]] = set()
    for e in edges:
        src, dst = e.source.split("."), e.target.split(".")
        if len(src) == 3 and src[1] == "algos" and len(dst) >= 3 and dst[1] == "algos":
            pair = (src[2], dst[2])
            if pair[0] == pair[1]:
                continue
            if pair in ALGORITHM_ON_ALGORITHM:
                used_algo.add(pair)
            else:
                problems.append(f"algos/{pair[0]}.py (line {e.line}) imports algos/{pair[1]}.py: "
                                "a shared part belongs in data/, nn/, optim/ or another building "
                                "block; if the algorithm is built on the other, list the pair in "
                                "ALGORITHM_ON_ALGORITHM")
    for pair in sorted(set(ALGORITHM_ON_ALGORITHM) - used_algo):
        problems.append(f"ALGORITHM_ON_ALGORITHM lists {pair[0]} -> {pair[1]}, which no longer "
                        "happens: remove the entry")
    problems += check_fast_paths(edges)
    return problems


def _is_fast(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in FAST_PATH_MODULES)


def check_fast_paths(edges: list[Import]) -> list[str]:
    """FAST_PATH_RULE over policylab/algos/*.py, with FAST_PATH_EXCEPTIONS."""
    by_file: dict[str, list[Import]] = {}
    for e in edges:
        parts = e.source.split(".")
        if len(parts) == 3 and parts[1] == "algos" and _is_fast(e.target):
            by_file.setdefault(parts[2], []).append(e)
    problems = []
    for algo in sorted(set(by_file) | set(FAST_PATH_EXCEPTIONS)):
        found = by_file.get(algo, [])
        statements = {e.statement for e in found}
        why = []
        if len(statements) > 1:
            why.append(f"{len(statements)} import statements (lines "
                       f"{', '.join(str(e.line) for e in found)})")
        why += [f"line {e.line} imports the module {e.target} itself" for e in found
                if not e.names]
        why += [f"line {e.line} imports inside a function" for e in found if e.lazy]
        if why and algo not in FAST_PATH_EXCEPTIONS:
            problems.append(f"algos/{algo}.py reaches speed paths outside one selection line: "
                            f"{'; '.join(why)} (rule: {FAST_PATH_RULE})")
        elif not why and algo in FAST_PATH_EXCEPTIONS:
            problems.append(f"algos/{algo}.py now keeps the speed-path rule: remove it from "
                            "FAST_PATH_EXCEPTIONS in tools/import_graph.py")
    return problems


def mermaid(edges: list[Import]) -> str:
    """The layer diagram: one node per layer (bottom-up), an arrow where a layer imports
    another; arrows into core are left out (every layer uses it), an upward arrow (an allowed
    exception) is dotted. No counts, so the diagram changes only when the layering does."""
    counts = {k: v for k, v in layer_edges(edges).items() if k[1] != "core"}
    lines = ["```mermaid", "flowchart BT"]
    for name, prefixes in LAYERS:
        shown = ", ".join(p.removeprefix("policylab.") if p != "policylab" else "policylab"
                          for p in prefixes)
        lines.append(f'  {name}["<b>{name}</b><br/>{shown}"]')
    order = [name for name, _ in LAYERS]
    for a, b in sorted(counts, key=lambda k: (order.index(k[0]), order.index(k[1]))):
        arrow = "-.->" if order.index(b) > order.index(a) else "-->"
        lines.append(f"  {a} {arrow} {b}")
    lines.append("```")
    return "\n".join(lines)


def block(edges: list[Import]) -> str:
    return (f"{BEGIN}\n<!-- generated by tools/import_graph.py --write; do not edit by hand -->"
            f"\n{mermaid(edges)}\n{END}")


def _doc_with(text: str, new: str) -> str:
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{DOC} has no {BEGIN} … {END} block for the diagram")
    head, rest = text.split(BEGIN, 1)
    return head + new + rest.split(END, 1)[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite the diagram in the doc")
    ap.add_argument("--check", action="store_true", help="exit 1 if stale or a rule breaks")
    args = ap.parse_args(argv)
    edges = imports()
    new = block(edges)
    if args.write:
        DOC.write_text(_doc_with(DOC.read_text("utf-8"), new), "utf-8")
        print(f"wrote the diagram into {DOC.relative_to(ROOT)}")
    if args.check:
        problems = check(edges)
        if _doc_with(DOC.read_text("utf-8"), new) != DOC.read_text("utf-8"):
            problems.append(f"{DOC.relative_to(ROOT)}'s diagram is stale: run "
                            "`.venv/bin/python tools/import_graph.py --write`")
        for p in problems:
            print(p, file=sys.stderr)
        return 1 if problems else 0
    if not args.write:
        print(mermaid(edges))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

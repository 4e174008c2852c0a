#!/usr/bin/env bash
# The installable package: build the wheel and the sdist, install the wheel into a fresh venv
# outside the checkout, and run policylab from there, so that what ships (code and package data:
# protocols, presets, speeds, the paper's table, the differences, the report's template) is what
# the commands need. Usage: .ci/wheel_check.sh [PYTHON]  (default: .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
PY=${1:-$repo/.venv/bin/python}
TORCH_PIN=${TORCH_PIN:-torch==2.13.0}
start=$(date +%s)
work=$(mktemp -d "${TMPDIR:-/tmp}/policylab-wheel.XXXXXX")
trap 'rm -rf "$work"' EXIT
# run a step with its output in a log, shown only when it fails
quiet() { "$@" >"$work/step.log" 2>&1 || { tail -40 "$work/step.log"; echo "failed: $*"; exit 1; }; }

# 1. wheel + sdist (an isolated build: only what pyproject declares goes in)
quiet "$PY" -m build --outdir "$work/dist" "$repo"
wheel=$(ls "$work"/dist/policylab-*.whl)
sdist=$(ls "$work"/dist/policylab-*.tar.gz)
echo "built $(basename "$wheel") and $(basename "$sdist")"
version=$("$PY" -c "import ast,sys; t=ast.parse(open('policylab/__init__.py').read()); print(next(n.value.value for n in t.body if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', '') == '__version__'))")
case "$(basename "$wheel")" in
  policylab-"$version"-*) ;;
  *) echo "the wheel's version is not policylab/__init__.py's $version"; exit 1 ;;
esac

# 2. a fresh venv outside the checkout; the CPU torch first, so no CUDA build is pulled
"$PY" -m venv "$work/venv"
vpy="$work/venv/bin/python"
quiet "$vpy" -m pip install --upgrade pip
quiet "$vpy" -m pip install "$TORCH_PIN"
quiet "$vpy" -m pip install "$wheel"
echo "installed into a fresh venv in $(( $(date +%s) - start )) s"

# 3. run from there (cwd outside the checkout, so nothing is imported from it)
cd "$work"
pl="$work/venv/bin/policylab"
where=$("$vpy" -c "import policylab, os; print(os.path.dirname(policylab.__file__))")
case "$where" in
  "$work"/venv/*) ;;
  *) echo "policylab imported from $where, not from the installed wheel"; exit 1 ;;
esac
test "$("$pl" --version)" = "policylab $version"
"$pl" algorithms >"$work/algorithms.txt"
grep -q trpo "$work/algorithms.txt"
"$pl" presets >"$work/presets.txt"
grep -q duan2016-batch "$work/presets.txt"
"$pl" presets duan2016-batch >/dev/null
"$pl" bench --suite basic --protocol paper --seeds 0-4 --store "$work/x.db" --dry-run >"$work/plan.txt"
grep -q "^total: " "$work/plan.txt"
test ! -e "$work/x.db"  # a dry run writes no store
cp "$repo/benchmarks/results/duan2016/quick.db" "$work/quick.db"
quiet "$pl" report "$work/quick.db" --out "$work/report" --resamples 200 --no-progress
for f in index.html table1.md summary.json aggregate.png; do test -s "$work/report/$f"; done
grep -q "Duan" "$work/report/table1.md"  # the paper's table shipped
"$vpy" -c "
import gymnasium as gym
import policylab
env = gym.make('rllab/CartPoleBalancing-v0')
obs, _ = env.reset(seed=0)
assert obs.shape == env.observation_space.shape
from policylab.bench.differences import task_differences
assert task_differences()  # differences.yaml shipped
"
echo "wheel check passed in $(( $(date +%s) - start )) s"

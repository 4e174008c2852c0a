# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# Exactly this CPU build first, so no dependency can pull a multi-GB CUDA wheel.
# GPU users: install your own torch into .venv before `make demo` (see README).
TORCH_PIN ?= torch==2.13.0

.PHONY: demo test test-slow lint bench clean venv

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip show torch >/dev/null 2>&1 || $(PY) -m pip install "$(TORCH_PIN)"
	$(PY) -m pip install -e ".[dev,bench,mujoco,ray,box2d,atari,render]"
	touch $@

demo: venv
	$(VENV)/bin/policylab plan maze --gamma 0.95 --out demo/maze.png
	$(VENV)/bin/policylab train ppo CartPole-v1 --total-timesteps 100000 --seed 0 \
		--run-dir demo/ppo-cartpole --eval-episodes 20
	$(VENV)/bin/policylab plot demo/ppo-cartpole --out demo/ppo_cartpole.png

test: venv
	$(PY) -m pytest -q

test-slow: venv
	$(PY) -m pytest -q -m slow tests/learning --durations=0; rc=$$?; [ $$rc -eq 5 ] && exit 0; exit $$rc

lint: venv
	$(VENV)/bin/ruff check policylab tests benchmarks tools

clean:
	rm -rf $(VENV) demo runs .pytest_cache

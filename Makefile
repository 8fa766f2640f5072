# The two commands of the README: `make demo` (the main job) and `make test`.
# Both set up what they need first (scripts/setup.sh: venv, pinned requirements, colcon build).
PY := .venv/bin/python
SEEDS ?= 5
EPISODES ?= 300
ENVS ?= boxpush,doorkey,maze
OUT ?= results

.PHONY: setup demo test reproduce bench lint

setup:
	@scripts/setup.sh

# Main job, small but real: pretrain the Maze ensemble, train 2 PPO seeds briefly, evaluate them
# against the four fixed baselines, print Table 1/2 rows (results/demo/).
demo: setup
	$(PY) -m training reproduce --envs maze --seeds 2 --episodes 100 --timesteps 20000 --out $(OUT)/demo

# The default test run (what .ci/run calls).
test: setup
	scripts/ros_env.sh $(PY) -m pytest

# The paper's Table 1 and Table 2 rows for the discrete envs (resumable; ~see README for timing).
reproduce: setup
	$(PY) -m training reproduce --envs $(ENVS) --seeds $(SEEDS) --episodes $(EPISODES) --out $(OUT)

bench: setup
	$(PY) benchmarks/bench_offline.py --reproduction $(OUT)

lint: setup
	$(PY) -m ruff check . && $(PY) -m ruff format --check .

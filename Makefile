# The two commands of the README: `make demo` (the main job) and `make test`.
# Both set up what they need first (scripts/setup.sh: venv, pinned requirements, colcon build).
PY := .venv/bin/python
SEEDS ?= 5
EPISODES ?= 300
ENVS ?=
OUT ?= results

.PHONY: setup setup-ray demo test test-ray reproduce experiments bench bringup lint typecheck

setup:
	@scripts/setup.sh

# Main job, small but real: pretrain the Maze ensemble, train 2 PPO seeds briefly, evaluate them
# against the four fixed baselines and print Table 1/2 rows (results/demo/); then run 3 episodes
# of the trained artefacts through the ROS 2 graph (one process per node), record each episode
# as an MCAP bag and replay the bags, checking every recorded return against its decisions.
STAMP := $(shell date +%Y%m%d-%H%M%S)
DEMO_BAGS := $(OUT)/demo/bags/$(STAMP)
demo: setup
	$(PY) -m training reproduce --envs maze --seeds 2 --episodes 100 --timesteps 20000 --out $(OUT)/demo
	scripts/ros_env.sh $(PY) -m wtp_meta.bringup --env maze --episodes 3 --artefacts $(OUT)/demo --timesteps 20000 --record-dir $(DEMO_BAGS)
	$(PY) -m wtp_meta.replay $(DEMO_BAGS)

# The default test run (what .ci/run calls): the static type checker, then the test suite (with the
# Ray extra, so the multi-node runner test runs too) in TEST_WORKERS processes (pytest-xdist; the
# tests run torch on one thread each, so 2 workers use the 2 cores CI has). Every ROS test runs in
# one worker and every other file in one worker each (tests/conftest.py); TEST_WORKERS=0 runs serially.
TEST_WORKERS ?= 2
test: setup-ray
	scripts/ros_env.sh $(PY) -m mypy
	scripts/ros_env.sh $(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup --durations=25

# The paper's Table 1 and Table 2, every registered env unless ENVS=a,b (resumable; committed records are reused).
reproduce: setup
	$(PY) -m training reproduce $(if $(ENVS),--envs $(ENVS),) --seeds $(SEEDS) --episodes $(EPISODES) --out $(OUT)

# The experiments of the paper's section 5 (EXPERIMENT=alpha, ablations, ...; resumable; docs/experiments.md).
experiments: setup
	$(PY) -m training experiment run $(or $(EXPERIMENT),ablations) --seeds $(SEEDS) --out $(OUT) $(if $(EXP_ENVS),--envs $(EXP_ENVS),)

# Optional: the Ray executor of the experiment runner, and its test against a local Ray instance.
setup-ray: setup
	$(PY) -m pip install -q -r requirements-ray.txt

test-ray: setup-ray
	scripts/ros_env.sh $(PY) -m pytest tests/training/test_runner.py

bench: setup
	$(PY) benchmarks/bench_offline.py --reproduction $(OUT)
	scripts/ros_env.sh $(PY) benchmarks/bench_ros.py

# Run the trained artefacts of `make reproduce` through the ROS 2 graph (ENV=maze N=5 episodes);
# `training train` first makes seed 0's default-config artefacts if they are missing (resumable).
bringup: setup
	$(PY) -m training train --env $(or $(ENV),maze) --seed 0 --out $(OUT)
	scripts/ros_env.sh $(PY) -m wtp_meta.bringup --env $(or $(ENV),maze) --episodes $(or $(N),5) --artefacts $(OUT) --record-dir $(OUT)/bags/$(STAMP)

lint: setup
	$(PY) -m ruff check . && $(PY) -m ruff format --check .

typecheck: setup
	scripts/ros_env.sh $(PY) -m mypy

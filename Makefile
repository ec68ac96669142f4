# groot-ros: every command a user needs. `make test` and `make demo` set everything up on a fresh machine.
VENV ?= .venv
PY := $(VENV)/bin/python
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_LOG_DIR ?= $(CURDIR)/log/ros
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE = 1

.PHONY: setup test build collect sample-bags bench-transport bench-expert bench-recorder bench-latency demo reproduce eval clean

TASK ?= stack
N ?= 50
SEED ?= 0
OUT ?= bags/collected/$(TASK)

setup:
	@bash scripts/setup.sh

# The full test suite (what CI runs through .ci/run): the main venv's, then the LIBERO stand-in's in its venv.
LIBERO_VENV ?= .venv-libero
test: setup
	$(VENV)/bin/pytest -n 2 -p no:cacheprovider
	$(LIBERO_VENV)/bin/python -m pytest -p no:cacheprovider src/groot_bridge/test_libero

build: setup
	@bash scripts/colcon_build.sh

# Scripted-expert demonstrations through the whole graph (bridge + expert + recorder), one bag per episode.
collect: setup
	$(VENV)/bin/groot_launch config/graphs/collect.yaml -p sim_bridge.task=$(TASK) -p expert_teleop.task=$(TASK) \
	  -p sim_bridge.episodes=$(N) -p sim_bridge.seed=$(SEED) -p recorder.output_dir=$(OUT) $(ARGS)

# The small sample set in bags/sample: two lift episodes at 128x128 (tests and replays use it).
sample-bags: setup
	rm -rf bags/sample
	$(MAKE) collect TASK=lift N=2 SEED=7 OUT=bags/sample ARGS="-p sim_bridge.width=128 -p sim_bridge.height=128"

bench-expert: setup
	$(PY) bench/expert_bench.py

bench-recorder: setup
	$(PY) bench/recorder_bench.py

bench-transport: setup
	$(PY) bench/transport_bench.py

# The closed-loop demo: a shipped checkpoint through the whole graph (bridge -> rgbd -> vos -> pointcloud ->
# policy), DEMO_EPISODES episodes, with a video and an overlay strip per episode (DEMO_TASK=lift for the other one).
DEMO_TASK ?= stack
DEMO_EPISODES ?= 3
DEMO_OUT ?= results/demo
demo: setup
	$(VENV)/bin/groot_eval --task $(DEMO_TASK) --checkpoint checkpoints/$(DEMO_TASK)/policy.pt \
	  --annotation checkpoints/$(DEMO_TASK)/annotation --settings canonical --seeds 0 --episodes $(DEMO_EPISODES) \
	  --media --out $(DEMO_OUT)/run-$$(date +%Y%m%d-%H%M%S)

# The shipped checkpoint from nothing: collect -> annotate -> bag2dataset -> train -> checkpoints/$(TASK)/.
reproduce: setup
	TASK=$(TASK) N=$(N) SEED=$(SEED) bash scripts/reproduce.sh

# The generalization table (resumable): EVAL_ARGS adds e.g. "--seeds 0 1 2 --vos oracle".
EVAL_SETTINGS ?= canonical background-hard camera-hard new-object
eval: setup
	$(VENV)/bin/groot_eval --task $(TASK) --checkpoint checkpoints/$(TASK)/policy.pt \
	  --annotation checkpoints/$(TASK)/annotation --settings $(EVAL_SETTINGS) --episodes 20 \
	  --out results/eval/$(TASK) $(EVAL_ARGS)

# The realtime graph on a recorded stack episode played as a live 20 Hz camera (recorded once);
# LATENCY_ARGS="--policy KEY=VALUE --name NAME ..." for variants (bench/latency_bench.py --help)
LATENCY_BAG := bags/collected/latency/stack-canonical-seed0
LATENCY_ARGS ?=
bench-latency: setup
	test -d $(LATENCY_BAG) || $(MAKE) collect TASK=stack N=1 SEED=0 OUT=bags/collected/latency
	cd bench && ../$(PY) latency_bench.py --bag ../$(LATENCY_BAG) $(LATENCY_ARGS)

clean:
	rm -rf build install log .pytest_cache

# peghole: the two-command quick start is `make demo` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.peghole-setup
SETUP_INPUTS := requirements.lock scripts/setup.sh scripts/build_interfaces.sh \
	$(wildcard src/*/setup.py src/*/package.xml src/peghole_interfaces/CMakeLists.txt \
	src/peghole_interfaces/msg/*.msg src/peghole_interfaces/srv/*.srv src/peghole_interfaces/action/*.action)
# Every ROS process we start stays on loopback and on a domain of its own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MUJOCO_GL ?= egl
PYTEST_ARGS ?=

.PHONY: setup test demo bench clean help

help:
	@echo "make demo   - set up on first use, then run the teaching stand-in on the simulated cell"
	@echo "make test   - set up on first use, then run the whole test suite"
	@echo "make bench  - print the benchmark figures (JSON)"
	@echo "make setup  - create $(VENV) and install everything pinned (idempotent)"

setup: $(STAMP)

$(STAMP): $(SETUP_INPUTS)
	VENV=$(VENV) bash scripts/setup.sh
	@touch $@

# The test process's own ROS participants (the harness's client) keep their Fast DDS port
# segments mapped until it exits, so no test can remove them: they are removed after it, if no
# live process maps them (peghole_sim_bridge.ros_processes.remove_unmapped_port_segments).
test: $(STAMP)
	@status=0; $(PY) -m pytest tests $(PYTEST_ARGS) || status=$$?; \
	$(PY) -m peghole_sim_bridge.ros_processes --remove-unmapped-port-segments; \
	exit $$status

demo: $(STAMP)
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-57} $(VENV)/bin/peghole demo

bench: $(STAMP)
	$(VENV)/bin/peghole bench sim --json
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-58} $(VENV)/bin/peghole bench bridge --json

clean:
	rm -rf build $(VENV) .pytest_cache

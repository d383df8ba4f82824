# The two commands a user needs (README): `make demo` and `make test`. Everything else is theirs.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
PREFIX := $(abspath $(VENV))
STAMP  := $(VENV)/.defnet-installed

# ROS traffic never leaves this machine; MuJoCo renders offscreen; ros2 run / ament_index find the
# package in the venv prefix.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MUJOCO_GL ?= egl
export AMENT_PREFIX_PATH := $(PREFIX)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
export PYTHONDONTWRITEBYTECODE := 1

SOURCES := $(shell find defnet_core sim_bridge defnet_ros config launch resource models -type f -not -name '*.pyc' 2>/dev/null) \
           setup.py package.xml requirements.txt

.PHONY: demo test install clean default-model

demo: $(STAMP)
	$(VENV)/bin/defnet demo

test: $(STAMP)
	$(PY) -m pytest

install: $(STAMP)

# Retrain the shipped default model from scratch (models/default/README.md): 120 seeded shards of
# episodes over every towel size, pose, noise and fold family of config/sim.yaml and the generator,
# every part with config/train.yaml, the roadmap on the same data, the held-out figures on its
# validation episodes. Hours on 2 CPU cores.
MODEL_DATA   ?= data/sim_v6
MODEL_OUT    ?= out/default-model
default-model: $(STAMP)
	$(VENV)/bin/defnet generate --out $(MODEL_DATA) --shards 120 --episodes-per-shard 8 --workers 2 --seed 0
	rm -rf $(MODEL_OUT)
	for part in vae flownet picknet apm; do \
		$(VENV)/bin/defnet train $$part --data $(MODEL_DATA) --out $(MODEL_OUT) || exit 1; done
	$(VENV)/bin/defnet build-lsr --data $(MODEL_DATA) --model $(MODEL_OUT)
	$(VENV)/bin/defnet quality --model $(MODEL_OUT) --data $(MODEL_DATA) --json > $(MODEL_OUT)/quality.json
	rm -f $(MODEL_OUT)/*_last.pt
	cp -r $(MODEL_OUT)/. models/default/
	@echo "models/default now holds the retrained parts; its README.md (model card) and eval/ still describe the previous model: update them (defnet eval, RESULTS.md)"

# The package is installed (not editable) so that data_files lay out lib/defnet_ros/<node> and the
# ament index marker in the venv prefix; it is reinstalled whenever a source file changes.
$(STAMP): $(SOURCES)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --force-reinstall --no-build-isolation .
	rm -rf build *.egg-info
	touch $(STAMP)

clean:
	rm -rf $(VENV) build *.egg-info

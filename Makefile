# The two set-up commands of the README. Both create .venv on first use (upgrading pip first: the
# venv's bundled pip cannot resolve this dependency set), install RoboICL, then run. `make run`
# installs the main job's dependencies only; `make setup` (and so `make test`) adds the test extra
# on top: pytest, ruff, mypy and stubs, MLflow, W&B and the joblib and Ray launchers.
VENV ?= .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
export LITELLM_LOCAL_MODEL_COST_MAP := True

.PHONY: setup run test test-fast lint typecheck clean

setup: $(VENV)/.installed-test

$(VENV)/.installed-run: pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q -U pip
	$(PY) -m pip install -q -e .
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed-run
	$(PY) -m pip install -q -e ".[test]"
	touch $@

run: $(VENV)/.installed-run
	$(PY) -m roboicl_core embodiment=franka shots=3

test: setup lint typecheck
	$(PY) -m pytest -m "slow or not slow" -q

lint: setup
	$(PY) -m ruff check src tests benchmarks examples

# mypy --strict on the core package ([tool.mypy] in pyproject.toml).
typecheck: setup
	$(PY) -m mypy

test-fast: setup
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) runs outputs multirun .pytest_cache

# `make interop`: our exports loaded by the libraries people export them for, each in its own
# virtual environment under .venv-interop/ (never .venv: lerobot pins torch<2.11 with numpy 2,
# robomimic 0.3.0 runs beside robosuite 1.5.2 on numpy<2), then tests/interop/ in each. Not part
# of `make test`. lerobot takes pip's default torch for its pin (the 2.10 CUDA build from PyPI,
# about 8 GB in all) and decodes with PyAV: torchcodec needs the system's FFmpeg libraries.
# robomimic takes the CPU build of torch 2.13.0 and no egl_probe (its offscreen-GPU probe).
INTEROP := .venv-interop
INTEROP_DATA := $(INTEROP)/data
INTEROP_ENV := ROBOICL_INTEROP=1 ROBOICL_INTEROP_DATA=$(abspath $(INTEROP_DATA)) HF_HUB_OFFLINE=1

.PHONY: interop

interop: setup $(INTEROP)/lerobot/.installed $(INTEROP)/robomimic/.installed
	rm -rf $(INTEROP_DATA)
	$(PY) tests/interop/make_exports.py $(INTEROP_DATA)
	$(INTEROP_ENV) $(INTEROP)/lerobot/bin/python -m pytest -c tests/interop/pytest.ini tests/interop/test_lerobot.py
	$(INTEROP_ENV) $(INTEROP)/robomimic/bin/python -m pytest -c tests/interop/pytest.ini tests/interop/test_robomimic.py
	cat $(INTEROP_DATA)/figures.txt

$(INTEROP)/lerobot/.installed:
	rm -rf $(INTEROP)/lerobot
	python3 -m venv $(INTEROP)/lerobot
	$(INTEROP)/lerobot/bin/python -m pip install -q -U pip
	$(INTEROP)/lerobot/bin/python -m pip install -q lerobot==0.4.4 pytest
	$(INTEROP)/lerobot/bin/python -m pip uninstall -q -y torchcodec
	touch $@

$(INTEROP)/robomimic/.installed:
	rm -rf $(INTEROP)/robomimic
	python3 -m venv $(INTEROP)/robomimic
	$(INTEROP)/robomimic/bin/python -m pip install -q -U pip
	$(INTEROP)/robomimic/bin/python -m pip install -q torch==2.13.0 "numpy<2" robosuite==1.5.2 mujoco==3.3.7 h5py \
		tqdm termcolor psutil pytest
	$(INTEROP)/robomimic/bin/python -m pip install -q --no-deps robomimic==0.3.0
	touch $@

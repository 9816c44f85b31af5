# forcefield: every target creates the virtual environment first if it is missing.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ROS2_STAMP := $(VENV)/.installed-ros2

SCENARIO ?= desk-approach
DRIVER ?= proficient
ASSIST ?= dlaff3d
PROFILE ?= sim
DURATION ?=
RECORD ?=
VIEW ?=
FILE ?=
STAY ?=

.PHONY: setup setup-ros2 up test bench evaluate fuzz lint format clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found (forcefield needs Python >= 3.11; set PY=...)" >&2; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[dev]'
	$(BIN)/python -m tools.warm  # the numba kernels into their caches (about 30 s, once)
	@touch $(STAMP)

# The optional ROS 2 extra (`forcefield ros2`, docs/ros2.md): about 270 MB of wheels.
setup-ros2: $(ROS2_STAMP)

$(ROS2_STAMP): $(STAMP) constraints-ros2.txt
	$(BIN)/pip install --quiet -c constraints.txt -c constraints-ros2.txt -e '.[dev,ros2]'
	@touch $(ROS2_STAMP)

up: $(STAMP)
	$(BIN)/forcefield up --profile $(PROFILE) --scenario $(SCENARIO) --driver $(DRIVER) \
	  --assist $(ASSIST) $(if $(DURATION),--duration $(DURATION)) $(if $(RECORD),--record $(RECORD)) \
	  $(if $(VIEW),--view $(VIEW)) $(if $(FILE),--file $(FILE)) $(if $(STAY),--stay)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q --durations=15

bench: $(STAMP)
	$(BIN)/forcefield bench

evaluate: $(STAMP)
	$(BIN)/forcefield evaluate --report reports/evaluate

fuzz: $(STAMP)
	FORCEFIELD_FUZZ_EXAMPLES=100000 $(BIN)/pytest -q tests -k fuzz

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis

# The project's one entry point for a new machine: `make test` builds a local virtualenv from
# pyproject.toml (nothing else needs to be installed) and runs lint + the default test suite.
PY ?= python3
VENV ?= .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test test-slow lint bench venv clean demo

$(VPY):
	$(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip

# setup.py builds the optional C kernels (adaptation/, control/, link/, vehicle/, service/): a
# change reinstalls.
$(STAMP): $(VPY) pyproject.toml setup.py repc_companion/adaptation/_kernels.c \
          repc_companion/control/_tube_kernel.c repc_companion/link/_odometry.c \
          repc_companion/vehicle/_setpoint.c repc_companion/service/_estimate.c
	$(VPY) -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# pytest exits 5 when it collected nothing: that is a failure here, never a pass.
test: $(STAMP) lint
	OPENBLAS_NUM_THREADS=1 $(VPY) -m pytest -q -m "not slow" tests

test-slow: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(VPY) -m pytest -q -m slow tests

bench: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(VENV)/bin/repc-companion bench

clean:
	rm -rf $(VENV) build *.egg-info

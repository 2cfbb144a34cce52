# One entry point for users and CI. `make demo` sets everything up and runs the main job;
# `make test` runs the test suite (what .ci/run calls).
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
# CPU wheel by default. For a CUDA build, pass the CUDA wheel from the PyTorch install selector, e.g.
#   make install TORCH_SPEC="torch==2.13.0 --index-url <the cu12x index that selector gives>"
TORCH_SPEC ?= torch==2.13.0
EXTRAS ?= all
DEMO_OUT ?= demo_out

.PHONY: install demo test test-slow clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet $(TORCH_SPEC)
	$(PIP) install --quiet -e ".[$(EXTRAS)]"
	touch $@

install: $(VENV)/.installed

demo: install
	$(PY) pipelines/demo.py --out $(DEMO_OUT)

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m slow

clean:
	rm -rf $(VENV) $(DEMO_OUT)

# One entry point for users and CI. `make demo` sets everything up and runs the main job;
# `make test` runs the test suite (what .ci/run calls).
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
# CPU wheel by default. For a CUDA build, pass the CUDA wheel from the PyTorch install selector, e.g.
#   make install TORCH_SPEC="torch==2.13.0 --index-url <the cu12x index that selector gives>"
# An existing venv whose torch was installed from another TORCH_SPEC gets that torch replaced (outputs are kept).
TORCH_SPEC ?= torch==2.13.0
EXTRAS ?= all
DEMO_OUT ?= demo_out

.PHONY: install reinstall demo test test-slow clean distclean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet $(TORCH_SPEC)
	test -f $(VENV)/.torch_spec || echo '$(TORCH_SPEC)' > $(VENV)/.torch_spec
	$(PIP) install --quiet -e ".[$(EXTRAS)]"
	touch $@

# `make install TORCH_SPEC=...` (given on the command line or in the environment) on an existing venv swaps
# torch in place when the spec differs from the one installed (pip would keep 2.13.0+cpu for a CUDA spec of
# the same version, so the swap forces it); nothing else is touched. Without TORCH_SPEC, torch stays as it is.
SWAP_TORCH := $(if $(filter file,$(origin TORCH_SPEC)),,yes)
install: $(VENV)/.installed
	@if [ -n "$(SWAP_TORCH)$$(grep -qx reinstall $(VENV)/.torch_spec 2>/dev/null && echo yes)" ] && \
	    [ "$$(cat $(VENV)/.torch_spec 2>/dev/null)" != '$(TORCH_SPEC)' ]; then \
		echo "torch: installing $(TORCH_SPEC) (was: $$(cat $(VENV)/.torch_spec 2>/dev/null))"; \
		$(PIP) install --quiet --force-reinstall --no-deps $(TORCH_SPEC) && echo '$(TORCH_SPEC)' > $(VENV)/.torch_spec; \
	fi

# Reinstall every package into the existing venv (after a pyproject change, or a broken install); keeps outputs.
reinstall:
	rm -f $(VENV)/.installed
	echo reinstall > $(VENV)/.torch_spec
	$(MAKE) install

demo: install
	$(PY) pipelines/demo.py --out $(DEMO_OUT)

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m slow

# `clean` removes the venv only; `distclean` also removes the demo's outputs.
clean:
	rm -rf $(VENV)

distclean: clean
	rm -rf $(DEMO_OUT)

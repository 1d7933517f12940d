# lookdev: `make demo` and `make test` work on a fresh machine (they create .venv and install what they need).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
export JAX_PLATFORMS ?= cpu
export XLA_FLAGS ?= --xla_force_host_platform_device_count=1

.PHONY: demo test install dev apt bench clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e .
	touch $@

install: $(VENV)/.installed

$(VENV)/.dev: $(VENV)/.installed
	$(PIP) install -q -e '.[dev,photos]'
	touch $@

# Debian packages the tests need: headless Chromium for the report page tests, and the
# libLLVM that Mitsuba's LLVM variants (Dr.Jit) JIT with (older libLLVMs abort its renders);
# libGL and GLib, which OpenCV (the [photos] extra's chart detection) loads on import.
APT_PACKAGES := chromium libllvm19 libgl1 libglib2.0-0
apt:
	@missing=$$(for p in $(APT_PACKAGES); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  echo "apt-get install" $$missing; \
	  $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	fi

dev: $(VENV)/.dev apt

# The suite is compile-bound (each fit test compiles its own XLA programs): LLVM's opt level 0
# for the tests' compiles (the same HLO programs, XLA's own passes unchanged; measured on
# test_lobes' two-lobe fit: 38.2 -> 33.3 s) keeps `make test` inside CI's 15 minutes on 2 cores.
# `make demo`, the CLI and the benchmarks keep XLA's default level.
test: dev
	XLA_FLAGS="$(XLA_FLAGS) --xla_backend_optimization_level=0" $(VENV)/bin/pytest -n 2 --durations=15 tests

demo: install
	$(VENV)/bin/lookdev fit references/potato-sphere --preset materials/generic.toml -o out/demo/fit
	$(VENV)/bin/lookdev render references/potato-sphere --photo rim-left --presets out/demo/fit -o out/demo/render.exr --png out/demo/render.png
	$(VENV)/bin/lookdev report references/potato-sphere --presets out/demo/fit -o out/demo/report --quality draft || test $$? -eq 1
	@echo "demo outputs: out/demo/fit (fitted presets, fit.json, images), out/demo/render.exr, out/demo/render.png, out/demo/report/index.html"

bench: install
	$(PY) benchmarks/raster.py
	$(PY) benchmarks/shading.py
	$(PY) benchmarks/fit.py

clean:
	rm -rf out .pytest_cache

# vqace: `make demo` and `make test` create .venv from the pinned requirements when it is missing.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: demo test test-slow bench venv system-deps clean

venv: $(STAMP)

# Debian packages the project needs (offscreen rendering); only attempted as root.
system-deps:
	@if [ "$$(id -u)" = "0" ] && ! ldconfig -p | grep -q libOSMesa; then \
		(apt-get update -qq && apt-get install -y -qq libosmesa6 >/dev/null) || echo "warning: could not install libosmesa6"; \
	fi

$(STAMP): requirements.txt requirements-lerobot.txt pyproject.toml
	$(MAKE) system-deps
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch stays pinned in every pip command so pip never swaps it.
	$(BIN)/pip install -q -r requirements.txt
	# lerobot 0.4.4 pins torch<2.11 (torchrl needs >=2.11): install it without its pins.
	$(BIN)/pip install -q --no-deps -r requirements-lerobot.txt
	$(BIN)/pip install -q --no-deps -e .
	# triton (pulled in by the CUDA torch wheel) bundles an LLVM that segfaults when loaded after MuJoCo's
	# OSMesa context; the CPU stack never uses it (no torch.compile on the CPU here), so remove it.
	$(BIN)/pip uninstall -y -q triton || true
	# compile the fused CPU dropout kernels now rather than inside the first training run (optional: without a
	# C++ compiler training falls back to the pure-torch dropout)
	$(BIN)/python -c "from vqace.policies.vqace import fused_dropout; fused_dropout.report()" || true
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m vqace.demo

test: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/python -m pytest -q -x -p no:cacheprovider

test-slow: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python bench/hand.py
	$(BIN)/python bench/convert.py

clean:
	rm -rf $(VENV) outputs

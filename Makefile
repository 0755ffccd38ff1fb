# The course's two entry points (README quick start):
#   make course   set up .venv (CPU torch pinned, the package editable) and open JupyterLab
#   make test     set up the same way and run the unit tests and every notebook (fast mode)
# Other targets: setup (only install), html (executed HTML copies in build/html), clean.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The pin the course is tested with. On a Linux machine without a GPU you may add
# TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu" to fetch the small CPU wheel.
TORCH_VERSION := 2.13.0
TORCH_PIP_ARGS ?=

# MuJoCo's OpenGL back-end: EGL renders offscreen on Linux; macOS uses GLFW.
ifeq ($(shell uname -s),Darwin)
MUJOCO_GL ?= glfw
else
MUJOCO_GL ?= egl
endif
export MUJOCO_GL

# Pytest over the unit tests and the notebooks; nbval runs each notebook top to bottom.
PYTEST_ARGS := tests notebooks --nbval-lax --nbval-current-env

.PHONY: setup course test html clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install $(TORCH_PIP_ARGS) torch==$(TORCH_VERSION)
	$(BIN)/python -m pip install -e '.[course,dev,hf]'
	touch $@

course: setup
	$(BIN)/jupyter lab notebooks/

test: setup
	TSMASK_FAST=1 $(BIN)/python -m pytest $(PYTEST_ARGS)

html: setup
	$(BIN)/jupyter nbconvert --to html --execute --output-dir build/html notebooks/*.ipynb

clean:
	rm -rf $(VENV) build .pytest_cache .hypothesis

# The course's two entry points (README quick start):
#   make course   set up .venv (torch pinned, the package editable) and open JupyterLab
#   make test     set up the same way, lint (ruff), then run the unit tests and every notebook (fast mode)
# Other targets: setup (only install), lint (only ruff), notebooks (sync each notebook with its text
# form in notebooks/text/), html (executed HTML copies in build/html), book (the course as a static
# site in build/book), clean.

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
# Ruff (configured in pyproject.toml) over the package, the tests and the notebooks (it reads .ipynb).
LINT_PATHS := tsmask_lite tests notebooks
# Extra JupyterLab arguments for `make course`, e.g. JUPYTER_ARGS=--ip=0.0.0.0 in a container.
JUPYTER_ARGS ?=

.PHONY: setup course lint test notebooks html book clean

setup: $(VENV)/.installed

# The stamp is touched only after both installs succeed, so an interrupted install is redone, and
# it is newer than pyproject.toml and this Makefile afterwards: while neither changes, `make setup`
# (and so `make course` / `make test`) runs no install at all (tests/test_course_launch.py checks).
$(VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install $(TORCH_PIP_ARGS) torch==$(TORCH_VERSION)
	$(BIN)/python -m pip install -e '.[course,dev,hf,book,onnx]'
	touch $@

# JupyterLab on notebooks/, through a launcher that works as root (containers, WSL), without a
# display (prints the URL with its token) and on a busy port (takes the next free one); it listens
# on 127.0.0.1 only. See tsmask_lite/course/launch.py.
course: setup
	$(BIN)/python -m tsmask_lite.course.launch --notebooks notebooks $(JUPYTER_ARGS)

lint: setup
	$(BIN)/ruff check $(LINT_PATHS)

test: lint
	TSMASK_FAST=1 $(BIN)/python -m pytest $(PYTEST_ARGS)

# Notebooks and their text forms (notebooks/text/*.py, jupytext percent format) are pairs: after
# editing either, this writes the other (tests/test_setup.py fails while a pair differs).
notebooks: setup
	$(BIN)/jupytext --sync notebooks/*.ipynb

html: setup
	$(BIN)/jupyter nbconvert --to html --execute --output-dir build/html notebooks/*.ipynb

# The course as a book: Sphinx + myst-nb execute every notebook afresh (-E: nothing served stale) and
# write a static site with a contents sidebar, previous/next links, MathJax shipped inside the site,
# the figures and the 3D replays; open $(BOOK_DIR)/index.html. `TSMASK_FAST=1 make book` builds it
# in fast mode; BOOK_OPTS="-W --keep-going" turns warnings into errors (tests/test_book.py does).
# The configuration is book/conf.py.
BOOK_DIR ?= build/book
BOOK_OPTS ?=
book: setup
	$(BIN)/python -m sphinx -E -b html -c book $(BOOK_OPTS) . $(BOOK_DIR)

clean:
	rm -rf $(VENV) build .pytest_cache .hypothesis

# Conda users: `conda env create -f environment.yml && conda activate tsmask-lite`.
# The same environment as `make setup`: torch pinned as the Makefile pins it, every other
# package with the range pyproject.toml gives (tests/test_setup.py checks that they agree).
name: tsmask-lite
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - torch==2.13.0
      - numpy>=1.26
      - mujoco>=3.2
      - dm-control>=1.0.20
      - viser>=1.0
      - mjviser>=0.0.14
      - matplotlib>=3.8
      - opencv-python-headless>=4.9
      - tqdm>=4.66
      - safetensors>=0.4
      - jupyterlab>=4.0
      - ipykernel>=6.25
      - jupytext>=1.16
      - pytest>=8.0
      - hypothesis>=6.90
      - nbval>=0.11
      - nbformat>=5.9
      - nbconvert>=7.10
      - pyyaml>=6.0
      - packaging>=23.0
      - "tomli>=2.0; python_version < '3.11'"
      - zstandard>=0.22
      - msgspec>=0.18
      - websockets>=13
      - ruff>=0.17.5,<0.18
      - transformers>=4.40
      - onnxruntime>=1.31
      - onnx>=1.15
      - sphinx>=7.2
      - myst-nb>=1.1
      - sphinx-book-theme>=1.1
      - sphinx-mathjax-offline>=0.0.2
      - -e .

"""``python -m tsmask_lite.bench``: the command; its code is ``tsmask_lite/experiments/bench.py``."""

from tsmask_lite.experiments.bench import main

if __name__ == "__main__":
    main()

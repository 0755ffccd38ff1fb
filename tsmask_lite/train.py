"""``python -m tsmask_lite.train``: the command; its code is ``tsmask_lite/pipeline/train.py``."""

from tsmask_lite.pipeline.train import main

if __name__ == "__main__":
    main()

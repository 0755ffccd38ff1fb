"""``python -m tsmask_lite.evaluate``: the command; its code is ``tsmask_lite/pipeline/evaluate.py``."""

from tsmask_lite.pipeline.evaluate import main

if __name__ == "__main__":
    main()

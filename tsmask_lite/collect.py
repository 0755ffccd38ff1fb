"""``python -m tsmask_lite.collect``: the command; its code is ``tsmask_lite/pipeline/collect.py``."""

from tsmask_lite.pipeline.collect import main

if __name__ == "__main__":
    main()

"""Shared utilities: atomic writes, safetensors checkpoints, recipe files, the runtime set-up
(rendering back-end, fast mode, seeds). They import nothing else from tsmask_lite.
"""

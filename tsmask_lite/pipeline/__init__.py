"""The robot pipeline around the method: the training config, demonstrations (collect, data), the
policy, the training and evaluation commands and the 3D viewer.
"""

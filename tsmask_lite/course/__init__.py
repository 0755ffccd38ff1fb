"""Course helpers for the notebooks: figures, exercises and their checkers, synthetic trajectories, the
toy task of notebook 04, the VQ baseline of notebook 01 and the JupyterLab launcher.
"""

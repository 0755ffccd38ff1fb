"""Experiment tools, leaves of the import graph (nothing else in tsmask_lite imports them): ablations,
the decoding benchmark, probes, the layout check, offline metrics, timers.
"""

"""The method built into callibench itself: ``oracle``, the reference that returns the recorded
trajectory. Every other method lives in ``baselines/<family>/`` (see :mod:`callibench.methods`).
"""

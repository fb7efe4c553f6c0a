"""Methods the benchmark reproduces, installed as ``callibench.baselines``.

One subpackage each: ``callimaster``, ``callirewrite``, ``ghtr``, ``centerline``.
"""

"""granjam's speed suite (pytest-benchmark): ``python -m pytest benchmarks --benchmark-only``.

A package so that its test modules do not clash by name with those of tests/.
"""

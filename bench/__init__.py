"""Benchmarks that print figures (``python -m bench.NAME``), and ``lm-bench`` (``bench.lm_bench``).

Speed and memory targets are met here, measured side by side in one run, never in timed unit
tests: the machines these run on are shared and noisy.
"""

"""Benchmarks (not tests): ``python -m bench list`` / ``python -m bench run NAME [--quick]``.

Each scenario prints a table and writes ``bench/results/NAME.json`` in the DESIGN.md format.
Timing comparisons are ratios measured in the same run on the same machine.
"""

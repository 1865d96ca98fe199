"""Benchmarks: each module is run as `python -m benchmarks.<name>` and prints a table.

With `--record`, the module also rewrites its own section of docs/benchmarks.md
(between `<!-- name:begin -->` and `<!-- name:end -->`), stamped with the
machine and the date, so the recorded figures are always the output of the
command that measures them.
"""

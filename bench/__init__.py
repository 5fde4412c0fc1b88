"""Benchmarks: each prints a table and writes JSON; run as ``plantbake bench NAME``."""

"""Orchestration: the CLI, demos and evaluation entry points, benchmarks (sweeps on Ray follow)."""

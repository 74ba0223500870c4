"""Thin scripts: the report's reproduction, evaluation, training, comparison, benchmarks."""

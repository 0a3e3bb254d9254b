"""Benchmarks of torchfield against the tools users would otherwise pick: ``python -m bench``."""

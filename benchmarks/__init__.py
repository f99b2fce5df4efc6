"""Benchmarks run on demand (never in the test suite); each writes its section of
``docs/benchmarks.md``."""

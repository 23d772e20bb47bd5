"""Benchmarks that print numbers, never assert them: ``python -m bench [--quick]`` (see ``__main__``)."""

"""The project's measurement scripts, each run from the checkout's root as ``python -m benchmarks.<name>``."""

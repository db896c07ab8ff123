"""
The diagnoses behind the study's figures: one-off measurements on saved runs or short runs, each run from the
checkout's root as ``python -m study.diagnoses.<name>``. The reusable tools stay in ``benchmarks/``.
"""

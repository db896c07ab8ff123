"""Test-wide settings."""

import os

# Two cores here: one torch thread per process avoids oversubscription when tests (or SubprocVecEnv workers) run
# side by side, which slows small-matrix training by an order of magnitude. Set in the environment too, before torch
# starts, so that the processes the tests start (train.py, enjoy.py, the study's runs, Ray's workers) inherit it.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch as th  # noqa: E402

th.set_num_threads(1)

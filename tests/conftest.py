"""Test-wide settings."""

import torch as th

# Two cores here: one torch thread per process avoids oversubscription when tests (or SubprocVecEnv workers) run
# side by side, which slows small-matrix training by an order of magnitude.
th.set_num_threads(1)

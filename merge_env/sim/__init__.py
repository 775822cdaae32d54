"""The simulator: scene sampling, driver models, vehicle dynamics, the batched step and its
numba kernels, case generation and branching (the pure core behind every environment)."""

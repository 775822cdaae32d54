"""The environments: PettingZoo ``ParallelEnv``, Gymnasium single-agent env, native vector env,
observation wrappers and rendering (thin stateful shells over :mod:`merge_env.sim`)."""

"""Policy learning on generated data (issue 18). So far: robomimic 0.3.0 training with rollouts in a
momagen task, :mod:`momagen.learn.robomimic_env` (``MomagenEnv``, ``register``) and the command
``python -m momagen.learn.train_robomimic``. Both need the ``learn`` extra (robomimic, torch), so
nothing is imported here: ``import momagen.learn`` works without it."""

"""jaxrace: pure-JAX hierarchical RL car racing with race strategy.

Layers (imports run downwards only):
  jaxrace.sim    track, car, resources, race, env, wrappers, expert  (no learning code)
  jaxrace.learn  distributions, networks, ppo, strategy, training
  faces          cli, bench, export, evaluate (files, flags, printing live only here)
"""

__version__ = "0.1.0"

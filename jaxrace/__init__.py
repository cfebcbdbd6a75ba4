"""jaxrace: pure-JAX hierarchical RL car racing with race strategy.

Layers (imports run downwards only):
  jaxrace.sim      the environment: track, car, resources, race, contact, env, render, wrappers, expert,
                   calibrate (no learning code)
  jaxrace.<core>   reference (limit lap times), distributions (the only distrax import), encoders,
                   networks, ppo, strategy (lap-level env + exact DP), pit_train, train (the driver)
  faces            cli, bench, export, gym, viz, train_cli (files, flags, printing live only here)
"""

__version__ = "0.1.0"

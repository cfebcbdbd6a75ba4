"""jaxrace: pure-JAX hierarchical RL car racing with race strategy, trained end to end on CPU cores.

Floors (imports run down this list only; tests/package/test_layers.py checks every import):
  jaxrace.errors    the library's exceptions (any floor may raise them)
  jaxrace.sim       the environment: track, car, resources, race rules, contact, render, RaceEnv, wrappers,
                    the scripted expert, the lap-level strategy env with its exact DP, calibration sampling
  jaxrace.io        files: parameter exports, resumable states, the atomic write, the human lap CSV
  jaxrace.learn     ppo, distributions, encoders, networks; the driver, strategist and joint trainers; the
                    chunked host loop with callbacks; presets; artefacts (load/save exports, lap tables);
                    distributed (device meshes and processes)
  jaxrace.race      hierarchical races, held-out evaluation, the physical-limit reference, lap-table
                    calibration, race reports
  jaxrace.pipeline  runs into a folder as plain function calls: driver, strategist, joint, sweeps, `train all`
  faces             jaxrace.viz (plots, GIFs), jaxrace.gym (Gymnasium), jaxrace.play (human play), and on top
                    jaxrace.cli (one module per command); printing, flags, progress bars and plots live only here
"""

__version__ = "0.1.0"

"""jaxrace: pure-JAX hierarchical RL car racing with race strategy, trained end to end on CPU cores.

Floors (imports run down this list only; tests/package/test_layers.py checks every import):
  jaxrace.errors    the library's exceptions (any floor may raise them)
  jaxrace.sim       the environment: track, car, resources, race rules, contact, render, RaceEnv, wrappers,
                    the scripted expert, the lap-level races with their exact references, lap timing; the
                    registered envs (`make`: gymnax 1.x's contract)
  jaxrace.io        files: parameter exports, resumable states, the atomic write, the human lap CSV
  jaxrace.learn     ppo, distributions, encoders, networks; the driver, strategist and joint trainers; the
                    chunked host loop with callbacks; presets; artefacts (load/save exports, lap tables);
                    distributed (device meshes and processes)
  jaxrace.race      hierarchical races, held-out evaluation, the physical-limit reference, lap-table
                    measurement, race reports
  jaxrace.policies  trained exports as greedy, jittable policies (`load`), on the race floor
  jaxrace.pipeline  runs into a folder as plain function calls: driver, strategist, joint, sweeps, `train all`
  faces             jaxrace.viz (plots, GIFs), jaxrace.gym (Gymnasium), jaxrace.play (human play), and on top
                    jaxrace.cli (one module per command); printing, flags, progress bars and plots live only here
"""

__version__ = "0.1.0"

import importlib.abc
import importlib.util
import sys

_LAZY = {"make": "jaxrace.sim.registry", "registered_envs": "jaxrace.sim.registry",
         "register": "jaxrace.sim.registry", "policies": "jaxrace.policies"}
__all__ = ["make", "registered_envs", "register", "policies", "__version__"]


def __getattr__(name):
    """`jaxrace.make`, `registered_envs`, `register` and `policies` import on first use: `import jaxrace` stays
    light for the command line."""
    if name not in _LAZY:
        raise AttributeError(f"module 'jaxrace' has no attribute {name!r}")
    module = importlib.import_module(_LAZY[name])
    return module if module.__name__ == f"jaxrace.{name}" else getattr(module, name)


class _GymnaxHook(importlib.abc.MetaPathFinder):
    """Registers jaxrace's ids with gymnax ("jaxrace/Race-v0", ...) once gymnax is imported, in either order of
    the two imports, without importing gymnax (seconds) for users who never do."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnax":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        if spec is not None and spec.loader is not None:
            run = spec.loader.exec_module

            def exec_module(module):
                run(module)
                importlib.import_module("jaxrace.sim.registry").register_with_gymnax()

            spec.loader.exec_module = exec_module
        return spec


if "gymnax" in sys.modules:
    importlib.import_module("jaxrace.sim.registry").register_with_gymnax()
else:
    sys.meta_path.insert(0, _GymnaxHook())

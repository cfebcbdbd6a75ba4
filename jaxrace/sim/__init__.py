"""The environment as pure functions: tracks, car, resources, race rules, contact, rendering, `RaceEnv`, its
wrappers, the scripted expert, and the lap-level strategy env with its exact optimum (no learning code)."""

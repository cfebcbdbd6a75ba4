"""Learning: PPO and its distributions, encoders and networks; the driver, strategist and joint trainers; the
one chunked host loop (callbacks, resume); presets; loading and saving trained artefacts; sweeps over devices."""

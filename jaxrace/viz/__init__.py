"""Pictures (a face): plots of training and races (`plots`), GIFs from the renderer (`gif`, `pit_lap`).

`Figures` bundles what the pipeline and the race report draw, so the floors below hand over data and never
import this package.
"""

from __future__ import annotations


class Figures:
    """The figures of a run, drawn where the library asks for them (jaxrace.pipeline, jaxrace.race.pair_report)."""

    def training_curve(self, path, history: list[dict]) -> None:
        from jaxrace.viz.plots import write_training_curve

        write_training_curve(path, history)

    def validation_curve(self, path, rows: list[dict]) -> None:
        from jaxrace.viz.plots import write_validation_curve

        write_validation_curve(path, rows)

    def reward_curves(self, path, pit_rewards=None, driver_history=None) -> None:
        from jaxrace.viz.plots import write_reward_curves

        write_reward_curves(path, pit_rewards, driver_history)

    def race_plots(self, out, report) -> None:
        from jaxrace.viz.plots import write_race_lap_times, write_race_resources

        write_race_lap_times(out / "race_lap_times.png", report)
        write_race_resources(out / "race_resources.png", report)

    def pit_lap_gif(self, path, seed: int, laps: int, **race) -> dict:
        from jaxrace.viz.pit_lap import write_pit_lap_gif

        return write_pit_lap_gif(path, seed, laps, **race)

    def sweep_curves(self, path, curves, ylabel: str, **options) -> None:
        from jaxrace.viz.plots import write_sweep_curves

        write_sweep_curves(path, curves, ylabel, **options)

"""Plots a person looks at: the track map, training and reward curves, race reports, sweeps (matplotlib, the
`viz` extra, imported when a plot is drawn)."""

from __future__ import annotations

import jax
import numpy as np

from jaxrace.race.report import Kind, RaceReport
from jaxrace.sim import render


def write_track_map(path, track, texture: render.TrackTexture, texel: float, title: str = "", driven=None,
                    lines=()) -> None:
    """Top-down PNG of the whole track: the rendered map, the pit section and box, the line and direction.

    driven: (xy (T, 2), speed (T,)) a path drawn coloured by speed (NaN rows are skipped); lines: (label, xy (K, 2),
    matplotlib style) paths drawn over the map (e.g. a racing line, another driver's path)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    track = jax.device_get(track)
    rgb = np.asarray(render.texture_rgb(texture))
    origin = np.asarray(texture.origin)
    size = rgb.shape[0]
    extent = (origin[0], origin[0] + size * texel, origin[1], origin[1] + size * texel)
    xy, s = np.asarray(track.xy), np.asarray(track.s)
    lo, hi = xy.min(0) - 25.0, xy.max(0) + 25.0

    fig, ax = plt.subplots(figsize=(8, 8 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1.0) + 0.4))
    ax.imshow(rgb[::-1], extent=extent, interpolation="nearest")  # row 0 is the lowest y
    pit = (s >= float(track.pit_start)) & (s <= float(track.pit_end))
    ax.plot(xy[pit, 0], xy[pit, 1], color="orange", lw=3, alpha=0.8, label="pit section")
    box = int(np.argmin(np.abs(s - float(track.pit_box))))
    ax.plot(*xy[box], marker="s", ms=9, color="gold", mec="black", ls="", label="pit box")
    ax.plot(*xy[0], marker="o", ms=9, color="white", mec="black", ls="", label="start / finish")
    k = max(1, len(xy) // 40)  # direction of travel, a little after the line
    ax.annotate("", xy=xy[3 * k], xytext=xy[k], arrowprops=dict(arrowstyle="->", color="black", lw=2))
    if driven is not None:
        from matplotlib.collections import LineCollection

        pts, speed = np.asarray(driven[0]), np.asarray(driven[1])
        keep = np.isfinite(pts).all(axis=1)
        pts, speed = pts[keep], speed[keep]
        segments = np.stack([pts[:-1], pts[1:]], axis=1)
        paths = LineCollection(segments, cmap="plasma", linewidths=2.0, label="driven (colour = speed)")
        paths.set_array(0.5 * (speed[:-1] + speed[1:]))
        ax.add_collection(paths)
        fig.colorbar(paths, ax=ax, shrink=0.6, label="speed (m/s)")
    for label, line, style in lines:
        line = np.asarray(line)
        ax.plot(line[:, 0], line[:, 1], label=label, **style)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"track, {float(track.length):.0f} m")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_training_curve(path, history: list[dict]) -> None:
    """PNG of a driver run: return, laps and lap time, crash rate, imitation error against decisions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("episode_return", "mean episode return"), ("lap_time", "mean lap time (s)"),
              ("crash_rate", "crashes per episode"), ("decisions_per_s", "decisions / s")]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for ax, (key, title) in zip(axes.flat, panels):
        for phase, colour in (("imitation", "tab:orange"), ("ppo", "tab:blue")):
            rows = [r for r in history if r["phase"] == phase and key in r]
            if rows:
                ax.plot([r["decisions"] for r in rows], [r[key] for r in rows], ".-", color=colour, label=phase)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("decisions")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_validation_curve(path, rows: list[dict]) -> None:
    """PNG of a driver run's validation curve (jaxrace.pipeline.driver): mean flying lap, its ratio to the
    scripted expert's, crashes and completion on the validation tracks against updates, by phase."""
    plt = _pyplot()
    panels = [("mean_lap_time_s", "mean flying lap (s)"), ("lap_time_ratio_expert", "lap time / expert's"),
              ("crashes", "crashes (3-lap races)"), ("completion_rate", "laps completed")]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for ax, (key, title) in zip(axes.flat, panels):
        for phase, colour in (("imitation", "tab:orange"), ("ppo", "tab:blue")):
            points = [(r["update"], r[key]) for r in rows if r["phase"] == phase and r.get(key) is not None]
            if points:
                ax.plot(*zip(*points), ".-", color=colour, label=phase)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 1].axhline(1.0, color="tab:green", lw=1, ls="--", label="the expert")
    for ax in axes.flat:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("updates")
    fig.suptitle("greedy driver on the validation tracks", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ race reports
_STYLE = {  # by entry kind: colour, marker, line style: entries that drive the same race overlap, the styles
    # keep each visible
    Kind.HIERARCHICAL: ("tab:red", "o", "-"),
    Kind.DP_PLAN: ("black", "s", "--"),
    Kind.TRACK_DP: ("tab:purple", "v", ":"),
    Kind.BEST_THRESHOLD: ("tab:blue", "^", "-."),
    Kind.NEVER_PIT: ("tab:gray", "x", "-"),
    Kind.EXPERT: ("tab:green", "D", "-"),
    Kind.VERSUS: ("tab:orange", "P", "--"),
    # the stint race's references (race.stint_report.Kind)
    "expectimax": ("black", "s", "--"),
    "best_fixed_rule": ("tab:blue", "^", "-."),
    "open_loop_plan": ("tab:purple", "v", ":"),
    "open_loop_plan_sc_box": ("tab:orange", "P", "--"),
}
_WIDTH = {Kind.HIERARCHICAL: 3.0}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _stints(race) -> list:
    """The compounds a race ran, stint by stint: the start set, then the set of each stop."""
    laps = race.laps
    return ([laps[0].compound] if laps else []) + [r.compound for r in laps[1:] if r.pit]


def write_race_lap_times(path, report: RaceReport, track_index: int = 0) -> None:
    """Lap time per lap of each main entry on one track of a race report; laps with a stop are filled, and
    where sets differ the stop is marked with the compound it fitted (S, M, H) and the legend lists the stints."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 6.2))
    seed = report.seeds[track_index]
    compounds = any(r.compound != "medium" for row in report.main_entries for r in row.races[track_index].laps)
    for row in report.main_entries:
        race = row.races[track_index]
        colour, marker, style = _STYLE.get(row.kind, (None, "o", "-"))
        laps = [r.lap for r in race.laps]
        times = [r.lap_time_s for r in race.laps]
        total = "DNF" if race.t_total_s is None else f"T_total {race.t_total_s:.1f} s"
        sets = f": {'-'.join(c[0].upper() for c in _stints(race))}" if compounds else ""
        line, = ax.plot(laps, times, marker=marker, color=colour, mfc="none", ls=style,
                        lw=_WIDTH.get(row.kind, 1.3),
                        label=f"{row.name} ({total}, {race.stops} stops{sets})")
        pits = [r for r in race.laps if r.pit]
        if pits:
            ax.plot([r.lap for r in pits], [r.lap_time_s for r in pits], marker=marker, ls="none",
                    color=line.get_color(), ms=9)
            if compounds:
                for r in pits:
                    ax.annotate(r.compound[0].upper(), (r.lap, r.lap_time_s), textcoords="offset points",
                                xytext=(6, 4), fontsize=8, color=line.get_color(), fontweight="bold")
    under = sorted({lap for row in report.main_entries for lap in row.races[track_index].safety_car_laps})
    if under:  # one draw per track: every entry met the same safety car
        ax.axvspan(under[0] - 0.5, under[-1] + 0.5, color="gold", alpha=0.25, lw=0,
                   label=f"safety car (laps {under[0]}-{under[-1]})")
    ax.set_xlabel("lap")
    ax.set_ylabel("lap time (s, simulated; a stop adds its pit time)")
    what = "filled marker = pit stop in that lap" + (", S/M/H = the set it fitted" if compounds else "")
    ax.set_title(f"Lap times, track {seed}, {report.laps} laps ({what})", fontsize=10)
    ax.set_xticks(range(1, report.laps + 1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_race_resources(path, report: RaceReport, track_index: int = 0) -> None:
    """Fuel and tire over the race for the main entries on one track; dotted lines mark the stops."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    seed = report.seeds[track_index]
    for row in report.main_entries:
        trace = row.races[track_index].trace
        if not trace or not trace["race_time"]:
            continue
        colour, _, style = _STYLE.get(row.kind, (None, "o", "-"))
        width = _WIDTH.get(row.kind, 1.3)
        t = np.asarray(trace["race_time"])
        served = np.flatnonzero(np.asarray(trace["pit_served"], bool))
        for ax, key in zip(axes, ("fuel", "tire")):
            level = 100 * np.asarray(trace[key], np.float64)
            # the clock jumps by the pit time at a stop: break the line there (no fake slope across the stop)
            # and draw the refill as a vertical step at the end of the stationary time
            tt, yy = t.astype(np.float64), level
            for k in served[::-1]:
                if k > 0:
                    tt = np.insert(tt, k, [t[k - 1], np.nan, t[k]])
                    yy = np.insert(yy, k, [level[k - 1], np.nan, level[k - 1]])
            line, = ax.plot(tt, yy, color=colour, lw=width, ls=style, label=row.name)
            for k in served:
                ax.axvline(t[k], color=line.get_color(), ls=":", lw=1)
                if k > 0:
                    ax.plot([t[k], t[k]], [level[k - 1], level[k]], color=line.get_color(), lw=width, ls=style)
    axes[0].set_ylabel("fuel (% of a tank)")
    axes[1].set_ylabel("tire (% of a new set)")
    axes[1].set_xlabel("race time (s, simulated)")
    axes[0].set_title(f"Fuel and tire over the race, track {seed} (gap then refill = the pit stop; "
                      "dotted = car leaves the box)", fontsize=10)
    for ax in axes:
        ax.set_ylim(0, 102)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_reward_curves(path, pit_rewards=None, driver_history=None) -> None:
    """The source paper's Fig. 3-4 for our runs: reward per update and cumulative reward, for the strategist
    (mean over its seeds) and the driver (mean episode return per chunk of updates)."""
    plt = _pyplot()
    panels = [p for p in (("strategist", pit_rewards), ("driver", driver_history)) if p[1] is not None]
    if not panels:
        raise ValueError("nothing to plot: give pit_rewards or driver_history")
    fig, axes = plt.subplots(len(panels), 2, figsize=(10, 3.4 * len(panels)), squeeze=False)
    for (name, data), (ax_r, ax_c) in zip(panels, axes):
        if name == "strategist":
            rewards = np.atleast_2d(np.asarray(data, np.float64))  # (seeds, updates)
            x = np.arange(1, rewards.shape[1] + 1)
            mean = rewards.mean(0)
            ax_r.plot(x, mean, color="tab:red")
            if rewards.shape[0] > 1:
                ax_r.fill_between(x, rewards.min(0), rewards.max(0), color="tab:red", alpha=0.2, label="seed range")
                ax_r.legend(fontsize=8)
            ax_c.plot(x, np.cumsum(mean), color="tab:red")
            ax_r.set_ylabel("mean reward per decision")
            xlabel = "PPO update"
        else:
            x = np.asarray([r["update"] for r in data])
            ret = np.asarray([r["episode_return"] for r in data])
            phases = [r["phase"] for r in data]
            for phase, colour in (("imitation", "tab:orange"), ("ppo", "tab:blue")):
                mask = np.asarray([p == phase for p in phases])
                if mask.any():
                    ax_r.plot(x[mask], ret[mask], ".-", color=colour, label=phase)
            ax_r.legend(fontsize=8)
            ax_c.plot(x, np.cumsum(ret), color="tab:blue")
            ax_r.set_ylabel("mean episode return")
            xlabel = "update"
        ax_r.set_title(f"{name}: reward per update", fontsize=10)
        ax_c.set_title(f"{name}: cumulative reward", fontsize=10)
        ax_c.set_ylabel("cumulative")
        for ax in (ax_r, ax_c):
            ax.set_xlabel(xlabel)
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_sweep_curves(path, curves, ylabel: str, reference: float | None = None, reference_label: str = "",
                       groups: list[str] | None = None) -> None:
    """Every run's learning curve (curves: (runs, points)), the mean of each group of runs (e.g. one learning
    rate's seeds; runs are split evenly in order), and an optional reference line."""
    plt = _pyplot()
    curves = np.atleast_2d(np.asarray(curves, np.float64))
    x = np.arange(1, curves.shape[1] + 1)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    names = groups or ["seeds"]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for g, (name, part) in enumerate(zip(names, np.split(curves, len(names)))):
        colour = colours[g % len(colours)]
        for curve in part:
            ax.plot(x, curve, color=colour, alpha=0.3, lw=1)
        ax.plot(x, part.mean(0), color=colour, lw=2.2, label=f"{name}: mean of {part.shape[0]} seeds")
    if reference is not None:
        ax.axhline(reference, color="black", ls="--", lw=1, label=reference_label)
    ax.set_xlabel("update" if curves.shape[1] > 1 else "")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

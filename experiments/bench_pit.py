"""Pit strategist benchmark: jaxrace PPO throughput and T_total against the exact DP optimum.

    .venv/bin/python experiments/bench_pit.py [--seeds 8] [--paper-preset] [--json]

Rows: the fast preset with the race_time reward (the targets: within 1% of DP, >= the best threshold,
>= 500k env steps/s, within 1% of DP <= 30 s including compile), then the paper's Eq. 5 reward as printed
and as its prose reads it, and optionally the paper's SB3 hyperparameters (one env, 40 epochs). If
stable-baselines3 is importable, its PPO (MlpPolicy, the paper's settings) on the seed code's pit env is
timed beside it in the same run; nothing is installed for that.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time

from jaxrace.learn.presets import pit_preset
from jaxrace.pipeline.pit import train_and_compare


def sb3_steps_per_s(timesteps: int = 4096) -> float | None:
    """SB3 PPO with the paper's hyperparameters on the seed code's pit env (see SOURCE-NOTES)."""
    if importlib.util.find_spec("stable_baselines3") is None:
        return None
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import PPO

    class SeedPitEnv(gym.Env):
        """The seed code's env: obs [fuel, tire], both drop 0.05 a step, its coded rewards, 1000 steps."""

        observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.levels = self.np_random.uniform(0.3, 1.0, 2).astype(np.float32)
            self.steps = 0
            return self.levels.copy(), {}

        def step(self, action):
            self.steps += 1
            fuel, tire = self.levels
            terminated = False
            if action == 1:
                reward = -41.0 if (fuel > 0.5 and tire > 0.5) else (199.0 if min(fuel, tire) <= 0.1 else 49.0)
                self.levels = np.ones(2, np.float32)
            else:
                self.levels = np.maximum(self.levels - 0.05, 0.0).astype(np.float32)
                terminated = bool(min(self.levels) <= 0.1)
                reward = -1000.0 if terminated else 50.0
            return self.levels.copy(), reward, terminated, self.steps >= 1000, {}

    model = PPO("MlpPolicy", SeedPitEnv(), learning_rate=7e-5, n_steps=2048, batch_size=64, n_epochs=40,
                gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.01, vf_coef=0.5, max_grad_norm=0.5,
                device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return timesteps / (time.perf_counter() - start)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--paper-preset", action="store_true", help="also run the paper's SB3 hyperparameters")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    runs = [("fast", "race_time"), ("fast", "paper"), ("fast", "paper_prose")]
    if args.paper_preset:
        runs.append(("paper", "race_time"))
    rows = []
    for preset, reward in runs:
        report, _ = train_and_compare(pit_preset(preset, reward), seeds=args.seeds)
        report = report.with_about(preset=preset, reward=reward).to_dict()
        rows.append(report)
        print(f"  done {preset}/{reward} in {report['wall_s']:.1f} s", file=sys.stderr)
    sb3 = sb3_steps_per_s()

    head = rows[0]["t_total"]
    print(f"pit strategist, {args.seeds} seeds, lap table measured with the expert (jaxrace/data), 10-lap race")
    print(f"  references: DP optimum {head['dp_optimal']:.2f} s | best threshold {head['best_threshold']:.2f} s "
          f"| seed rule {head['seed_rule']:.2f} s | never pit {head['never_pit']:.2f} s (DNF)")
    print(f"  {'preset/reward':<22}{'T_total':>9}{'gap DP':>9}{'stops':>7}{'steps/s':>12}{'compile':>9}"
          f"{'train':>8}{'wall':>8}{'<=1% at':>9}")
    for row in rows:
        stops = sum(row["learned_stops_per_seed"]) / len(row["learned_stops_per_seed"])
        within = "never" if row["within_1pct_s"] is None else f"{row['within_1pct_s']:.1f}s"
        print(f"  {row['preset'] + '/' + row['reward']:<22}{row['t_total']['learned']:9.2f}"
              f"{100 * row['gap_to_dp']:8.2f}%{stops:7.1f}{row['steps_per_s']:12,.0f}{row['compile_s']:8.1f}s"
              f"{row['train_s']:7.1f}s{row['wall_s']:7.1f}s{within:>9}")
    print("  SB3 PPO (paper settings, seed pit env): "
          + ("not installed (pip install -e '.[bench]')" if sb3 is None else f"{sb3:,.0f} steps/s"))
    if args.json:
        slim = [{k: v for k, v in row.items() if k not in ("learning_curve_t_total",)} for row in rows]
        print(json.dumps({"runs": slim, "sb3_steps_per_s": sb3}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())

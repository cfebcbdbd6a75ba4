"""`jaxrace race --pit`: check the report's flags, race (jaxrace.race.pair_report), print the paper's Table 1 per
entry and the ranking; with --out race.json, race.md and PNG plots; with --gif a GIF of the pit-stop lap."""

from __future__ import annotations

from pathlib import Path

from jaxrace.cli.args import UsageError, check_out_dir, export_stem, figures, parse_thresholds


def _check_out(args) -> Path | None:
    out = Path(args.out) if args.out else None
    if out is not None:
        check_out_dir(out)
        if (out / "race.json").exists() and not args.force:
            raise UsageError(f"{out / 'race.json'} exists (pass --force to replace it)")
    if args.gif is not None:
        gif = Path(args.gif)
        if gif.suffix.lower() != ".gif":
            raise UsageError(f"--gif must be a .gif file, got {args.gif!r}")
        into_out = out is not None and gif.parent.resolve() == out.resolve()  # --out is made before the GIF
        if not gif.parent.exists() and not into_out:
            raise UsageError(f"--gif: folder {str(gif.parent)!r} does not exist")
        if gif.exists() and not args.force:
            raise UsageError(f"{gif} exists (pass --force to replace it)")
    return out


def _versus_pair(text: str | None):
    """(driver stem, pit stem) from --versus DRIVER,PIT, both files checked."""
    if not text:
        return None
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise UsageError(f"--versus takes DRIVER,PIT (two exports), got {text!r}")
    return tuple(export_stem(part, "--versus") for part in parts)


def _human(args, seeds):
    if not args.human:
        return None
    from jaxrace.errors import LapsFileError
    from jaxrace.io.laps_csv import read_laps_csv

    try:
        human = read_laps_csv(args.human)
    except LapsFileError as err:
        raise UsageError(f"--human: {err}") from None
    if len(seeds) != 1 or human["seed"] != seeds[0]:
        raise UsageError(f"--human: {args.human} was driven on track {human['seed']}; race it with "
                         f"--seed {human['seed']}")
    return human


def run_report(args, driver: Path, pit: Path, seeds: list[int], laps: int | None) -> dict:
    from jaxrace.race import pair_report

    thresholds = parse_thresholds(args.thresholds)
    out = _check_out(args)
    human = _human(args, seeds)
    versus = _versus_pair(args.versus)
    table = Path(args.table) if args.table is not None else None
    if table is not None and not table.is_file():
        raise UsageError(f"--table: no file {table}")
    if args.cars > 1:
        from jaxrace.race import report as race_eval

        if args.sc_rate:
            raise UsageError("--sc-rate belongs to the single-car report, not to a grid race (--cars)")

        grid = pair_report.grid_report(driver, pit, seeds[0], 10 if laps is None else laps, args.cars,
                                        mode=args.mode, table=table)
        text = race_eval.grid_text(grid)
        if not args.json:
            print(text)
        if out is not None:
            pair_report.write_grid_files(out, grid, text)
        return grid.to_dict()
    report, text = pair_report.race_report(driver, pit, seeds, laps, out=out, gif=args.gif, figures=figures(),
                                            mode=args.mode, thresholds=thresholds, table=table, versus=versus,
                                            human=human, sc_rate=args.sc_rate)
    if not args.json:
        print(text)
        if "gif" in report.about:
            gif = report.about["gif"]
            print(f"wrote {gif['path']} ({gif['frames']} frames, lap {gif['lap']})")
    return report.to_dict(traces=False)  # the traces are in race.json

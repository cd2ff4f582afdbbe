"""Helpers shared by the CLI commands: config loading, source options, clear errors."""

from __future__ import annotations

import typer

from adamap import config as configs


def load(path: str | None) -> configs.AdaMapConfig:
    """The resolved config, or a clean exit naming what to fix."""
    try:
        return configs.load_config(path)
    except configs.ConfigError as error:
        raise typer.BadParameter(str(error), param_hint="--config") from None


def parse_vehicle_ids(text: str) -> list[int]:
    """'0-3,7' -> [0, 1, 2, 3, 7]; raises typer.BadParameter on anything else."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                ids.extend(range(lo, hi + 1))
            elif part:
                ids.append(int(part))
    except ValueError:
        raise typer.BadParameter(
            f"{text!r} is not a list of vehicle ids: write e.g. 0-37 or 0,2,5-9", param_hint="--vehicles"
        ) from None
    if not ids or min(ids) < 0:
        raise typer.BadParameter(f"{text!r}: give at least one vehicle id >= 0", param_hint="--vehicles")
    return sorted(set(ids))

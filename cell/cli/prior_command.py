"""`cell prior`: train the workspace's prior on every component configured there (core/prior.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cell.cli.shared import DEFAULT_WORKSPACE, app, configure_logging, fail, out
from core.errors import CellError


@app.command()
def prior(
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    exclude: Annotated[list[str] | None, typer.Option(help="a component to leave out (repeatable)")] = None,
    crop_size_px: Annotated[int, typer.Option(help="the crops' size the prior serves (every shipped recipe: 128)")] = 128,
    samples_per_insertion: Annotated[int, typer.Option(min=1, help="of each insertion's samples, this many (both cameras)")] = 25,
    max_minutes: Annotated[float | None, typer.Option(help="each network's time budget (default: the recipe default's)")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Train a new version of the prior: one network on every component in the workspace with at least
    three insertions, after one per component trained on the others (its error on that component is the
    prior's estimate for a component it never saw). A component with no model of its own servoes with it."""
    configure_logging(verbose)
    from core.dataset import DatasetError
    from core.errors import ModelError
    from core.recipe import Training

    if not workspace.is_dir():
        fail(f"{workspace}: no such workspace")
    training = Training() if max_minutes is None else Training(max_minutes=max_minutes)
    try:
        from models.prior import train_workspace_prior

        version = train_workspace_prior(workspace, training, frozenset(exclude or ()), crop_size_px, samples_per_insertion,
                                        report=lambda text: out.print(f"prior: {text}", highlight=False))
    except (CellError, DatasetError, ModelError, ValueError) as exc:
        fail(str(exc))
        return
    loco = version.loco_rmse_y
    estimate = "" if loco is None else f"; a component it never saw: about {loco:.4f} of its crop's span (the worst left out)"
    out.print(f"prior v{version.version}: {version.train_s:.0f} s, held out {version.val_rmse_y:.4f} of the crop{estimate}",
              highlight=False)

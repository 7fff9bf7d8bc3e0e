"""What every `cell` command shares: the typer app, the consoles, the common arguments, failing in one line."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn

import typer
from rich.console import Console
from rich.logging import RichHandler
from rich.table import Table
from rich.text import Text

from core.errors import CellError

if TYPE_CHECKING:
    from core.recipe import Recipe

DEFAULT_CELL = Path("configs/cells/sim.yaml")
DEFAULT_WORKSPACE = Path("workspace")
PAPER_RECIPES = [Path(f"configs/components/{name}.yaml") for name in ("ph", "led", "c1", "dsub", "c2")]
EXIT_BAD_INPUT = 2

app = typer.Typer(add_completion=False, no_args_is_help=True, help="servocell: a self-configuring PCB insertion cell.")
console = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)


def print_table(table: Table) -> None:
    """On a terminal, fit its width; into a pipe or a file, print every cell whole (rich would cut
    cells to 80 columns there)."""
    if out.is_terminal:
        out.print(table)
        return
    width = out.width
    out.width = max(width, out.measure(table, options=out.options.update_width(10_000)).maximum)
    try:
        out.print(table)
    finally:
        out.width = width


def configure_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(message)s",
        handlers=[RichHandler(console=console, show_path=False, rich_tracebacks=False)],
        force=True,
    )
    logging.getLogger("py_trees").setLevel(logging.WARNING)
    logging.getLogger("matplotlib").setLevel(logging.WARNING)


def fail(message: str) -> NoReturn:
    """One line per problem, each `error: ...`, then exit 2."""
    for line in message.splitlines() or [""]:
        console.print(Text.assemble(("error:", "bold red"), " ", line), highlight=False)
    raise typer.Exit(EXIT_BAD_INPUT)


@contextmanager
def writer_of(recipe: Path, workspace: Path, purpose: str) -> Iterator[Recipe]:
    """Load the recipe and hold its component's writer lock (yields the recipe), or fail with one
    line naming what is wrong or who holds the lock."""
    from core.board_job import is_board_job
    from core.recipe import load_recipe
    from core.workspace import Workspace, component_writer

    if is_board_job(recipe):
        fail(f"{recipe}: a board job; `cell {purpose}` takes one component's recipe (`cell run` takes a board job too)")

    with ExitStack() as stack:
        try:
            loaded = load_recipe(recipe)
            stack.enter_context(component_writer(Workspace(workspace).component_dir(loaded.name), purpose))
        except CellError as exc:
            fail(str(exc))
        yield loaded


RecipeArg = Annotated[Path, typer.Argument(help="component recipe YAML", show_default=False)]
RecipeOrJobArg = Annotated[Path, typer.Argument(help="component recipe YAML, or a board job (configs/boards/)", show_default=False)]
CellOpt = Annotated[Path, typer.Option("--cell", help="cell config YAML")]



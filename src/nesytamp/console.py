"""``make_console``: the console every command prints through.

rich wraps and crops at the terminal's width, and at 80 columns when the output is not a
terminal (a pipe, a file): a Markdown table printed into ``| tee`` or ``> table.md`` would be
broken across lines. Into anything but a terminal this console prints every line whole.
"""

from __future__ import annotations

from typing import IO

from rich.console import Console

# Wide enough for any table the commands print; rich sizes tables to their content, so nothing
# is padded to this width.
PIPE_WIDTH = 10_000


def make_console(file: IO[str] | None = None) -> Console:
    """A ``Console`` on ``file`` (default: standard output): rich's own on a terminal;
    otherwise one that neither wraps nor crops (``PIPE_WIDTH`` columns, soft wrap)."""
    console = Console(file=file)
    if console.is_terminal:
        return console
    return Console(file=file, width=PIPE_WIDTH, soft_wrap=True)

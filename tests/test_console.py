"""What the commands print into a pipe or a file stays whole: ``make_console`` does not wrap
at 80 columns when the output is not a terminal (rich's own console does)."""

from __future__ import annotations

import io

from rich.console import Console
from rich.table import Table

from nesytamp.console import make_console
from nesytamp.experiments.metrics import IterationRow, format_table

LONG = "| " + " | ".join(f"column {i} with a long heading" for i in range(8)) + " |"


def _printed(console_for) -> list[str]:
    buf = io.StringIO()
    console = console_for(buf)
    console.print(LONG, markup=False, highlight=False)
    rows = [IterationRow(0, 120, 0.775, 1.2), IterationRow(1, 120, 0.9, 0.5)]
    console.print(format_table(rows), markup=False, highlight=False)
    table = Table(title="pretrained models")
    for col in ("model", "held-out figures"):
        table.add_column(col)
    table.add_row("target_aim", ", ".join(f"figure_{i}=0.{i}" for i in range(20)))
    console.print(table)
    return buf.getvalue().splitlines()


def test_a_long_markdown_line_and_table_print_whole_into_a_file():
    lines = _printed(make_console)
    assert LONG in lines
    head = "| Iterations | Task Count | SUS | n̄ | paper: Task Count | paper: SUS | paper: n̄ |"
    assert head in lines and "| 0 | 120 | 77.50% | 1.200 |" in lines[lines.index(head) + 2]
    figures = ", ".join(f"figure_{i}=0.{i}" for i in range(20))
    assert any(figures in line for line in lines)  # a table cell is not wrapped either
    assert max(len(line) for line in lines) < 400  # sized to its content, not to the width


def test_riches_own_console_would_break_them():
    lines = _printed(lambda f: Console(file=f))
    assert LONG not in lines  # wrapped at 80 columns


def test_on_a_terminal_the_console_is_riches_own():
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    console = make_console(Tty())
    assert console.is_terminal and not console.soft_wrap

"""compare.md and the terminal tables, both from the same `Section`s."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table

from rig.compare.tables import Section


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def markdown(title: str, preamble: list[str], sections: list[Section],
             findings: list[str]) -> str:
    lines = [f"# {title}", ""]
    lines += [*preamble, ""]
    lines += ["## Findings", ""]
    lines += [f"- {f}" for f in findings]
    lines.append("")
    for sec in sections:
        lines += [f"## {sec.title}", ""]
        lines.append("| " + " | ".join(_md_cell(h) for h in sec.headers) + " |")
        lines.append("|" + "|".join("---" for _ in sec.headers) + "|")
        lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in sec.rows]
        lines.append("")
        lines += [f"{note}  " for note in sec.notes]
        lines.append("")
    return "\n".join(lines)


def print_tables(sections: list[Section], findings: list[str], console: Console | None = None,
                 ) -> None:
    console = console or Console()
    for sec in sections:
        table = Table(title=sec.title, title_justify="left", caption="\n".join(sec.notes),
                      caption_justify="left")
        for header in sec.headers:
            table.add_column(header, overflow="fold")
        for row in sec.rows:
            table.add_row(*row)
        console.print(table)
    console.rule("Findings")
    for f in findings:
        console.print(f"• {f}", highlight=False)


def progress_printer(console: Console) -> Any:
    """A callback for `execute_all`: one line per finished run."""

    def show(result: dict[str, Any], done: int, total: int) -> None:
        s = result["summary"]
        console.print(f"[{done}/{total}] {result['name']}: {s.get('exit')} "
                      f"({result['wall_s']:.1f} s)", highlight=False)

    return show

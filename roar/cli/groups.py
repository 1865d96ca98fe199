"""Command groups whose listings show each command's whole summary (click cuts them at 45 characters with "…")."""

from __future__ import annotations

from typer import _click as click  # typer vendors click: its groups take its own Context and HelpFormatter
from typer.core import TyperGroup


class FullHelpGroup(TyperGroup):
    """A typer group that lists its commands with their whole first sentence, wrapped to the terminal."""

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            command = self.get_command(ctx, name)
            if command is not None and not command.hidden:
                rows.append((name, command.get_short_help_str(limit=10_000)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

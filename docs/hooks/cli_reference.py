"""mkdocs hook: the command-line reference, generated from ``vvstrack.cli``'s argparse parsers.

``docs/reference/cli.md`` holds a title and the marker line ``<!-- cli-reference -->``; at build time
the marker is replaced by one section per command: its usage as argparse prints it and a table of its
options with their defaults, choices and help. The page cannot drift from the parser because it is
never written by hand; ``tests/test_docs.py`` checks the rendering covers every option of every
command.
"""

from __future__ import annotations

import argparse
from typing import Any

MARKER = "<!-- cli-reference -->"
WIDTH = 100


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """Command name -> its parser, in the order they were added."""
    for action in parser._actions:  # noqa: SLF001 - argparse keeps the sub-parsers here
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            return dict(action.choices)
    return {}


def _help_of(parser: argparse.ArgumentParser, name: str) -> str:
    for action in parser._actions:  # noqa: SLF001
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for choice in action._choices_actions:  # noqa: SLF001
                if choice.dest == name:
                    return choice.help or ""
    return ""


def _usage(parser: argparse.ArgumentParser) -> str:
    formatter = argparse.HelpFormatter(prog=parser.prog, width=WIDTH)
    formatter.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups)  # noqa: SLF001
    return formatter.format_help().strip()


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _argument(action: argparse.Action) -> str:
    if action.option_strings:
        names = ", ".join(action.option_strings)
        if action.nargs == 0:
            return f"`{names}`"
        metavar = action.metavar or action.dest.upper()
        if isinstance(metavar, tuple):
            metavar = " ".join(metavar)
        return f"`{names} {metavar}`"
    return f"`{action.metavar or action.dest}`"


def _default(action: argparse.Action) -> str:
    if action.required:
        return "required"
    if action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
        return ""
    value: Any = action.default
    if isinstance(value, (tuple, list)):
        value = " ".join(map(str, value))
    return f"`{value}`"


def _options_table(parser: argparse.ArgumentParser) -> list[str]:
    rows = ["| argument | default | choices | help |", "|---|---|---|---|"]
    exclusive = {id(a): group for group in parser._mutually_exclusive_groups for a in group._group_actions}  # noqa: SLF001
    for action in parser._actions:  # noqa: SLF001
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):  # noqa: SLF001
            continue
        default = _default(action)
        group = exclusive.get(id(action))
        if group is not None:
            others = [", ".join(a.option_strings) for a in group._group_actions if a is not action]  # noqa: SLF001
            default = ("required: " if group.required else "") + "one of this or " + ", ".join(f"`{o}`" for o in others)
        choices = ", ".join(f"`{c}`" for c in action.choices) if action.choices else ""
        if action.help == argparse.SUPPRESS:
            continue
        rows.append(f"| {_argument(action)} | {_cell(default)} | {choices} | {_cell(action.help or '')} |")
    return rows


def render(parser: argparse.ArgumentParser | None = None) -> str:
    """The reference in Markdown: the top-level usage, then one section per command."""
    if parser is None:
        from vvstrack.cli import _build_parser

        parser = _build_parser()
    lines = [
        parser.description or "",
        "",
        "```text",
        _usage(parser),
        "```",
        "",
        *_options_table(parser),
        "",
    ]
    for name, sub in _subcommands(parser).items():
        lines += [f"## `vvstrack {name}`", "", _help_of(parser, name).capitalize() + ".", ""]
        if sub.description:
            lines += [sub.description, ""]
        lines += ["```text", _usage(sub), "```", "", *_options_table(sub), ""]
    return "\n".join(lines)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """The mkdocs event: put the generated reference where the marker is."""
    if MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, render())

"""The documentation site: it builds strictly, its CLI reference is the parser's, its API pages are documented.

(The pages' code blocks are run by tests/test_examples.py.)
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import vvstrack
import vvstrack.io
from vvstrack.cli import _build_parser

ROOT = Path(__file__).parent.parent
DOCS = ROOT / "docs"
API_PAGES = sorted((DOCS / "reference" / "api").glob("*.md"))


def _hook():
    spec = importlib.util.spec_from_file_location("cli_reference", DOCS / "hooks" / "cli_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_readme_is_a_front_page() -> None:
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    first_block = re.search(r"```sh\n(.*?)```", readme, re.S).group(1).splitlines()
    assert [line.split("#")[0].strip() for line in first_block] == ["make demo", "make test"]
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", readme):
        assert (ROOT / image).exists(), image
    for link in re.findall(r"\]\((docs/[^)#]+)", readme):
        assert (ROOT / link).exists(), link


def test_site_is_ignored_and_built_by_make_docs() -> None:
    assert "site/" in (ROOT / ".gitignore").read_text().splitlines()
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^docs: .*\n(\t.*\n)*\t\$\(BIN\)/mkdocs build --strict", makefile, re.M)
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert ci.index("make docs") < ci.index("make test")


def test_cli_reference_is_generated_from_the_parser() -> None:
    """Every command, every option, its help and its choices are on the page the hook renders."""
    page = (DOCS / "reference" / "cli.md").read_text()
    hook = _hook()
    assert hook.MARKER in page and "docs/hooks/cli_reference.py" in (ROOT / "mkdocs.yml").read_text()
    parser = _build_parser()
    rendered = hook.render(parser)
    assert rendered == hook.render()  # the hook's default is the installed parser
    commands = _commands(parser)
    assert {"demo", "track", "detect", "ros", "design", "calibrate", "report"} <= set(commands)
    for name, sub in commands.items():
        section = rendered.split(f"## `vvstrack {name}`\n", 1)[1].split("\n## ", 1)[0]
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            for option in action.option_strings or [action.metavar or action.dest]:
                assert f"`{option}" in section, (name, option)
            if action.help:
                assert action.help.replace("|", "\\|") in section, (name, action.help)
            for choice in action.choices or ():
                assert f"`{choice}`" in section, (name, choice)
        assert sub.format_usage().split()[1:3] == ["vvstrack", name]


def _documented_names() -> list[str]:
    return [name for page in API_PAGES for name in re.findall(r"^::: (\S+)$", page.read_text(), re.M)]


def _resolve(dotted: str) -> object:
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


def test_api_pages_show_the_public_names() -> None:
    names = set(_documented_names())
    for required in ("ArticulatedModel", "Camera", "Estimator", "State", "Tracker", "TrackResult"):
        assert f"vvstrack.{required}" in names
    assert "vvstrack.detect.RingDetector" in names
    assert {f"vvstrack.io.{name}" for name in vvstrack.io.__all__} <= names


@pytest.mark.parametrize("dotted", _documented_names())
def test_every_documented_name_has_docstrings(dotted: str) -> None:
    """mkdocstrings cannot fail on a missing docstring, so this does: the name and its public members."""
    obj = _resolve(dotted)
    assert inspect.getdoc(obj), dotted
    if inspect.isclass(obj):
        for member, value in vars(obj).items():
            if member.startswith("_") or member in getattr(obj, "_fields", ()):
                continue
            if inspect.isfunction(value) or isinstance(value, (property, staticmethod, classmethod)):
                assert inspect.getdoc(value), f"{dotted}.{member}"


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="mkdocs is in the dev extra")
def test_site_builds_strictly(tmp_path: Path) -> None:
    """``mkdocs build --strict`` passes; the API shows the classes' parameters; the CLI page every command."""
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    estimator = (site / "reference" / "api" / "estimator.html").read_text()
    for parameter in ("pixel_sigma", "locked_joints", "feedforward"):
        assert parameter in estimator
    assert "from_markers_file" in (site / "reference" / "api" / "model.html").read_text()
    cli = (site / "reference" / "cli.html").read_text()
    for name in _commands(_build_parser()):
        assert f"vvstrack {name}" in cli
    assert (site / "index.html").exists() and (site / "frames.png").exists()

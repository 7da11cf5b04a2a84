"""Every ``--help`` of every command and subcommand (``vr-latency``, ``warpd``, ``vr-trace``, walked
from their parsers, so a new subcommand is checked too) fits 80 columns and shows an example."""

from __future__ import annotations

import argparse
import contextlib
import io

import pytest

from devices.cli import _parser as trace_parser
from latency.cli import _parser as latency_parser
from warp.cli import build_parser as warpd_parser

WIDTH = 80


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if sub is not parser:
                    yield from _walk(sub, (*path, name))


def _parsers() -> dict[str, argparse.ArgumentParser]:
    out = {}
    for prog, make in (("vr-latency", latency_parser), ("warpd", warpd_parser), ("vr-trace", trace_parser)):
        for path, parser in _walk(make()):
            out[" ".join((prog, *path))] = parser
    return out


PARSERS = _parsers()


@pytest.fixture
def helps(monkeypatch) -> dict[str, str]:
    """Every help as an 80-column terminal shows it (argparse reads COLUMNS)."""
    monkeypatch.setenv("COLUMNS", str(WIDTH))
    return {name: p.format_help() for name, p in PARSERS.items()}


def long_lines(text: str, width: int = WIDTH) -> list[str]:
    return [line for line in text.splitlines() if len(line) > width]


def has_example(prog: str, text: str) -> bool:
    """An example: a line after the usage that runs this very command (``prog ...``)."""
    body = text.split("\n", 1)[1] if "\n" in text else ""
    usage_end = body.find("\n\n")
    rest = body[usage_end:] if usage_end >= 0 else body
    return any(line.strip().startswith(prog + " ") or line.strip() == prog for line in rest.splitlines())


def test_every_command_is_walked():
    names = set(PARSERS)
    assert len(names) >= 20
    assert {"vr-latency budget", "vr-latency registration", "vr-latency sweep", "warpd warp", "warpd stats",
            "warpd bench", "warpd serve", "vr-trace record"} <= names


@pytest.mark.parametrize("prog", list(PARSERS))
def test_help_fits_80_columns_and_has_an_example(helps, prog):
    text = helps[prog]
    assert long_lines(text) == [], f"{prog} --help has lines over {WIDTH} columns"
    assert has_example(prog, text), f"{prog} --help shows no example of {prog}"


def test_the_checks_can_fail():
    """Negative controls: a long line and a help without an example are caught."""
    p = argparse.ArgumentParser(prog="demo", description="x" * 90, formatter_class=argparse.RawDescriptionHelpFormatter)
    assert long_lines(p.format_help())
    assert not has_example("demo", p.format_help())
    p = argparse.ArgumentParser(prog="demo", epilog="examples:\n  demo --go", formatter_class=argparse.RawDescriptionHelpFormatter)
    assert has_example("demo", p.format_help())


def test_help_is_what_the_command_prints(helps, capsys):
    """The walked text is the text ``--help`` prints (the same parser, not a copy)."""
    from latency.cli import main
    with pytest.raises(SystemExit), contextlib.redirect_stderr(io.StringIO()):
        main(["sweep", "--help"])
    assert capsys.readouterr().out == helps["vr-latency sweep"]

"""Every subcommand's ``--help`` prints its own usage (issue 29: ``calibrate pad --help`` printed
the sensors calibration's, ``texture --help`` showed its optional ACTION as required)."""

from __future__ import annotations

import argparse
import contextlib
import io

import pytest

from palpate.cli import build_parser, main


def _commands(parser: argparse.ArgumentParser, prefix: tuple = ()) -> list[tuple]:
    """Every command line of the parser tree (("simulate",), ("texture", "train"), ...)."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.append(prefix + (name,))
                out += _commands(sub, prefix + (name,))
    return out


COMMANDS = _commands(build_parser()) + [("calibrate", "pad")]


def _help(argv) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit) as done:
        main([*argv, "--help"])
    assert done.value.code == 0
    return buf.getvalue()


def test_every_subcommand_is_listed():
    names = {c[0] for c in COMMANDS}
    assert {"simulate", "estimate", "deploy", "calibrate", "texture", "fuse", "sweep",
            "emulate"} <= names
    assert ("texture", "train") in COMMANDS


@pytest.mark.parametrize("argv", COMMANDS, ids=" ".join)
def test_help_prints_its_own_usage(argv):
    text = _help(argv)
    first = text.splitlines()[0]
    assert first.startswith(f"usage: palpate {' '.join(argv)}"), first
    # Its own options only: the pad's page has no sensor ports, the sensors' page has them.
    if argv == ("calibrate", "pad"):
        assert "--sphere" in text and "--arm-port" not in text
        assert "fits the pad's measurement model" in text and "ellipsoid" not in text
    if argv == ("calibrate",):
        assert "--arm-port" in text
        assert "hard and soft iron (ellipsoid fit)" in " ".join(text.split())


def test_texture_action_is_shown_optional():
    usage = _help(["texture"]).split("\n\n")[0]
    assert "[ACTION]" in usage, usage

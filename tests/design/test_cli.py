"""The command line's exit codes: a crash or an interruption never reads as a verdict."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import design.cli as cli
from design.cli import EXIT_INTERNAL, EXIT_INTERRUPTED, main


@pytest.mark.parametrize("error", [RuntimeError("solver exploded"), MemoryError(), ValueError("x")])
def test_an_internal_error_has_its_own_exit_code_and_a_one_line_message(monkeypatch, capsys, error):
    def crash(args):
        raise error

    monkeypatch.setattr(cli, "_cmd_check", crash)
    assert main(["check"]) == EXIT_INTERNAL == 4
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"internal error ({type(error).__name__}" in err and "not a verdict" in err
    path = Path(re.search(r"details in (\S+)$", err.strip()).group(1))
    details = path.read_text()
    assert "Traceback (most recent call last)" in details and "command: loadwatch check" in details
    path.unlink()


def test_an_interruption_is_not_a_verdict(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_cmd_check", interrupted)
    assert main(["check"]) == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "loadwatch: interrupted\n"

"""The command lines' shared helpers: one-line argparse errors, one-line messages."""

from __future__ import annotations

import pytest

from cable_env.bench.commandline import OneLineParser, error_message


def test_a_bad_flag_is_one_error_line_and_status_2(capsys):
    p = OneLineParser(description="x")
    p.add_argument("--n", type=int)
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["--n", "many"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err == "error: argument --n: invalid int value: 'many'\n"


def test_error_lines_carry_no_second_error_prefix():
    assert error_message(ValueError("Error: the file m.zip wasn't a zip-file")) == (
        "the file m.zip wasn't a zip-file"
    )
    assert error_message(ValueError("first line\nsecond line")) == "first line"
    assert error_message(ValueError("error: error: twice")) == "twice"
    assert error_message(KeyError()) == "KeyError"  # no message: the type names it

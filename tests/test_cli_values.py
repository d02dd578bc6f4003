"""cli_values: a command-line number out of range is a usage error (exit status 2) naming the range."""
import argparse

import pytest

from cli_values import float_in, int_at_least, positive_float


def parser_with(value_type) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tool")
    parser.add_argument("--value", type=value_type)
    return parser


def usage_error(parser: argparse.ArgumentParser, text: str, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["--value", text])
    assert exit_info.value.code == 2
    return capsys.readouterr().err


def test_int_at_least_accepts_the_minimum_and_rejects_below(capsys):
    parser = parser_with(int_at_least(1, "0 = all"))
    assert parser.parse_args(["--value", "1"]).value == 1
    message = usage_error(parser, "0", capsys)
    assert "argument --value: must be an integer >= 1 (0 = all), got 0" in message
    assert "got 'x'" in usage_error(parser, "x", capsys)


@pytest.mark.parametrize("closed_high, high_ok", [(False, False), (True, True)])
def test_float_in_upper_bound(closed_high, high_ok, capsys):
    parser = parser_with(float_in(0.0, 1.0, closed_high=closed_high))
    assert parser.parse_args(["--value", "0"]).value == 0.0
    if high_ok:
        assert parser.parse_args(["--value", "1"]).value == 1.0
    else:
        assert "must be a number in [0, 1), got '1'" in usage_error(parser, "1", capsys)
    assert "must be a number in" in usage_error(parser, "nan", capsys)


@pytest.mark.parametrize("text", ["0", "-1", "inf", "nan", "abc"])
def test_positive_float_rejects_non_positive_and_non_finite(text, capsys):
    assert "must be a finite number > 0" in usage_error(parser_with(positive_float), text, capsys)


def test_positive_float_accepts_a_small_positive_number():
    assert parser_with(positive_float).parse_args(["--value", "1e-4"]).value == 1e-4

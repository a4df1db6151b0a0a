"""The integer argument types of the lab's command lines (pure)."""

import argparse

import pytest

from hoist_experiments.cli_types import int_in


@pytest.mark.parametrize('low,high,good,bad,rule', [
    (1, None, ['1', '7'], ['0', '-2', 'x', '1.5'], '--rigs must be a positive integer'),
    (0, None, ['0', '9'], ['-1', ''], '--rigs must be a non-negative integer'),
    (0, 99, ['0', '99'], ['100', '-1', 'fifty'], '--rigs must be an integer in 0..99'),
    (5, None, ['5'], ['4'], '--rigs must be an integer >= 5'),
])
def test_int_in_takes_the_range_and_names_the_rule(low, high, good, bad, rule):
    parse = int_in('--rigs', low, high)
    assert [parse(t) for t in good] == [int(t) for t in good]
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError, match=rule) as exc:
            parse(text)
        assert repr(text) in str(exc.value) or text in str(exc.value)


def test_an_argparse_error_names_the_flag(capsys):
    parser = argparse.ArgumentParser(prog='tool')
    parser.add_argument('--seed', type=int_in('seed', 0))
    with pytest.raises(SystemExit):
        parser.parse_args(['--seed', '-3'])
    assert 'seed must be a non-negative integer (got -3)' in capsys.readouterr().err

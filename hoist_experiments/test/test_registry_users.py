"""The experiments read the one list of controllers (hoist_control.registry), never a copy."""

from hoist_control.registry import DISPLAY_NAMES, LABELS


def test_the_results_and_figures_read_the_table():
    from hoist_experiments import figures, results

    assert results.LABELS is LABELS and figures.DISPLAY_NAMES is DISPLAY_NAMES

"""Fixtures of the issue-11 tests (hoist-sweep, hoist-tune)."""

import textwrap

import pytest

#: A small priors file on the short profile (a few seconds per rig).
TINY = textwrap.dedent("""\
    base_scenario: short.yaml
    parameters:
      tension_lag_hz: {dist: log_uniform, low: 10.0, high: 100.0,
                       set: [sensors.tension_filter_hz]}
      input_delay_samples: {dist: choice, values: [0, 1, 2], set: [valve.input_delay_samples]}
      null_shift_1_v: {dist: uniform, low: -0.2, high: 0.2, set: ['valve.null_bias_v[0]']}
      rope_ea_n: {dist: uniform, low: 0.75e+6, high: 1.45e+6,
                  set: ['ropes.ea_n[0]', 'ropes.ea_n[1]']}
      rope_ea_known: {dist: choice, values: [true, false],
                      if_true: {ropes.nominal_ea_n: rope_ea_n}}
      drum_mismatch_m:
        dist: uniform
        low: 1.5e-5
        high: 6.0e-5
        set:
          - {key: 'drums.radius_m[0]', offset: 0.2, scale: 1.0}
          - {key: 'drums.radius_m[1]', offset: 0.2, scale: -1.0}
    """)


@pytest.fixture(scope='session')
def tiny_priors_path(tmp_path_factory):
    """Path of :data:`TINY` written to a file."""
    p = tmp_path_factory.mktemp('priors') / 'priors.yaml'
    p.write_text(TINY)
    return p

# Priors of hoist-sweep / hoist-tune (issue 11): distributions over scenario parameters.
# Every range is the "plausible range" column of docs/fidelity.md, section 1 (written before
# any controlled run of a variant), cited per line; the three parameters fidelity.md has no
# range for (drum mismatch, payload, peak speed) got theirs in docs/robustness.md, section 1,
# committed before the first sweep. Do not change a range after seeing results.
#
# dist: uniform (low, high) | log_uniform (low, high > 0) | choice (values: [...]).
# set: scenario keys the sampled value goes to, 'section.param' or 'section.param[j]' for one
#      element of a pair; a mapping {key: ..., offset: a, scale: b} sets a + b * value.
# if_true (choice of true/false only): {scenario key: other parameter}, set when true.
# Parameters are drawn in file order, one draw each, from the rig's own generator.
base_scenario: paper_rig.yaml
parameters:
  tension_lag_hz:            # docs/fidelity.md:27 "first-order, 10-100 Hz"
    dist: log_uniform
    low: 10.0
    high: 100.0
    set: [sensors.tension_filter_hz]
  input_delay_samples:       # docs/fidelity.md:28 "0-2 samples"
    dist: choice
    values: [0, 1, 2]
    set: [valve.input_delay_samples]
  valve_bandwidth_hz:        # docs/fidelity.md:29 "40-150 Hz"
    dist: log_uniform
    low: 40.0
    high: 150.0
    set: [valve.bandwidth_hz]
  dead_zone_fraction:        # docs/fidelity.md:30 "0-3 % (servo)"; the paper's valves are servo
    dist: uniform
    low: 0.0
    high: 0.03
    set: [valve.dead_zone_fraction]
  null_shift_1_v:            # docs/fidelity.md:31 "0-2 % of rated input per valve" (10 V), either sign
    dist: uniform
    low: -0.2
    high: 0.2
    set: ['valve.null_bias_v[0]']
  null_shift_2_v:            # docs/fidelity.md:31, the other valve, drawn independently
    dist: uniform
    low: -0.2
    high: 0.2
    set: ['valve.null_bias_v[1]']
  rope_ea_n:                 # docs/fidelity.md:32 "0.75e6-1.45e6 N"; one rope stock for both ropes
    dist: uniform
    low: 0.75e+6
    high: 1.45e+6
    set: ['ropes.ea_n[0]', 'ropes.ea_n[1]']
  rope_ea_known:             # docs/fidelity.md:32 "known (true = design) and unknown (design keeps 1.4e6)"
    dist: choice
    values: [true, false]
    if_true: {ropes.nominal_ea_n: rope_ea_n}
  catenary_span_m:           # docs/fidelity.md:33 "1.0-2.0 m"
    dist: uniform
    low: 1.0
    high: 2.0
    set: [ropes.catenary_length_m]
  tension_noise_n:           # docs/fidelity.md:34 "1.5-10 N (0.03-0.2 % FS)"
    dist: log_uniform
    low: 1.5
    high: 10.0
    set: [sensors.tension_noise_n]
  pressure_noise_pa:         # docs/fidelity.md:34 "pressure transducers 0.1-0.25 % FS" of 25 MPa
    dist: log_uniform
    low: 2.5e+4
    high: 6.25e+4
    set: [sensors.pressure_noise_pa]
  drum_ripple_fraction:      # docs/fidelity.md:35 "0.5-3 %"
    dist: uniform
    low: 0.005
    high: 0.03
    set: [drums.ripple_fraction]
  drum_mismatch_m:           # docs/robustness.md, section 1 (no range in fidelity.md)
    dist: uniform
    low: 1.5e-5
    high: 6.0e-5
    set:
      - {key: 'drums.radius_m[0]', offset: 0.2, scale: 1.0}
      - {key: 'drums.radius_m[1]', offset: 0.2, scale: -1.0}
  payload_kg:                # docs/robustness.md, section 1 (no range in fidelity.md)
    dist: uniform
    low: 150.0
    high: 250.0
    set: [conveyance.mass_kg]
  peak_speed_mps:            # docs/robustness.md, section 1 (no range in fidelity.md)
    dist: uniform
    low: 0.5
    high: 1.5
    set: [profile.peak_speed_mps]

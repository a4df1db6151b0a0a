# Sensitivity variant (docs/fidelity.md): every effect at the centre of its prior range,
# fixed before any controlled run (not tuned).
base: ../paper_rig.yaml
name: combined_central
sensors:
  tension_filter_hz: 20.0
  tension_noise_n: 5.0
  pressure_noise_pa: 5.0e+4
valve:
  input_delay_samples: 1
  dead_zone_fraction: 0.01
ropes:
  ea_n: [1.1e+6, 1.1e+6]
  nominal_ea_n: 1.1e+6
  catenary_length_m: 1.5
drums:
  ripple_fraction: 0.02

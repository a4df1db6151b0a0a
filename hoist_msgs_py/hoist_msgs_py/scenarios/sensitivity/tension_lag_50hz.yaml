# Sensitivity variant (docs/fidelity.md): a 50 Hz first-order lag in the tension chain.
base: ../paper_rig.yaml
name: tension_lag_50hz
sensors:
  tension_filter_hz: 50.0

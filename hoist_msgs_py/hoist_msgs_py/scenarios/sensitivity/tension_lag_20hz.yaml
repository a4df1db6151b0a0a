# Sensitivity variant (docs/fidelity.md): a 20 Hz first-order lag in the tension chain.
base: ../paper_rig.yaml
name: tension_lag_20hz
sensors:
  tension_filter_hz: 20.0

# Sensitivity variant (docs/fidelity.md): a 10 Hz first-order lag in the tension chain.
base: ../paper_rig.yaml
name: tension_lag_10hz
sensors:
  tension_filter_hz: 10.0

# Sensitivity variant (docs/fidelity.md): catenary span 1.0 m (default 2.0 m).
base: ../paper_rig.yaml
name: span_1_0m
ropes:
  catenary_length_m: 1.0

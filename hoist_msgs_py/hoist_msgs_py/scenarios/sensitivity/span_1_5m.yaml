# Sensitivity variant (docs/fidelity.md): catenary span 1.5 m (default 2.0 m).
base: ../paper_rig.yaml
name: span_1_5m
ropes:
  catenary_length_m: 1.5

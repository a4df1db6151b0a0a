# Sensitivity variant (docs/fidelity.md): null shift of +0.2 V / -0.2 V (2 % of rated input).
base: ../paper_rig.yaml
name: valve_null_shift
valve:
  null_bias_v: [0.2, -0.2]

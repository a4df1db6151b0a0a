# Sensitivity variant (docs/fidelity.md): EA = 0.8e6 N, the design keeps the datasheet 1.4e6 N.
base: ../paper_rig.yaml
name: rope_soft_unknown
ropes:
  ea_n: [0.8e+6, 0.8e+6]

# Sensitivity variant (docs/fidelity.md): EA = 0.8e6 N (13 mm^2 x 62 GPa), known to the design.
base: ../paper_rig.yaml
name: rope_soft_known
ropes:
  ea_n: [0.8e+6, 0.8e+6]
  nominal_ea_n: 0.8e+6

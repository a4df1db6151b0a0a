# Sensitivity variant (docs/fidelity.md): drum speed ripple 3 % (default 1 %).
base: ../paper_rig.yaml
name: drum_ripple_3pct
drums:
  ripple_fraction: 0.03

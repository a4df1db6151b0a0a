# Sensitivity variant (docs/fidelity.md): spool overlap of 3 % of full opening.
base: ../paper_rig.yaml
name: valve_dead_zone_3pct
valve:
  dead_zone_fraction: 0.03

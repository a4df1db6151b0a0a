# Sensitivity variant (docs/fidelity.md): servo-valve spool bandwidth 40 Hz (default 80 Hz).
base: ../paper_rig.yaml
name: valve_40hz
valve:
  bandwidth_hz: 40.0

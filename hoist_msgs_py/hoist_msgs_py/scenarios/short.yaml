# A ~3.5 s profile of the paper's rig for CI (same physics, 0.3 m hoist).
base: paper_rig.yaml
name: short
profile:
  idle_start_s: 0.1
  hoist_height_m: 0.3
  peak_speed_mps: 0.3
  accel_time_s: 0.5
  stop_s: 0.3
  idle_end_s: 0.2

# Parameters of the simulated rig (node 'rig' of rig_sim), with their defaults.
#   rig_sim --ros-args -r __ns:=/hoist --params-file hoist_plant/config/rig_sim.yaml
# Every parameter is read-only after start; an invalid value stops the node with exit code 2
# and a message naming the parameter. See docs/timing.md for the timing modes and the watchdog.
/**/rig:
  ros__parameters:
    # --- the simulation (rig_sim only)
    scenario: ''                 # scenario YAML file; '' = the packaged paper rig
    seed: -1                     # -1 = the scenario's sim.seed
    overrides: ''                # YAML mapping of dotted keys, e.g. '{profile.hoist_height_m: 0.3}'
    # --- lifecycle (rig node): true = configure and activate at start (a managed rig_sim:
    #     false, then hoist-lifecycle rig configure / activate)
    autostart: true
    # --- timing (rig node, shared with rig_driver)
    timing: lockstep             # lockstep | realtime
    executor: events             # events (rclpy.experimental.EventsExecutor) | single_threaded
    publish_clock: true          # /clock = k * dt_s with every measurement
    clock_period_samples: 1      # /clock with every n-th measurement (1 = the contract)
    realtime_warmup_samples: 0   # realtime: run this many samples lock-step first (runner: 100)
    max_steps: 0                 # 0 = the whole profile
    exit_at_end: false           # true: exit 0 when the profile ends (the graph runner's choice)
    exit_on_fault: false         # true: exit 3 once a fault is latched and reported
    exit_linger_s: 0.3           # keep the node up this long before exiting (last messages)
    diagnostics_period_s: 1.0    # /diagnostics status period, wall seconds
    # --- start of the run: wait for the graph before sample 0
    # Lock-step: sample 0 goes out only once the graph is there (a sample published before
    # its subscribers exist is lost, and the rig would wait for its command for ever).
    start.measurement_subscribers: 4   # tdo, cdo, controller, recorder (3 without a recorder)
    start.command_publishers: 1        # the controller
    start.settle_s: 2.0                # let the other pairs (recorder <-> controller) match too
    start.timeout_s: 0.0               # 0 = wait for ever; else exit 5 after this long
    first_command_timeout_s: 0.0       # lock-step: fault if command 0 has not come (0 = never)
    # --- safety (docs/timing.md): clamp, NaN rejection, watchdog, limits
    command_timeout_s: 0.020     # watchdog on wall time in both timing modes
    limits.voltage_max_v: 10.0   # valve commands are clamped to +-this
    limits.tension_max_n: 5000.0
    limits.tension_difference_max_n: 2500.0
    limits.pressure_max_pa: 16.0e+6     # chamber pressures and |load pressures| (supply 15 MPa)
    limits.stroke_max_m: 0.075          # |x_p| from mid-stroke (model end stops at +-0.08 m)

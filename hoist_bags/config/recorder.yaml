# Parameters of the recorder node (hoist_bags/recorder_node.py); see docs/bags.md.
# Load with: recorder --ros-args --params-file hoist_bags/config/recorder.yaml
/**/recorder:
  ros__parameters:
    output: ''                 # bag directory; '' -> bags/<label_>YYYYmmdd-HHMMSS
    label: ''                  # run label in custom_data (hoist.label); '' -> directory name
    topics: [rig/measurement, rig/applied_voltage, tdo/estimate, cdo/estimate,
             controller/valve_command, /clock, /diagnostics]
    chunk_span_s: 0.1          # close and flush an MCAP chunk every 0.1 s of sample time
    chunk_bytes: 524288        # ... or at 512 kB
    reorder_horizon_s: 0.5     # sample time released while a topic has not been seen yet
    stall_timeout_s: 1.0       # wall s after which a silent topic no longer holds the buffer
    diagnostics_period_s: 1.0  # counts on /diagnostics every second (0: never)
    metadata: ['']             # extra custom_data, "key=value"

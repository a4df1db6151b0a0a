# Parameters of the real-rig driver (node 'rig', console script rig_driver).
#   rig_driver --ros-args -r __ns:=/hoist --params-file hoist_plant/config/rig_driver.yaml
# The UDP link to the real-time target (docs/udp-protocol.md) and the rig node's timing and
# safety (the same parameters as rig_sim; see docs/real-rig.md before pointing it at oil).
/**:
  ros__parameters:
    # --- the real-time target (xPC / Speedgoat / fake_rig_target)
    target_host: 127.0.0.1      # loopback unless the target is on another machine
    target_port: 25000
    local_host: 127.0.0.1       # bind address of the driver's socket
    local_port: 0               # 0: any free port
    timeout_s: 0.05             # no measurement for this long after a command: backend error
    open_timeout_s: 2.0         # the target must answer RESET within this
    resend_after_s: 0.01        # resend an unanswered command after this (0: never)
    # --- lifecycle (docs/real-rig.md): false = come up unconfigured, bring up with
    #     hoist-lifecycle rig configure / activate; true = configure and activate at start
    autostart: false
    # --- timing and safety (the rig node)
    timing: lockstep            # lockstep with a lock-step target; realtime with a 1 kHz target
    command_timeout_s: 0.02     # watchdog on wall time: 0 V and a latched fault
    limits:
      voltage_max_v: 10.0
      tension_max_n: 6000.0
      tension_difference_max_n: 2000.0
      pressure_max_pa: 16.0e6
      stroke_max_m: 0.2
    publish_clock: true
    exit_at_end: false
    exit_on_fault: false
    diagnostics_period_s: 1.0

# Parameters of the `controller` node (hoist_control.controller_node); docs/nodes.md describes
# each one. Load with:
#   controller --ros-args -r __ns:=/hoist --params-file hoist_control/config/controller.yaml
# Doubles must be written with a decimal point (150.0, not 150) or the node refuses them.
/**/controller:
  ros__parameters:
    use_sim_time: true
    controller: mdobc           # none | pi | bc | tdo_bc | cdo_bc | mdobc (run-time settable)
    dt_s: 0.001                 # sample period, s; must equal the rig's
    estimate_timeout_s: 0.05    # wall time to wait for an estimate of k-1 before fallback, s
    restart_ramp_s: 0.05        # bumpless ramp after a mid-run start / change, s (0: off)
    executor: events            # events (EventsExecutor) | single_threaded
    # Gains (run-time settable, checked against the conditions after (19)). The defaults are
    # hoist_control.gains.Gains() (the one shared gain set of docs/controllers.md); uncomment
    # a line to override it. Arrays hold one value per cylinder.
    #   gains.k1: [150.0, 150.0]          # k_11, k_21, 1/s
    #   gains.k2: [50.0, 50.0]            # k_12, k_22, 1/s
    #   gains.k3: [60.0, 60.0]            # k_13, k_23, 1/s
    #   gains.kp_v_per_n: 0.012           # PI K_p, V/N
    #   gains.ki_v_per_n_s: 0.05          # PI K_I, V/(N s)
    #   gains.centring_rate_per_s: 0.5    # common-mode centring rate, 1/s
    #   gains.accel_filter_s: 0.01        # head-sheave acceleration filter, s
    #   gains.lambda_s: [0.1, 0.1]        # = the tdo node's lambda_s (for (19) only)
    #   gains.cdo_gain_matrix: [20.0, 0.1, 0.1, 20.0]   # = the cdo node's gain_matrix
    # Design model (8): defaults from this scenario (empty = packaged paper rig); any
    # design.<key> given here wins (keys: see docs/nodes.md).
    scenario_file: ''

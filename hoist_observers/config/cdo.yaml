# Parameters of the `cdo` node (hoist_observers.cdo_node); docs/nodes.md describes each one.
# Load with: cdo --ros-args -r __ns:=/hoist --params-file hoist_observers/config/cdo.yaml
# Doubles must be written with a decimal point (20.0, not 20) or the node refuses them.
/**/cdo:
  ros__parameters:
    use_sim_time: true
    dt_s: 0.001                 # sample period, s; must equal the rig's
    # CDO gain matrix A = [k_d11, k_d12, k_d21, k_d22] of (13)-(15), row-major, 1/s;
    # every eigenvalue of A must have a positive real part (-A Hurwitz), rows diagonally
    # dominant (the core's rule).
    gain_matrix: [20.0, 0.1, 0.1, 20.0]
    executor: events            # events (EventsExecutor) | single_threaded
    # Design model (8): defaults from this scenario (empty = packaged paper rig); any
    # design.<key> given here wins (keys: see tdo.yaml and docs/nodes.md).
    scenario_file: ''

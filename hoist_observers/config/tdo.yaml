# Parameters of the `tdo` node (hoist_observers.tdo_node); docs/nodes.md describes each one.
# Load with: tdo --ros-args -r __ns:=/hoist --params-file hoist_observers/config/tdo.yaml
# Doubles must be written with a decimal point (0.1, not 0) or the node refuses them.
/**/tdo:
  ros__parameters:
    use_sim_time: true
    dt_s: 0.001                 # sample period, s; must equal the rig's
    lambda_s: [0.1, 0.1]        # TDO time constants lambda_1, lambda_2 of (9)-(12), s (> 0)
    executor: events            # events (EventsExecutor) | single_threaded
    # The design model (8): the defaults come from the design section of this scenario
    # (empty = the packaged paper rig, hoist_msgs_py/scenarios/paper_rig.yaml). Any
    # design.<key> given here wins over the scenario, e.g.
    #   design.rope_ea_n: 1.4e6
    # Keys: piston_area_m2 moving_mass_kg damping_n_s_per_m leakage_m3_per_s_pa
    # total_volume_m3 bulk_modulus_pa supply_pressure_pa rated_pressure_drop_pa
    # rated_flow_m3_per_s max_voltage_v sin_gamma rope_ea_n rope_free_length_m stroke_m
    # gravity_mps2 nominal_drum_radius_m
    scenario_file: ''

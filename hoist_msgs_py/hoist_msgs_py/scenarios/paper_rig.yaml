# The paper's rig (Zang, Chen, Zhao 2022, Tables 1-2) as simulated by hoist_plant.
# Every number of the simulation lives here; docs/rig-model.md gives the source or reasoning
# of each. Table 2 values are verbatim. The uncontrolled case (valves at 0 V) is the only
# calibrated one: drums.radius_m and drums.speed_loop_bandwidth_hz were chosen so that its
# peak and RMSE of the measured F_z1 - F_z2 come within 15 % of the paper's 417.9 N and
# 106.5 N (docs/rig-model.md, "Calibration"). Nothing was tuned against a controlled case.
name: paper_rig
hydraulics:
  piston_area_m2: 1.88e-3          # Table 2, A_p (double-rod: both sides)
  total_volume_m3: 0.38e-3         # Table 2, V_t (both chambers and lines)
  bulk_modulus_pa: 6.9e+8          # Table 2, beta_e
  leakage_m3_per_s_pa: 6.9e-13     # Table 2, C_tl (cross-piston)
  supply_pressure_pa: 15.0e+6      # Table 2, p_s
  tank_pressure_pa: 0.0            # return line at atmosphere; lower pressure bound
  min_volume_fraction: 0.05        # numerical floor of a chamber volume (never reached)
valve:
  rated_flow_m3_per_s: 5.0e-4      # Table 2, Q_r = 30 L/min
  rated_pressure_drop_pa: 21.0e+6  # Table 2, Delta p_r
  max_voltage_v: 10.0              # Table 2, u_max
  bandwidth_hz: 80.0               # spool natural frequency (30 L/min servo-valve class)
  damping_ratio: 0.7
  null_bias_v: [0.0, 0.0]          # valves nulled (a bias would move the cylinders at 0 V)
  linear_region_pa: 1.0e+5         # orifice law linear below 0.1 MPa (regularisation)
  hysteresis_fraction: 0.01        # 1 % of rated input (datasheets: < 3 %)
  dead_zone_fraction: 0.0          # critically centred spool (sensitivity knob, docs/fidelity.md)
  input_delay_samples: 0           # command applied over the sample it was computed for
cylinders:
  moving_mass_kg: 110.0            # Table 2, m_i (rod + head sheave)
  damping_n_s_per_m: 25000.0       # Table 2, B_p
  stroke_m: 0.16                   # end stops at +-0.08 m (V_t / A_p = 0.20 m of oil)
  end_stop_stiffness_n_per_m: 5.0e+7
  end_stop_damping_n_s_per_m: 2.0e+4
  seal_coulomb_n: 120.0            # PTFE servo-cylinder seals, ~0.4 % of A_p p_s
  seal_static_n: 180.0             # break-away 1.5 x sliding
  stribeck_velocity_mps: 0.005
  seal_bristle_stiffness_n_per_m: 1.0e+6   # LuGre sigma_0: 0.12 mm pre-sliding
  seal_bristle_damping_n_s_per_m: 2000.0   # LuGre sigma_1
ropes:
  ea_n: [1.40e+6, 1.40e+6]         # 6 mm steel rope: ~15 mm^2 metal x ~95 GPa
  nominal_ea_n: 1.40e+6
  damping_time_s: 7.0e-4           # material damping: ~2 % at the 8-9 Hz bounce mode
  sin_gamma: 0.5                   # gamma = 30 deg: drum 1 m below, 1.7 m beside the sheave
  catenary_length_m: 2.0           # drum to head sheave
  vertical_length_m: 5.0           # head sheave to conveyance at the bottom (0.5 m at top)
  sheave_mass_kg: 4.0              # J / R^2 of a 0.5 m (Table 1), ~8 kg steel sheave
  sheave_coulomb_n: [20.0, 20.0]   # ~2 % of the rope tension (bearing + bending losses)
  sheave_viscous_n_s_per_m: 10.0
  sheave_bristle_stiffness_n_per_m: 2.0e+4   # LuGre sigma_0: 1 mm pre-sliding
  sheave_bristle_damping_n_s_per_m: 200.0
drums:
  nominal_radius_m: 0.2            # Table 1, drum diameter 0.4 m
  radius_m: [0.20003, 0.19997]     # CALIBRATED: +-30 um effective winding radius
  speed_loop_bandwidth_hz: [2.25, 3.0]   # CALIBRATED: two separately tuned PI speed loops
  speed_loop_damping_ratio: 0.8
  equivalent_mass_kg: 1000.0       # load sensitivity of a valve-driven hydraulic motor drive
  ripple_fraction: 0.01            # hydraulic-motor speed ripple, 1 %
  ripple_per_rev: 9.0              # a 9-piston motor, direct drive
conveyance:
  mass_kg: 200.0                   # Table 1, hoisting weight
  tilt_inertia_kg_m2: 2.6          # 200 kg box 0.375 x 0.125 m: M (w^2 + h^2) / 12
  rope_half_spacing_m: 0.1         # ropes 0.2 m apart on the 0.375 m conveyance
  tilt_stiffness_n_m_per_rad: 4000.0     # = 2 a^2 EA / L_0, the ropes' own tilt stiffness
  tilt_damping_n_m_s_per_rad: 20.0       # ~7 % in the tilt mode
  vertical_damping_n_s_per_m: 100.0
  guide_coulomb_n: [20.0, 10.0]    # guide shoes, the rope-1 side tighter
  guide_bristle_stiffness_n_per_m: 5.0e+4
  guide_bristle_damping_n_s_per_m: 500.0
structure:
  modal_mass_kg: 150.0             # upper-platform beam carrying both cylinders
  frequency_hz: 20.0
  damping_ratio: 0.02              # welded steel frame
  participation: [1.0, 0.8]        # mode shape at cylinder 1 and 2
disturbances:
  air_density_kg_m3: 1.2
  drag_area_m2: 0.155              # C_d 1.1 x 0.375 x 0.375 m
  mean_airflow_mps: 0.0
  gust_std_mps: 2.0
  gust_time_constant_s: 0.5
  pressure_centre_offset_m: 0.03   # centre of pressure 3 cm towards rope 1
  catenary_damping_ratio: 0.01
  catenary_rms_m: 0.001            # transverse string vibration of the catenary span
  rope_mass_per_m_kg: 0.14         # 6 mm steel rope
sensors:
  adc_bits: 16                     # PCI-1716
  adc_span_v: 20.0                 # +-10 V input range
  signal_span_v: 8.0               # 4-20 mA conditioned to 2-10 V
  tension_full_scale_n: 5000.0     # load cell range -> 0.19 N per LSB
  tension_noise_n: 1.5             # 0.03 % FS
  tension_filter_hz: 0.0           # no lag in the tension chain (sensitivity knob)
  pressure_full_scale_pa: 25.0e+6  # 250 bar transducers -> 954 Pa per LSB
  pressure_noise_pa: 2.0e+4        # 0.08 % FS
  position_range_m: 0.2            # -> 7.6 um per LSB
  position_noise_m: 5.0e-6
  velocity_filter_hz: 50.0         # rig-side velocity: filtered difference of x_p
  encoder_counts_per_rev: 20000    # 5000-line quadrature encoder -> 63 um of rope
  drum_velocity_filter_hz: 20.0
profile:
  idle_start_s: 7.0
  hoist_height_m: 4.5              # Table 1
  peak_speed_mps: 1.0
  accel_time_s: 1.5                # raised cosine: peak acceleration 1.05 m/s^2
  stop_s: 4.0
  idle_end_s: 7.0                  # total 30 s
sim:
  dt_s: 1.0e-3                     # the paper's sampling time
  substeps: 4                      # RK4, h = 0.25 ms
  seed: 0
  gravity_mps2: 9.81

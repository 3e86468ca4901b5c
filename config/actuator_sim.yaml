# True plant (Section 4 of the paper) and sensor chain, for actuator_sim_node and the
# offline tools (simulate, paper, montecarlo). ROS 2 params-file format.
/**:
  ros__parameters:
    plant:
      inertia_kgm2: 30.0  # kg·m², Load inertia J_m.
      viscous_damping_nms_per_rad: 45.0  # N·m·s/rad, Viscous damping and friction coefficient B_m.
      displacement_m3_per_rad: 0.00019167  # m³/rad, Volumetric displacement D_m of the vane actuator.
      hydraulic_stiffness_n_per_m5: 4050000000000.0  # N/m⁵, Pressure gain 4·β_e/V_m of the chambers and hoses.
      leakage_m5_per_ns: 9.5e-11  # m⁵/(N·s), Total internal leakage coefficient C_tm = C_sl.
      valve_flow_gain: 3.765e-08  # m⁴/(s·V·√N), Valve flow gain k_to = C_d·w·√(1/ρ)·K_v·K_vi.
      supply_pressure_pa: 21000000.0  # Pa, Supply pressure P_s (return at 0 Pa).
      valve_time_constant_s: 0.005  # s, Servo-valve time constant τ_v of (5); 0 makes the valve ideal (7).
      coulomb_friction_nm: 0.0  # N·m, Unmodelled Coulomb friction f̃ = -F_c·tanh(θ̇/v_s); 0 in the paper.
      friction_velocity_rad_s: 0.01  # rad/s, Smoothing velocity v_s of the unmodelled friction.
      # Valve imperfections (0, 0, 0, 1.0: an ideal valve, the paper's; docs/commissioning.md).
      valve_offset_v: 0.0  # V, Valve zero offset: the command at which the spool is centred (its null); 0: none.
      valve_deadband_pos_v: 0.0  # V, Spool overlap on the positive side: commands in [offset, offset + this] give no flow, beyond it the spool opens by the excess; 0: none.
      valve_deadband_neg_v: 0.0  # V, Spool overlap on the negative side: commands in [offset − this, offset] give no flow; 0: none.
      valve_gain_neg_ratio: 1.0  # Flow gain of the negative side over that of the positive side (unequal metering edges); 1: equal.
      # End stops (±1e9 rad: none) and their contact.
      end_stop_min_rad: -1000000000.0  # rad, Lower end stop of the rotor; -1e9: none (no stop within reach).
      end_stop_max_rad: 1000000000.0  # rad, Upper end stop of the rotor; 1e9: none (no stop within reach).
      end_stop_stiffness_nm_per_rad: 10000000.0  # N·m/rad, Contact stiffness beyond an end stop (full P_s·D_m presses it in by about 0.4 mrad at the default).
      end_stop_damping_nms_per_rad: 20000.0  # N·m·s/rad, Contact damping beyond an end stop (pushes out only).
      initial_angle_rad: 0.0  # rad, Initial angle θ(0).
      initial_velocity_rad_s: 0.0  # rad/s, Initial velocity θ̇(0).
      initial_load_pressure_pa: 0.0  # Pa, Initial load pressure P_L(0).
    sensor:
      encoder_resolution_rad: 0.0  # rad, Encoder quantum (angle rounded to whole counts); 0 = ideal.
      angle_noise_std_rad: 0.0  # rad, Angle noise standard deviation.
      velocity_noise_std_rad_s: 0.0  # rad/s, Velocity noise standard deviation.
      pressure_noise_std_pa: 0.0  # Pa, Load-pressure transducer noise standard deviation.
      noise_seed: 0  # Seed of the sensor noise generator.
    # Node options (the README, "ROS 2 nodes").
    mode: lockstep  # lockstep: owns /clock, one sample per command; realtime: wall-clock timer.
    scenario: sine  # Scenario of scenarios.yaml: its disturbance T_ed(t) acts on the plant.
    scenarios_file: ''  # The scenarios.yaml to read; empty: the package one.
    duration_s: 0.0  # s, Run length, 0: the scenario duration.
    stop_at_end: true  # Stop stepping after duration_s (else run on).
    sample_period_s: 0.0002  # s, Sample period T_s (the controller's).
    substeps: 2  # RK4 substeps per sample.
    autostart: true  # Start once a valve_command publisher is matched; false: wait for ~/start.
    command_limit_v: 10.0  # V, The valve input saturates at +/- this.
    command_timeout_s: 0.05  # s, realtime: a command older than this is replaced by 0 V.
    resend_period_s: 0.5  # s, lockstep: re-send an unanswered sample after this long.
    max_catch_up_steps: 250  # realtime: most samples integrated per timer tick.
    diagnostics_period_s: 0.25  # s, Period of the /diagnostics status.
    # Standing in for a rig driver (the README, "Rig bring-up"); these defaults are the sim's own.
    joint_states: false  # true: one JointState joint_states (position, velocity), not angle/velocity.
    joint_name: axis  # Joint name in the JointState name[] (a rig's, e.g. vane).
    pressures: load  # load: load_pressure; chambers: pressure_a, pressure_b = (P_s ± P_L)/2; both.
    stamps: sample  # sample: start + k·T_s; wall: the system clock at publication.
    pressure_stamp_skew_s: 0.0  # s, Offset added to the pressure stamps.
    sensor_qos: reliable  # reliable or best_effort (a driver's SensorDataQoS).
    publish_period_s: 0.0  # s, Publish every this long (a multiple of sample_period_s); 0: every step.

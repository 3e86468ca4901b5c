# Controller parameters, tuned gains (README, "Tuned gains"): k_s1 = 8000,
# Gamma = diag{1e3, 1e3, 1e5}, and the robust-ARC(v) extension on: a lead that cancels the
# 5 ms valve lag (README, "A robust ARC(v)"); everything else as in the paper (Section 4).
# controller_node and the offline tools read this file. ROS 2 params-file format.
# control.controller is overridden by --controller on the command line.
/**:
  ros__parameters:
    control:
      controller: arcv  # Control law.
      sample_period_s: 0.0002  # s, Control sample period.
      command_limit_v: 10.0  # V, Valve command saturation |u| ≤ limit.
      k1: 30.0  # 1/s, Sliding-surface gain k_1 of (21), p = ė + k_1·e.
      ks1: 8000.0  # N·m·s/rad, Linear robust gain k_s1 of (25).
      ks2: 0.0  # N·m·s/rad, Extra linear robust gain ("k_s2", Section 4).
      robust_epsilon_w: 0.0  # N·m·rad/s, ε of the smooth robust term (29)-(30); 0 disables it.
      uncertainty_bound_nm: 2.0  # N·m, δ_d of (15): unmodelled-torque bound, in (29) and the (39) band.
      gamma_j: 1000.0  # Adaptation rate Γ_11 for the inertia.
      gamma_b: 1000.0  # Adaptation rate Γ_22 for the damping.
      gamma_t: 100000.0  # Adaptation rate Γ_33 for the disturbance.
      inertia_min_kgm2: 20.0  # kg·m², Lower bound of J in Ω_ψ (15).
      inertia_max_kgm2: 40.0  # kg·m², Upper bound of J in Ω_ψ (15).
      damping_min_nms_per_rad: 30.0  # N·m·s/rad, Lower bound of B_m in Ω_ψ (15).
      damping_max_nms_per_rad: 60.0  # N·m·s/rad, Upper bound of B_m in Ω_ψ (15).
      disturbance_min_nm: -1000.0  # N·m, Lower bound of T_ed in Ω_ψ (15).
      disturbance_max_nm: 1000.0  # N·m, Upper bound of T_ed in Ω_ψ (15).
      inertia_init_kgm2: 20.0  # kg·m², Initial estimate of J.
      damping_init_nms_per_rad: 30.0  # N·m·s/rad, Initial estimate of B_m.
      disturbance_init_nm: 0.0  # N·m, Initial estimate of T_ed.
      alpha_up: 1.1  # α_up of the varying boundary (39), > 1.
      alpha_down: 0.9  # α_down of the varying boundary (39), in (0, 1).
      accel_filter_hz: 300.0  # Hz, Cut-off of the acceleration estimator used by (39).
      kp: 100.0  # V/rad, PID proportional gain.
      ki: 10.0  # V/(rad·s), PID integral gain.
      kd: 1.0  # V·s/rad, PID derivative gain (on the measured velocity).
      displacement_m3_per_rad: 0.00019167  # m³/rad, Design-model D_m (known, Section 3.1).
      leakage_m5_per_ns: 9.5e-11  # m⁵/(N·s), Design-model C_sl (known, Section 3.1).
      valve_flow_gain: 3.765e-08  # m⁴/(s·V·√N), Design-model k_to of (11).
      supply_pressure_pa: 21000000.0  # Pa, Design-model supply pressure P_s.
      min_pressure_margin: 0.02  # Guard of (11): g(P_L, u) ≥ margin·P_s before the square root.
      valve_lag_compensation_s: 0.005  # s, Extension: design-model valve lag τ_v that a lead on u cancels; 0: off (the paper).
      valve_lead_filter_s: 0.0005  # s, Extension: time constant of the lead on u (its high-frequency gain is τ_v/this).
    # Node options (the README, "ROS 2 nodes"): the reference and how samples are assembled.
    scenario: sine  # Scenario of scenarios.yaml whose reference is tracked.
    scenarios_file: ''  # The scenarios.yaml to read; empty: the package one.
    duration_s: 0.0  # s, Length of the reference table, 0: the scenario duration.
    max_stamp_skew_s: 0.0  # s, 0: the three sensor messages share one stamp; > 0: newest within this skew.
    autostart: false  # Configure and activate at start-up (no lifecycle manager needed).
    diagnostics_period_s: 0.25  # s, Period of the /diagnostics status.
    # Valve characterisation (docs/nodes.md, "Valve characterisation"); these defaults: none.
    valve_deadband_pos_v: 0.0  # V, Added to a command above the threshold (after the table).
    valve_deadband_neg_v: 0.0  # V, Subtracted from a command below −threshold.
    valve_deadband_threshold_v: 0.0  # V, Within ± this the offset (0 V) goes out.
    valve_flow_table: ''  # JSON [[command, output], ...] in V, both increasing, 0 to 0; '': none.
    safety:
      sensor_timeout_s: 0.25  # s, No complete sensor sample for this long latches a fault.
      angle_min_rad: -6.5  # rad, Lowest plausible measured angle.
      angle_max_rad: 6.5  # rad, Highest plausible measured angle.
      velocity_limit_rad_s: 20.0  # rad/s, Largest plausible |velocity|.
      following_error_limit_rad: 0.1  # rad, Largest tolerated tracking error |e|.
      following_error_delay_s: 0.05  # s, |e| may exceed its limit this long before the fault.
      soft_angle_min_rad: -3.0  # rad, Below it, no command that drives further down.
      soft_angle_max_rad: 3.0  # rad, Above it, no command that drives further up.
      overspeed_rad_s: 0.0  # rad/s, |θ̇| above this latches overspeed (0 V); 0: off.
      pressure_limit_pos_pa: 0.0  # Pa, Positive commands ramp to 0 V at this P_L; 0: off.
      pressure_limit_neg_pa: 0.0  # Pa, Negative commands ramp to 0 V at −this P_L; 0: off.
      pressure_limit_band_pa: 1000000.0  # Pa, Width of the ramp below each pressure limit.
      pressure_fault_pa: 0.0  # Pa, |P_L| above this for the delay latches pressure_limit; 0: off.
      pressure_fault_delay_s: 0.05  # s, How long |P_L| may stay above pressure_fault_pa.
      reset_estimates_on_fault_reset: false  # A fault reset also returns the estimates to their initial values.

# The six scenarios of Section 4 of the paper and the identification excitations (excite,
# excite_valve, excite_null: docs/commissioning.md), read by both nodes and the offline tools.
# Every scenario lists every key, so this file alone says what runs (no YAML anchors:
# the ROS 2 params parser does not support them). Units: see the README parameter table.
/**:
  ros__parameters:
    scenarios:
      sine:  # x1d = 0.5 sin(t), T_ed = 0 (Figure 2)
        reference: sine
        duration_s: 10.0
        amplitude_rad: 0.5
        frequency_rad_s: 1.0
        init_rate_rad_s: 20.0
        move_start_s: 0.0
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 20.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 0.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      sine_dist:  # x1d = 0.5 sin(t), T_ed = 800 sin(31.4 t) N·m (Figures 3-4)
        reference: sine
        duration_s: 10.0
        amplitude_rad: 0.5
        frequency_rad_s: 1.0
        init_rate_rad_s: 20.0
        move_start_s: 0.0
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 20.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 800.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      fast_sine:  # x1d = 0.2 sin(4 pi t), T_ed = 0 (Figure 5)
        reference: sine
        duration_s: 5.0
        amplitude_rad: 0.2
        frequency_rad_s: 12.566370614359172
        init_rate_rad_s: 20.0
        move_start_s: 0.0
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 20.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 0.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      fast_sine_dist:  # x1d = 0.2 sin(4 pi t), T_ed = 800 sin(31.4 t) (Figures 6-7)
        reference: sine
        duration_s: 5.0
        amplitude_rad: 0.2
        frequency_rad_s: 12.566370614359172
        init_rate_rad_s: 20.0
        move_start_s: 0.0
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 20.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 800.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      p2p:  # 0.4 rad move, |v| <= 2 rad/s, |a| <= 20 rad/s^2, starting at 1 s (Figures 8-10)
        reference: p2p
        duration_s: 4.0
        amplitude_rad: 0.0
        frequency_rad_s: 1.0
        init_rate_rad_s: 20.0
        move_start_s: 1.0
        move_distance_rad: 0.4
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 20.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 0.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      p2p_dist:  # the same move with T_ed = 800 sin(31.4 t) (Figures 11-12)
        reference: p2p
        duration_s: 4.0
        amplitude_rad: 0.0
        frequency_rad_s: 1.0
        init_rate_rad_s: 20.0
        move_start_s: 1.0
        move_distance_rad: 0.4
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 20.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 800.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      excite:  # identification excitation: multisine 0.1-10 Hz, |y| <= 0.3 rad, |v| <= 2 rad/s
        reference: multisine
        duration_s: 10.0
        amplitude_rad: 0.3
        frequency_rad_s: 0.6283185307179586
        init_rate_rad_s: 20.0
        move_start_s: 1.0
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 60.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 0.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 0.0
      excite_valve:  # open-loop valve PRBS +/-0.3 V, 10 ms bits, window +/-0.3 rad, soft limits
        reference: valve_prbs
        duration_s: 10.0
        amplitude_rad: 0.3
        frequency_rad_s: 1.0
        init_rate_rad_s: 20.0
        move_start_s: 0.5
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 60.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 0.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 314.1592653589793
        valve_amplitude_v: 0.3
      excite_null:  # open-loop sweep across the valve null: triangle +/-1 V, 4 s, window +/-0.3 rad
        reference: valve_null
        duration_s: 20.0
        amplitude_rad: 0.3
        frequency_rad_s: 1.5707963267948966
        init_rate_rad_s: 20.0
        move_start_s: 0.5
        move_distance_rad: 0.0
        max_velocity_rad_s: 2.0
        max_acceleration_rad_s2: 60.0
        max_jerk_rad_s3: 400.0
        disturbance_amplitude_nm: 0.0
        disturbance_frequency_rad_s: 31.4
        disturbance_phase_rad: 0.0
        disturbance_bias_nm: 0.0
        max_frequency_rad_s: 62.83185307179586
        valve_amplitude_v: 1.0

# Tuned gains for a 1 ms sample period (a 1 kHz rig driver): read ON TOP of controller.yaml,
# which holds every other value (ros2 launch ... sample_period_s:=0.001 adds it; offline:
# simulate --sample-period 0.001, or --params config/controller_1ms.yaml).
# Measured with simulate (README, "Gains for other sample periods"): the 0.2 ms gains keep
# their margin at 1 ms (ks1 = 8000, no chatter up to ks1 = 14000), so only T_s differs here,
# and the lead that cancels the valve lag, whose filter cannot be faster than one sample.
/**:
  ros__parameters:
    control:
      sample_period_s: 0.001  # s, Control sample period.
      valve_lead_filter_s: 0.001  # s, The lead on u of (robust ARC(v)): no faster than T_s.

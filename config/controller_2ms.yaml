# Tuned gains for a 2 ms sample period (a 500 Hz rig driver): read ON TOP of controller.yaml,
# which holds every other value (ros2 launch ... sample_period_s:=0.002 adds it; offline:
# simulate --sample-period 0.002, or --params config/controller_2ms.yaml).
# Measured with simulate (README, "Gains for other sample periods"): at 2 ms the valve
# command chatters from ks1 ≈ 8000, so ks1 is lowered to keep a margin of about 2; the
# acceleration estimator of (39) must stay below the 250 Hz Nyquist frequency, and the lead
# that cancels the valve lag cannot filter faster than one sample. ks1 4000 (was 4500): with a
# rig's command delay (one sample + 0.5 ms DDS latency + jitter, simulate --delay-samples 1
# --latency 0.0005 --jitter 0.0002) 4500 left a 0.26 V limit cycle after a move; 4000
# settles (docs/per-sample-path.md).
/**:
  ros__parameters:
    control:
      sample_period_s: 0.002  # s, Control sample period.
      valve_lead_filter_s: 0.002  # s, The lead on u of (robust ARC(v)): no faster than T_s.
      ks1: 4000.0  # N·m·s/rad, Linear robust gain k_s1 of (25).
      accel_filter_hz: 100.0  # Hz, Cut-off of the acceleration estimator used by (39).

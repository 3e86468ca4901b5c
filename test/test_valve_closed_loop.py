"""The valve compensation and the pressure limit in closed loop (benchmarks/valve_study.py).

The axis core with its valve adapter, and the simulator with the valve's dead band, offset
and an end stop: what docs/nodes.md tabulates, on shorter runs.
"""

import pytest


@pytest.fixture(scope='module')
def study():
    from benchmarks import valve_study

    return valve_study


def test_the_dead_band_compensation_restores_the_ideal_tracking(study):
    valve = {'valve_deadband_pos_v': 0.5, 'valve_deadband_neg_v': 0.4, 'valve_offset_v': 0.1}
    # identify's report for that valve without a known offset: the edges 0.6 V and -0.3 V.
    compensation = {'valve_offset': 0.15, 'valve_deadband_pos_v': 0.45,
                    'valve_deadband_neg_v': 0.45, 'valve_deadband_threshold_v': 0.005}
    ideal = study.deadband_case('ideal', {}, {}, 3.0)
    bare = study.deadband_case('bare', valve, {}, 3.0)
    compensated = study.deadband_case('compensated', valve, compensation, 3.0)
    for case in (ideal, bare, compensated):
        assert case['faults'] == 'none', case
    e0 = ideal['max_abs_error_after_1s_rad']
    # Measured: 2.4× without, 1.00× with (docs/nodes.md); the bounds leave room.
    assert bare['max_abs_error_after_1s_rad'] > 1.8 * e0, (bare, ideal)
    assert compensated['max_abs_error_after_1s_rad'] < 1.1 * e0, (compensated, ideal)


def test_a_move_into_an_end_stop_holds_the_pressure_limit_and_recovers(study):
    free = study.end_stop_case(0.0)
    limited = study.end_stop_case(8e6)
    # Without the limit P_L rises far above 8 MPa against the stop (measured 11.9 MPa); with
    # it, |P_L| stays within 2 % of the limit (measured 0.8 % over, at the impact).
    assert free['max_abs_p_l_at_stop_pa'] > 10e6, free
    assert limited['max_abs_p_l_at_stop_pa'] <= 8e6 * 1.02, limited
    for case in (free, limited):
        assert case['faults'] == 'none', case
        assert abs(case['max_theta_rad'] - 0.3) < 2e-3, case        # held at the stop
        assert case['tracks_within_1mrad_after_s'] < 0.5, case      # and back on track
        assert case['max_abs_error_last_s_rad'] < 1e-4, case

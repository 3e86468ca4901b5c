"""One run-data container: a simulation and the bag it wrote read back are the same kind."""

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from test_recording import short_run  # noqa: E402

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.core.controllers import INTERNALS  # noqa: E402
from hydraulic_arc.core.rundata import MEASURED, RunData  # noqa: E402
from hydraulic_arc.tools import analysis  # noqa: E402


@pytest.fixture(scope='module')
def pair(tmp_path_factory):
    result, setup = short_run('sine_dist', 'arcv', duration_s=0.3)
    path = tmp_path_factory.mktemp('rundata') / 'run.mcap'
    recording.write_simulation_bag(path, result, setup)
    return result, analysis.load_run(path)


def test_simulation_and_bag_give_one_container(pair):
    sim, bag = pair
    assert type(sim) is RunData and type(bag) is RunData
    # The bag carries every sample's measurements and internals bit for bit.
    for name in INTERNALS + MEASURED:
        np.testing.assert_array_equal(bag.signal(name), sim.signal(name), err_msg=name)
    np.testing.assert_array_equal(bag.stamps_ns, sim.stamps_ns)
    assert bag.controller == sim.controller == 'arcv' and bag.scenario == sim.scenario


def test_error_uses_the_true_angle_where_known(pair):
    sim, bag = pair
    np.testing.assert_array_equal(sim.error, sim.state[:, 0] - sim.signal('yd'))
    # A bag has no true state: its error is the measured angle's, which the encoder
    # quantisation and noise make differ from the true one.
    assert bag.state is None
    np.testing.assert_array_equal(bag.error, bag.signal('angle_rad') - bag.signal('yd'))
    np.testing.assert_array_equal(sim.signal('true_angle_rad'), sim.state[:, 0])
    # The bag of a simulated plant brings its true disturbance back from the scenario.
    np.testing.assert_allclose(bag.signal('disturbance_nm'), sim.disturbance_nm, rtol=1e-12,
                               atol=1e-9)


def test_unknown_signal_names_what_there_is(pair):
    _, bag = pair
    with pytest.raises(KeyError, match='no signal .true_angle_rad.'):
        bag.signal('true_angle_rad')
    with pytest.raises(KeyError, match='angle_rad'):
        bag.signal('nonsense')

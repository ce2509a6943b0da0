"""The compiled control period (prs3_env/sim/period.py) against the plant as it was before: the
recorded reference runs (tests/data/plant_reference.npz), its copies, and its bad input."""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import numpy as np
import pytest
from reference_runs import PLANT_CASES, plant_case

from prs3_env.robot.params import RobotParams
from prs3_env.sim import Plant, PlantError
from prs3_env.sim import period as kernel

REFERENCE = Path(__file__).parent / "data" / "plant_reference.npz"

#: What the rewritten period may differ from the recorded one by: the same arithmetic in the same
#: order gives the same numbers; 1e-9 (m, m/s, rad, A, A^2 s) leaves room for a libm's last bit
#: amplified by stick-slip over the 420 periods, and is far below any physical effect.
TOLERANCE = 1e-9


@pytest.mark.parametrize("case", PLANT_CASES)
def test_the_compiled_period_reproduces_the_recorded_plant(case):
    """420 periods through every regime of the drives (stiction, the bus-voltage limit,
    the I^2 t fold-back against the end stops), with the DAC's change at 5 ms, at 4 ms (a
    4 ms step, then two of 3 ms) and at the period's start."""
    recorded = np.load(REFERENCE)
    run = plant_case(case)
    assert np.max(recorded[f"{case}/i2t"]) > 150.0  # the amplifiers did fold back
    for key, values in run.items():
        np.testing.assert_allclose(values, recorded[f"{case}/{key}"], rtol=0.0,
                                   atol=TOLERANCE, err_msg=f"{case}: {key}")


def test_a_copy_steps_on_exactly_and_alone(robot):
    """A deep copy or an unpickled plant has its own MuJoCo memory: it continues bit for bit,
    and stepping it leaves the original where it was."""
    plant = Plant(RobotParams.default_as_built())
    hold = plant.gravity_voltage()
    for _ in range(20):
        plant.step(hold + 1.0, hold, 0.005)
    copies = [copy.deepcopy(plant), pickle.loads(pickle.dumps(plant))]
    q_before = plant.q
    for other in copies:
        assert other.addresses[kernel.ADDR.data] != plant.addresses[kernel.ADDR.data]
        for _ in range(30):
            other.step(hold - 1.0, hold, 0.005)
        np.testing.assert_array_equal(plant.q, q_before)
    for _ in range(30):
        plant.step(hold - 1.0, hold, 0.005)
    for other in copies:
        np.testing.assert_array_equal(other.q, plant.q)
        np.testing.assert_array_equal(other.mean_current, plant.mean_current)
        assert other.drive.i2t == plant.drive.i2t


def test_the_period_is_split_where_the_dac_changes(robot):
    plant = Plant(robot)
    assert plant.schedule(0.0) == (0.0, 0, 0.01, 2)
    assert plant.schedule(0.005) == (0.005, 1, 0.005, 1)
    first, n_first, second, n_second = plant.schedule(0.004)
    assert (n_first, n_second) == (1, 2)
    assert first == pytest.approx(0.004) and second == pytest.approx(0.006)
    with pytest.raises(ValueError, match="delay"):
        plant.schedule(0.01)
    with pytest.raises(ValueError, match="delay"):
        plant.step(np.zeros(3), None, -0.001)


def test_bad_volts_are_refused_by_channel(robot):
    plant = Plant(robot)
    with pytest.raises(ValueError, match=r"voltage\[1\] is nan"):
        plant.step([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r"previous\[2\] is inf"):
        plant.step(np.zeros(3), [0.0, 0.0, np.inf], 0.005)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        plant.step(np.zeros(4))


def test_a_diverged_period_raises_with_the_time(robot):
    """A state MuJoCo cannot integrate (an absurd slider speed) is reported as a divergence
    at the period's simulated time, from MuJoCo's own warnings."""
    plant = Plant(robot)
    plant.data.qvel[0] = 1e12
    with pytest.raises(PlantError, match=r"diverged at t=0\.0050 s: MuJoCo warning"):
        plant.step(np.zeros(3), np.zeros(3), 0.005)

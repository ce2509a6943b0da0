"""The compiled step's rows are declared once (``prs3_env.robot.rows.Row``): offsets, sizes and
``info`` come from the declarations, and a new field is one declaration plus its use."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs import batch, kernel
from prs3_env.observation import (
    COMPUTED_ROW,
    OBS_CONSTANTS_ROW,
    OBS_STATE_ROW,
    REF_RAW_ROW,
    VELOCITY_ROW,
)
from prs3_env.robot.rows import Place, Row
from prs3_env.sim.drive import DRIVE_ROW, DRIVE_STATE_ROW, DriveConstants
from prs3_env.sim.period import ADDRESS_ROW, PLANT_ROW, TRUE_ROW

ROWS = (kernel.CONSTS_ROW, kernel.INTS_ROW, kernel.FLOATS_ROW, kernel.OUT_ROW,
        kernel.REWARD_ROW, kernel.TERMS_ROW, TRUE_ROW, REF_RAW_ROW, DRIVE_ROW, DRIVE_STATE_ROW,
        ADDRESS_ROW, PLANT_ROW, VELOCITY_ROW, OBS_STATE_ROW, COMPUTED_ROW, OBS_CONSTANTS_ROW)


def test_a_row_lays_its_places_end_to_end_and_names_them():
    row = Row("a test row", Place("a"), Place("b", 3, "m"), Place("c", 2, info=("c0", "c1")))
    assert row.size == 6 and tuple(row.at) == (0, 1, 4)
    assert row.at.b == 1 and row.slice("b") == slice(1, 4) and row.offset("c") == 4
    values = np.arange(12.0).reshape(2, 6)
    np.testing.assert_array_equal(row.get(values, "b"), values[:, 1:4])
    np.testing.assert_array_equal(row.get(values, "a"), values[:, 0])
    assert [p.name for p in row.info_places()] == ["c"]
    assert "| `b` | 1 | 3 | m |" in row.describe()
    # a field added in the middle moves the later ones: nothing is kept by hand
    grown = Row("a test row", Place("a"), Place("new", 3), Place("b", 3, "m"),
                Place("c", 2, info=("c0", "c1")))
    assert grown.size == 9 and grown.at.b == 4 and grown.at.c == 7


def test_bad_declarations_are_refused_with_the_place():
    with pytest.raises(ValueError, match="declared twice"):
        Row("r", Place("a"), Place("a"))
    with pytest.raises(ValueError, match="identifier"):
        Place("2x")
    with pytest.raises(ValueError, match="size"):
        Place("a", 0)
    with pytest.raises(ValueError, match="one key per value"):
        Place("a", 3, info=("x", "y"))
    with pytest.raises(KeyError, match="places: a"):
        Row("r", Place("a")).slice("b")


def test_the_batch_arrays_are_the_rows_and_every_constant_is_set():
    env = gym.make("PRS3-Track-v0")
    env.reset(seed=0)
    b = env.unwrapped.batch
    assert b.consts.shape == (kernel.CONSTS_ROW.size,)
    assert b.ints.shape[1] == kernel.INTS_ROW.size and b.floats.shape[1] == kernel.FLOATS_ROW.size
    assert b.out.shape[1] == kernel.OUT_ROW.size and b.true.shape[1] == TRUE_ROW.size
    assert b.ref_raw.shape[2] == REF_RAW_ROW.size
    # the constants hold the robot's values at their names
    p = env.unwrapped.params
    assert b.consts[kernel.CONST.dac_lsb] == p.dac_lsb
    assert b.consts[kernel.CONST.encoder_resolution] == p.encoder_resolution
    np.testing.assert_array_equal(b.consts[kernel.CONSTS_ROW.slice("reward")],
                                  env.unwrapped.reward_options.constants)


def test_info_reports_every_place_with_a_key_and_the_slider_acceleration():
    """``qdd`` came into ``info`` by one declaration (``info="qdd"`` on the true state's
    accelerations): it is the true slider acceleration. With the DAC written at the period's
    start (no computation delay), a step of volts from the gravity hold accelerates the sliders
    through the whole period: the change of the true velocity over it, per second."""
    keys = {key for key, *_ in batch.INFO_ENTRIES}
    declared = set()
    for row in (TRUE_ROW, kernel.OUT_ROW, REF_RAW_ROW):
        for place in row.info_places():
            declared.update(place.info if isinstance(place.info, tuple) else (place.info,))
    assert keys == declared and "qdd" in keys
    env = gym.make("PRS3-Track-v0", compute_delay=0.0)
    _, info = env.reset(seed=3)  # a reset reports no reward, so no reward's terms
    assert set(info) == (keys | {"time", "failure", "metrics", "perturbation"}) - set(
        batch.REWARD_TERMS)
    hold = env.unwrapped.plant.gravity_voltage()
    qd_before = env.unwrapped.plant.qd.copy()
    _, _, _, _, info = env.step((hold + np.array([1.0, -1.0, 0.5])).astype(np.float32))
    qd_after = env.unwrapped.plant.qd
    assert set(info) == keys | {"time", "failure", "metrics"}
    mean_accel = (qd_after - qd_before) / env.unwrapped.dt
    assert info["qdd"].shape == (3,) and np.all(np.isfinite(info["qdd"]))
    # 1 V beyond the hold accelerates a slider by metres per second squared, and the end of
    # the period's acceleration is its mean over the period (measured: within 0.5 %; with the
    # default 5 ms delay it is twice the mean, 1.94-2.05: the volts act for half the period)
    assert np.all(np.abs(mean_accel) > 0.5)
    np.testing.assert_allclose(info["qdd"], mean_accel, rtol=0.02)
    vec = gym.make_vec("PRS3-Track-v0", 2, vectorization_mode="vector_entry_point")
    vec.reset(seed=3)
    _, _, _, _, vinfo = vec.step(np.tile(hold, (2, 1)).astype(np.float32))
    assert vinfo["qdd"].shape == (2, 3) and vinfo["_qdd"].all()


def test_the_drives_constants_are_packed_by_name():
    """Each place of the drives' packed constants holds the field of DriveConstants of its
    name (the friction model's flag aside)."""
    from prs3_env.robot.params import RobotParams

    constants = DriveConstants.from_params(RobotParams.default())
    for friction, flag in (("stribeck", 1.0), ("coulomb", 0.0)):
        packed = constants.packed(friction)
        for place in DRIVE_ROW.places:
            want = flag if place.name == "stribeck_on" else getattr(constants, place.name)
            np.testing.assert_array_equal(DRIVE_ROW.get(packed, place.name), want)


def test_the_rows_are_listed_for_the_kernel_cache():
    """A declaration's change must recompile the kernels that froze its offsets."""
    from prs3_env.robot.compiled import KERNEL_MODULES

    assert "robot/rows.py" in KERNEL_MODULES
    for module in ("envs/kernel.py", "sim/period.py", "sim/drive.py", "observation.py"):
        assert module in KERNEL_MODULES
    for row in ROWS:
        assert row.size == sum(p.size for p in row.places)

"""Snapshot rows: one copy of ``RobotState.buffer`` per step keeps a whole state (for fast recorders)."""
import numpy as np
import pytest

from hyq_cosim.multibody.gaits import StandGait
from hyq_cosim.multibody.model import SNAPSHOT_SIZE, HyQModel, RobotState, snapshot_fields


def test_snapshot_rows_hold_every_state_field():
    model = HyQModel()
    gait = StandGait(model.robot)
    rows, states = np.zeros((50, SNAPSHOT_SIZE)), []
    s = model.state()
    for i in range(50):
        model.step(gait.torques(model.time, s.joint_angles, s.joint_velocities))
        s = model.state()
        rows[i] = s.buffer
        states.append(s.copy())
    fields = snapshot_fields(rows)
    names = [n for n in vars(RobotState()) if n != "buffer"] + list(RobotState._SCALARS)
    assert set(names) <= set(fields)
    for i in (0, 17, 49):
        for name in names:
            assert np.array_equal(fields[name][i], np.asarray(getattr(states[i], name)), equal_nan=True), name
    assert fields["time"][-1] == pytest.approx(model.time)
    assert np.array_equal(fields["joint_torques"][-1], model.state().joint_torques)


def test_snapshot_rows_must_have_the_layout_width():
    with pytest.raises(ValueError, match=f"{SNAPSHOT_SIZE} columns"):
        snapshot_fields(np.zeros((3, 98)))

import numpy as np
import pytest

from hyq_cosim.robot.description import load_hyq


@pytest.fixture(scope="session")
def hyq():
    return load_hyq()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

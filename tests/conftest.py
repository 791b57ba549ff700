"""Shared fixtures for the whole suite."""

import numpy as np
import pytest

from control.kinematics import ArrayGeometry, load_array_config


@pytest.fixture(scope="session")
def array_config():
    return load_array_config()


@pytest.fixture(scope="session")
def geometry(array_config):
    return ArrayGeometry.from_config(array_config)


@pytest.fixture(scope="session")
def small_geometry(array_config):
    """A 4 x 6 array with a 50 mm pitch: nothing may assume the paper's 8 x 8."""
    return ArrayGeometry.from_config(array_config.replace(n_cols=4, n_rows=6, pitch=0.05))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

"""Shared fixtures: the validated default params."""

import pytest

from foundation.params import load_gait, load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture(scope="session")
def gait_params():
    return load_gait()

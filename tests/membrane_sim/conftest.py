"""Shared fixtures for the membrane simulator tests (all CPU, fast)."""

from __future__ import annotations

import pytest

from control.kinematics import ArrayGeometry


@pytest.fixture(scope="session")
def geometry() -> ArrayGeometry:
    return ArrayGeometry.default()

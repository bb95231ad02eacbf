"""Fixtures shared by test files: the R1 robot spec and its kinematics (a test file may define its own)."""

from __future__ import annotations

import pytest

from momagen.planning.kinematics import Kinematics
from momagen.world.robot import RobotSpec, load_robot


@pytest.fixture(scope="session")
def spec() -> RobotSpec:
    return load_robot("r1")


@pytest.fixture(scope="session")
def kin(spec: RobotSpec) -> Kinematics:
    return Kinematics(spec)

"""Shared fixtures: robots are loaded once per test session (loading costs ~0.2-0.5 s)."""

from __future__ import annotations

import pytest

import armadapt as aa


@pytest.fixture(scope="session")
def panda():
    return aa.Robot.load("panda")


@pytest.fixture(scope="session")
def panda_mesh(panda):
    return panda.with_collision("mesh")


@pytest.fixture(scope="session")
def robots():
    """Every shipped robot, capsule model."""
    return {name: aa.Robot.load(name) for name in ("panda", "ur5", "xarm7")}

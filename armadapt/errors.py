"""Errors that users can cause.

Every problem a user can cause (a bad file, a wrong joint name, a NaN, an impossible
option) raises a subclass of :class:`ArmadaptError` whose message says what is wrong
and where (file, line, joint). The command line prints that message and exits with
status 2.
"""

from __future__ import annotations


class ArmadaptError(Exception):
    """Base class of every error a user of armadapt can cause."""


class DemoError(ArmadaptError):
    """A demonstration file is missing, malformed or inconsistent."""


class PrompFileError(ArmadaptError):
    """A ProMP file is missing, malformed or inconsistent."""


class RobotError(ArmadaptError):
    """A robot description (TOML, URDF, SRDF, joint names) is missing or broken."""


class SceneError(ArmadaptError):
    """A scene file is missing or broken."""


class RunFileError(ArmadaptError):
    """A run file is missing or broken."""


class InputError(ArmadaptError):
    """A value passed to the library has the wrong shape, type or range."""

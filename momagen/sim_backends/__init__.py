"""Simulator backends behind one interface, :class:`SimBackend`, chosen by name.

>>> from momagen.world.robot import load_robot
>>> from momagen.sim_backends import make_backend
>>> sim = make_backend("pybullet", load_robot("r1"))
"""

from __future__ import annotations

from momagen.errors import UnknownNameError
from momagen.sim_backends.base import (
    GRASP_MODES,
    ActionError,
    Attachment,
    BackendConfig,
    CameraImage,
    Contact,
    MassProperties,
    RayHits,
    SimBackend,
    SimState,
    mass_properties,
    shapes_volume,
)
from momagen.sim_backends.pybullet_backend import PyBulletBackend
from momagen.sim_backends.sapien_backend import SapienBackend
from momagen.world.robot import RobotSpec

_BACKENDS: dict[str, type[SimBackend]] = {}


def register_backend(name: str, cls: type[SimBackend]) -> None:
    """Make ``cls`` available to :func:`make_backend` as ``name``."""
    if not (isinstance(cls, type) and issubclass(cls, SimBackend)):
        raise TypeError(f"backend '{name}' must be a SimBackend subclass, got {cls!r}")
    if _BACKENDS.get(name, cls) is not cls:
        raise ValueError(f"backend name '{name}' is already registered to {_BACKENDS[name].__name__}")
    _BACKENDS[name] = cls


def available_backends() -> list[str]:
    return sorted(_BACKENDS)


def backend_class(name: str) -> type[SimBackend]:
    """The class registered as ``name`` (its ``renderer`` and ``exact_restore`` without building one)."""
    if name not in _BACKENDS:
        raise UnknownNameError("backend", name, _BACKENDS)
    return _BACKENDS[name]


def make_backend(name: str, robot: RobotSpec, config: BackendConfig | None = None) -> SimBackend:
    """A new backend ``name`` for ``robot``; call ``load_scene`` on it next."""
    if name not in _BACKENDS:
        raise UnknownNameError("backend", name, _BACKENDS)
    return _BACKENDS[name](robot, config or BackendConfig())


register_backend(PyBulletBackend.name, PyBulletBackend)
# Registered without SAPIEN installed: making one then says which extra to install.
register_backend(SapienBackend.name, SapienBackend)

__all__ = [
    "GRASP_MODES",
    "ActionError",
    "Attachment",
    "BackendConfig",
    "CameraImage",
    "Contact",
    "MassProperties",
    "PyBulletBackend",
    "RayHits",
    "SapienBackend",
    "SimBackend",
    "SimState",
    "available_backends",
    "make_backend",
    "mass_properties",
    "register_backend",
    "shapes_volume",
]

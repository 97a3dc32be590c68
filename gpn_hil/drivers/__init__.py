"""Arm-driver backends behind one `gpn_hil.interface.arm.ArmDriver` contract, picked by name.

`BACKENDS` is the one list of them; the driver daemon (`--backend`), `gpn-hil up --backend` and
the local stack all read it. Every backend is built the same way, from a typed config dataclass
read from JSON (`gpn_hil.drivers.configs`):

    driver = create_driver("baxter", model, session, "deploy/baxter.json")

To add a backend: one module with an `ArmDriver` subclass whose constructor is
`(model, session, config)` and a frozen config dataclass, and one line in `BACKENDS` below. A
backend's module is imported only when it is picked, so a real-arm host never imports pybullet.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from gpn_hil.interface.arm import ArmDriver
    from gpn_hil.robot.baxter import BaxterModel


class DriverClass(Protocol):
    """A backend's `ArmDriver` subclass, as the registry calls it: `(model, session, config)`.

    (The `ArmDriver` ABC's own constructor takes only the model; every registered backend adds
    the session and its config dataclass.)
    """

    def __call__(self, model: BaxterModel, session: Any, config: Any) -> ArmDriver: ...


@dataclass(frozen=True)
class Backend:
    """A registry line.

    Attributes:
        module: the module that defines the backend.
        driver: its `ArmDriver` subclass's name. config: its config dataclass's name.
        summary: what it drives, for `--help`.
        wire_robot: the robot it talks to has a wire protocol that `robot_emulator.wire_robots`
            can impersonate (so `gpn-hil up` can run it without the robot); False for the
            in-process emulator.
    """

    module: str
    driver: str
    config: str
    summary: str
    wire_robot: bool

    def load(self) -> tuple[DriverClass, type]:
        """(driver class, config class), importing the backend's module."""
        module = importlib.import_module(self.module)
        return getattr(module, self.driver), getattr(module, self.config)


BACKENDS: dict[str, Backend] = {
    "emulator": Backend(
        "robot_emulator.driver",
        "EmulatorDriver",
        "EmulatorDriverConfig",
        "the pybullet Baxter emulator, in-process",
        wire_robot=False,
    ),
    "baxter": Backend(
        "gpn_hil.drivers.baxter",
        "BaxterDriver",
        "BaxterConfig",
        "a Baxter through zenoh-bridge-ros1",
        wire_robot=True,
    ),
    "ros2_control": Backend(
        "gpn_hil.drivers.ros2_control",
        "Ros2ControlDriver",
        "Ros2ControlConfig",
        "a ros2_control arm through zenoh-bridge-ros2dds",
        wire_robot=True,
    ),
}


def create_driver(
    name: str,
    model: BaxterModel,
    session: Any,
    config_path: str | Path | None = None,
    **overrides: Any,
) -> ArmDriver:
    """The backend `name`'s driver (not yet connected), configured from `config_path` (its
    defaults if None) with `overrides` applied on top.

    Raises:
        ConfigError: an unknown backend, or a config file or override it cannot use.
    """
    from gpn_hil.drivers.configs import ConfigError, load_config

    if name not in BACKENDS:
        raise ConfigError(f"unknown backend {name!r}; known: {', '.join(BACKENDS)}")
    driver_type, config_type = BACKENDS[name].load()
    config = load_config(config_type, config_path)
    try:
        config = dataclasses.replace(config, **overrides)
    except TypeError as exc:
        raise ConfigError(f"the {name} backend has no setting {sorted(overrides)}") from exc
    return driver_type(model, session, config)


__all__ = ["BACKENDS", "Backend", "DriverClass", "create_driver"]

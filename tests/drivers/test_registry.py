"""The driver-backend registry: every place that lists or builds a backend reads it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from gpn_hil.drivers import BACKENDS, create_driver
from gpn_hil.drivers.configs import ConfigError
from gpn_hil.interface.arm import ArmDriver
from robot_emulator.driver import EmulatorDriver, EmulatorDriverConfig
from robot_emulator.wire_robots import WIRE_ROBOTS


def test_every_backend_loads_a_driver_and_its_config() -> None:
    for name, backend in BACKENDS.items():
        driver, config = backend.load()
        assert issubclass(driver, ArmDriver), name
        assert driver.backend == name
        config()  # the defaults are a valid config


def test_the_wire_robots_are_the_real_arm_backends() -> None:
    assert set(WIRE_ROBOTS) == {name for name, b in BACKENDS.items() if b.wire_robot}


def test_create_driver_applies_overrides(model, tmp_path) -> None:
    driver = create_driver("emulator", model, None, realtime=False)
    assert isinstance(driver, EmulatorDriver)
    assert driver.config == EmulatorDriverConfig(realtime=False)
    config = tmp_path / "emulator.json"
    config.write_text('{"ground_truth": false}')
    driver = create_driver("emulator", model, None, config)
    assert driver.config == EmulatorDriverConfig(realtime=True, ground_truth=False)


@pytest.mark.parametrize(
    ("name", "text", "overrides", "message"),
    [
        ("robot9000", None, {}, "unknown backend 'robot9000'; known: emulator, baxter"),
        ("emulator", '{"realtime": "yes"}', {}, "realtime must be true or false"),
        ("emulator", '{"speed": 2}', {}, "unknown setting(s) ['speed']"),
        ("baxter", None, {"realtime": False}, "the baxter backend has no setting ['realtime']"),
    ],
)
def test_bad_backends_and_configs_are_refused(model, tmp_path, name, text, overrides, message):
    path = None
    if text is not None:
        path = tmp_path / "config.json"
        path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        create_driver(name, model, None, path, **overrides)
    assert message in str(caught.value)


def test_the_daemon_help_lists_every_backend() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "gpn_hil.drivers.daemon", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    for name, backend in BACKENDS.items():
        assert name in result.stdout and backend.summary.split()[1] in result.stdout


def test_a_real_arm_host_does_not_import_pybullet() -> None:
    code = (
        "import sys; from gpn_hil.drivers import BACKENDS; BACKENDS['baxter'].load(); "
        "BACKENDS['ros2_control'].load(); import gpn_hil.drivers.daemon; "
        "print('pybullet' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.stdout.strip() == "False", result.stderr

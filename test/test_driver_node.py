"""Driver node without hardware: lifecycle failures, parameter and command validation."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from tendon_arm_ros.hardware import driver as core
from tendon_arm_ros.hardware.controller import ControllerConfig
from tendon_arm_ros.hardware.defaults import DRIVER_DEFAULTS
from tendon_arm_ros.hardware.sensor_calibration import Calibration
from tendon_arm_ros.nodes.driver_node import DriverNode

pytestmark = [pytest.mark.ros, pytest.mark.stack, pytest.mark.multithreaded]
TMAX = np.full(9, 300.0)


def _node(ros, **params) -> DriverNode:
    return ros.add(DriverNode(context=ros.context, namespace="tendon_arm",
                              parameter_overrides=[Parameter(k, value=v)
                                                   for k, v in params.items()]))


@pytest.mark.parametrize("port", ["", "/nonexistent/ttyACM7", "loop://"])
def test_configure_fails_cleanly(ros, port) -> None:
    node = _node(ros, port=port)
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert node.core is None  # nothing left open; the node keeps running


def _core(port: str) -> core.DriverCore:
    d = DRIVER_DEFAULTS
    cal = Calibration.from_values(d["metres_per_count"], d["newtons_per_count"],
                                  d["load_cell_offset"])
    ctl = ControllerConfig.from_values(kp=d["kp"], kd=d["kd"],
                                       metres_per_count=d["metres_per_count"],
                                       tension_min=2.0, tension_max=300.0,
                                       abort_tension=330.0)
    return core.DriverCore(core.DriverConfig(port=port, calibration=cal, controller=ctl,
                                             handshake_timeout=0.2))


def test_link_errors_say_what_is_wrong() -> None:
    with pytest.raises(core.LinkError, match="cannot open port '/nonexistent'"):
        _core("/nonexistent").open()
    # loop:// echoes our HELLO: bytes arrive but never a valid INFO -> "corrupt reply"
    with pytest.raises(core.LinkError, match="corrupt reply"):
        _core("loop://").open()


def test_every_number_parameter_has_a_range() -> None:
    from tendon_arm_ros.nodes.driver_node import PARAMETERS

    for name, row in PARAMETERS.items():
        d = row.descriptor()
        if isinstance(row.default, (str, bool)):
            continue  # a path / URL / switch: no range to give
        assert d.integer_range or d.floating_point_range, f"{name} has no range"
        assert row.violation(row.default) == "", name


@pytest.mark.parametrize("changes, reason", [
    ({"command_timeout": -1.0}, "out of range"),
    ({"realtime_priority": 5000}, "out of range"),  # SCHED_FIFO is 1..99
    ({"kp": [1e-4] * 8}, "1 or 9 finite values"),
    ({"kp": [-1.0] * 9}, "kp: -1.0 is outside"),
    ({"newtons_per_count": [0.0] * 9}, "outside"),
    ({"tension_max": -5.0}, "out of range"),
    # constraints between parameters, checked when set (the next configure would fail)
    ({"abort_tension": 100.0}, "abort_tension 100 N must be above tension_max 300 N "
                               "(0 = the arm file's limit)"),
    ({"tension_max": 1000.0}, "abort_tension 330 N must be above tension_max 1000 N"),
    ({"tension_min": 400.0}, "tension_min 400 N must be below tension_max 300 N"),
    ({"reconnect_backoff_min": 2.0}, "must not exceed reconnect_backoff_max 1 s"),
    ({"autostart": True}, "read-only"),  # acts at start-up only
])
def test_parameters_rejected_with_reason(ros, changes, reason) -> None:
    node = _node(ros)
    result = node.set_parameters_atomically([Parameter(k, value=v) for k, v in changes.items()])
    assert not result.successful and reason in result.reason, (changes, result.reason)
    for name in changes:  # the old value holds
        assert node.get_parameter(name).value == DRIVER_DEFAULTS[name]


def test_parameters_that_fit_together_are_accepted(ros) -> None:
    node = _node(ros)
    # raising the limit and the abort threshold together is one consistent change
    result = node.set_parameters_atomically([Parameter("tension_max", value=1000.0),
                                             Parameter("abort_tension", value=1100.0)])
    assert result.successful, result.reason
    assert node.set_parameters([Parameter("command_timeout", value=2.5)])[0].successful
    assert node.set_parameters([Parameter("port", value="/dev/ttyACM0")])[0].successful


def test_service_calls_before_configure_are_refused(ros) -> None:
    from std_srvs.srv import SetBool

    node = _node(ros)
    response = node._on_enable(SetBool.Request(data=True), SetBool.Response())
    assert not response.success and "not active" in response.message


@pytest.mark.parametrize("names, efforts, reason", [
    (core.JOINT_NAMES, [1.0] * 8, "9 names but 8 efforts"),
    ([*core.JOINT_NAMES[:8], "tendon_1_1"], [1.0] * 9, "duplicate"),
    (core.JOINT_NAMES, [np.nan] + [1.0] * 8, "finite"),
    (core.JOINT_NAMES, [301.0] + [1.0] * 8, "tendon_1_1 = 301 N is outside"),
])
def test_command_validation(names, efforts, reason) -> None:
    with pytest.raises(core.CommandError, match=reason):
        core.constant_setpoint(list(names), efforts, TMAX, 0.0)


def test_command_reordered_by_name_and_trajectory_validated() -> None:
    names = list(reversed(core.JOINT_NAMES))
    sp = core.constant_setpoint(names, list(range(9)), TMAX, 0.0)
    np.testing.assert_allclose(sp.tensions, np.arange(9)[::-1])
    assert sp.expires(1.0) == pytest.approx(1.0)
    traj = core.trajectory_command(names, [0.0, 2.0], [list(range(9)), [20.0] * 9], TMAX,
                                   start=10.0, now=10.0)
    np.testing.assert_allclose(traj.efforts[0], np.arange(9)[::-1])
    with pytest.raises(core.CommandError, match="point 1 has 8 efforts"):
        core.trajectory_command(list(core.JOINT_NAMES), [0.0, 1.0], [[1.0] * 9, [1.0] * 8],
                                TMAX, 0.0, 0.0)
    with pytest.raises(core.CommandError, match="strictly increasing"):
        core.trajectory_command(list(core.JOINT_NAMES), [1.0, 1.0], [[1.0] * 9] * 2,
                                TMAX, 0.0, 0.0)

#!/usr/bin/env python3
"""Mutation run: break one rule minimally, run the tests that should notice.

    .venv/bin/python scripts/mutate.py                 # the named mutations (docs/testing.md)
    .venv/bin/python scripts/mutate.py --sweep         # plus operator mutations (AST sweep)
    .venv/bin/python scripts/mutate.py --list          # what would run
    .venv/bin/python scripts/mutate.py --only abort    # mutations whose name contains 'abort'

Heavy (it runs test files once per mutant): on a shared machine, start it where it does
not compete with other heavy runs (e.g. under ``flock`` on a lock file of your choice).
Each mutant runs in a temporary copy of the repository (its own ``PYTHONPATH``, so the
installed package is not what is tested), so ``--jobs`` mutants run side by side
safely.  A mutant is *caught* when its tests fail, *survived* when they
pass, *stale* when its snippet is no longer in the source (the list needs updating: a
stale row is reported as an error, never as caught).  Exit status 1 if any named
mutation survived or is stale.
"""

from __future__ import annotations

import argparse
import ast
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = "tendon_arm_ros"
IGNORE = shutil.ignore_patterns(".venv", ".git", "out", "build", "install", "log",
                                "__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache",
                                ".hypothesis")


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str  # relative to the repository
    old: str  # exact source text, must occur ``occurrence``-th (0-based) in the file
    new: str
    tests: tuple[str, ...]  # pytest arguments (files or node ids)
    occurrence: int = 0

    def apply(self, text: str) -> str | None:
        start = -1
        for _ in range(self.occurrence + 1):
            start = text.find(self.old, start + 1)
            if start < 0:
                return None
        return text[:start] + self.new + text[start + len(self.old):]


M = "tendon_arm_ros/model/"
H = "tendon_arm_ros/hardware/"
KIN_TESTS = ("test/test_model_kinematics.py",)
D = "tendon_arm_ros/diagnosis/doctor/rules.py"
RULES = "test/test_driver_rules.py::"  # the driver's core in lockstep with the device
DRV = H + "driver.py"
N = "tendon_arm_ros/nodes/"
DOCTOR_TESTS = ("test/test_doctor_gates.py",)

# The issue 15 table first (re-checked on every run), then what the new tests pin down
# (the tension clip of issue 15 is the controller's row below, after its rewrite).
# the controller's tests run the compiled step (the default where it is built), and one
# of them compares it with the Python step
KERNEL_STEP = "test/test_controller.py"
KERNEL_FRAME = "test/test_protocol.py::test_the_compiled_command_frame_is_the_python_one"
KERNEL_STATE = "test/test_protocol.py::test_the_compiled_state_decoder_is_the_python_one"
NAMED: tuple[Mutation, ...] = (
    Mutation("coupling rotation sign flipped, single path", M + "kinematics.py",
             "dx, dy = c * bx + sn * by, c * by - sn * bx",
             "dx, dy = c * bx - sn * by, c * by + sn * bx", KIN_TESTS),
    Mutation("consistent coupling ratio inverted, batched kernel", M + "kinematics.py",
             "ratio = s[i] / s[i + 1]", "ratio = s[i + 1] / s[i]", KIN_TESTS),
    Mutation("consistent coupling ratio inverted, single path", M + "kinematics.py",
             "ratio = s[i] / s[i + 1]", "ratio = s[i + 1] / s[i]", KIN_TESTS, occurrence=1),
    Mutation("coupling rotation sign flipped, batched kernel", M + "kinematics.py",
             "dx = c * bx[i + 1] + sn * by[i + 1]", "dx = c * bx[i + 1] - sn * by[i + 1]",
             KIN_TESTS),
    Mutation("CRC check removed", H + "protocol.py",
             "if crc != crc16(body[: expected - CRC.size]):", "if False:",
             ("test/test_protocol.py",)),
    Mutation("abort comparison inverted", H + "driver.py",
             "over = tension > cfg.controller.abort_tension",
             "over = tension < cfg.controller.abort_tension",
             (RULES + "test_an_over_tension_abort_latches_until_reset_and_enable",
              "test/test_driver.py::test_over_tension_abort_latches_until_reset")),
    Mutation("gravity sign flipped in the rod", "tendon_arm_ros/physics/rod.py",
             "distal_mass[..., None] * g[None, None, :]",
             "-distal_mass[..., None] * g[None, None, :]", ("test/test_physics.py",)),
    Mutation("rod weight doubled", "tendon_arm_ros/physics/rod.py",
             "m = mass_after[i] + rho[i] * (L[i] - sl)",
             "m = mass_after[i] + 2.0 * rho[i] * (L[i] - sl)", ("test/test_physics.py",)),
    Mutation("doctor: noise-floor gate removed", D, "if ref_heldout <= rules.noise_factor * floor:",
             "if False:", DOCTOR_TESTS),
    Mutation("doctor: minimum-gain gate removed", D, "if gain < rules.min_gain:", "if False:",
             DOCTOR_TESTS),
    Mutation("doctor: share-explained gate removed", D, "if explained < rules.min_explained:",
             "if False:", DOCTOR_TESTS),
    Mutation("doctor: information-criterion sign flipped", D,
             "if delta_ic > -rules.ic_threshold:", "if -delta_ic > -rules.ic_threshold:",
             DOCTOR_TESTS),
    Mutation("doctor: plausibility gate removed", D, "    if not plausible:\n",
             "    if False:\n", DOCTOR_TESTS),
    Mutation("friction coefficient doubled in the rod", "tendon_arm_ros/physics/rod.py",
             "mu_sign = -setup.friction * direction", "mu_sign = -2.0 * setup.friction * direction",
             ("test/test_friction.py", "test/test_physics_sequence.py")),
    Mutation("friction direction reversed in the rod", "tendon_arm_ros/physics/rod.py",
             "mu_sign = -setup.friction * direction", "mu_sign = setup.friction * direction",
             ("test/test_friction.py",)),
    Mutation("capstan wrap ignored in the augmented model", M + "augmented.py",
             "wrap = np.cumsum(turn, axis=1) - 0.5 * turn", "wrap = 0.0 * turn",
             ("test/test_friction.py", "test/test_augmented.py")),
    Mutation("augmented friction coefficient doubled", M + "augmented.py",
             "factor = np.exp(-v.friction * sigma", "factor = np.exp(-2.0 * v.friction * sigma",
             ("test/test_friction.py", "test/test_augmented.py")),
    Mutation("paper helix turns 3 times instead of 2", M + "task_paths.py",
             "PAPER_HELIX_TURNS = 2.0", "PAPER_HELIX_TURNS = 3.0",
             ("test/test_paper_trajectories.py",)),
    Mutation("paper line end point moved", M + "task_paths.py",
             "PAPER_LINE_END = (0.5, -0.4, -1.2)", "PAPER_LINE_END = (0.5, -0.4, -1.1)",
             ("test/test_paper_trajectories.py",)),
    # issue 25: every safety rule of the driver and the ik node, broken one at a time
    # -- epochs: nothing accepted before a drop runs after it
    Mutation("driver: a setpoint of an older epoch runs (the epoch guard removed)", DRV,
             "if setpoint is not None and setpoint.epoch != self.epoch:", "if False:",
             (RULES + "test_a_command_accepted_just_before_a_drop_never_runs",)),
    Mutation("driver: a trajectory takes the epoch after its checks", DRV,
             "start, self.monotonic(), sent_wall, epoch)",
             "start, self.monotonic(), sent_wall, self.epoch)",
             (RULES + "test_a_trajectory_accepted_just_before_a_drop_never_runs",)),
    Mutation("driver: a hold takes the epoch after its check", DRV,
             "self.monotonic(), None, epoch)", "self.monotonic(), None, self.epoch)",
             (RULES + "test_a_hold_requested_just_before_a_drop_never_runs",)),
    Mutation("driver: an enable takes the epoch after its checks", DRV,
             "self._enabled_epoch = epoch", "self._enabled_epoch = self.epoch",
             (RULES + "test_an_enable_granted_just_before_a_drop_does_not_survive_it",)),
    Mutation("driver: a drop does not void the enable", DRV,
             "return self._enabled_epoch == self.epoch", "return self._enabled_epoch >= 0",
             (RULES + "test_a_silent_link_goes_safe_within_the_link_timeout",
              RULES + "test_a_vanished_port_reconnects_and_stays_off_until_enable")),
    Mutation("driver: a dropped trajectory is reported as replaced", DRV,
             "        if command.epoch != self.epoch:\n            return \"dropped\"",
             "        if False:\n            return \"dropped\"",
             (RULES + "test_a_dropped_trajectory_reports_why",)),
    # -- limits, staleness and the hold after a plan
    Mutation("driver: commands above tension_max accepted", DRV,
             "bad = np.flatnonzero((e < 0) | (e > tension_max))",
             "bad = np.flatnonzero(e < 0)",
             (RULES + "test_commands_outside_the_limits_are_refused_and_the_previous_one_holds",
              "test/test_driver_node.py")),
    Mutation("driver: negative tensions accepted", DRV,
             "bad = np.flatnonzero((e < 0) | (e > tension_max))",
             "bad = np.flatnonzero(e > tension_max)",
             (RULES + "test_commands_outside_the_limits_are_refused_and_the_previous_one_holds",
              "test/test_driver_node.py")),
    Mutation("driver: non-finite tensions accepted", DRV,
             "if not np.all(np.isfinite(e)):", "if False:",
             (RULES + "test_commands_outside_the_limits_are_refused_and_the_previous_one_holds",
              "test/test_driver_node.py")),
    Mutation("controller: command not clipped to [tension_min, tension_max]",
             H + "controller.py",
             "return np.minimum(np.maximum(tension_command, cfg.tension_min), cfg.tension_max)",
             "return np.asarray(tension_command, dtype=float)",
             ("test/test_controller.py",
              RULES + "test_commands_outside_the_limits_are_refused_and_the_previous_one_holds")),
    Mutation("driver: a streamed command never goes stale", DRV,
             "elif now > setpoint.expires(cfg.command_timeout):", "elif False:",
             (RULES + "test_a_stale_streamed_command_holds_the_pretension",)),
    Mutation("trajectory: the last point is not held (the hold after a plan)",
             H + "tension_trajectory.py",
             "            return efforts[-1].copy(), np.zeros(efforts.shape[1])",
             "            return np.zeros(efforts.shape[1]), np.zeros(efforts.shape[1])",
             (RULES + "test_a_trajectory_holds_its_last_point_past_the_command_timeout",
              "test/test_tension_trajectory.py")),
    Mutation("driver: a trajectory accepted while the driver cannot run it", DRV,
             "        if why:\n            raise CommandError(f\"tension_trajectory refused",
             "        if False:\n            raise CommandError(f\"tension_trajectory refused",
             (RULES + "test_a_trajectory_is_refused_while_the_driver_cannot_run_it",)),
    Mutation("driver: a hold while the driver cannot run", DRV,
             "        if self.cannot_run():\n            return None",
             "        if False:\n            return None",
             (RULES + "test_a_trajectory_is_refused_while_the_driver_cannot_run_it",)),
    # -- aborts and faults, latched until reset_fault, then enable
    Mutation("driver: an over-tension reading does not latch", DRV,
             "if np.count_nonzero(over) and not self.fault:", "if False:",
             (RULES + "test_an_over_tension_abort_latches_until_reset_and_enable",)),
    Mutation("driver: a reading the loop skipped is not checked for over-tension", DRV,
             "            self._check_skipped(states[:-1], now)", "            pass",
             (RULES + "test_a_spike_in_a_reading_the_loop_skipped_still_aborts",)),
    Mutation("driver: reset_fault while the over-tension persists", DRV,
             "        if over.any():\n            return False, (f\"cannot reset",
             "        if False:\n            return False, (f\"cannot reset",
             (RULES + "test_an_over_tension_abort_latches_until_reset_and_enable",)),
    Mutation("driver: enable with a fault or an e-stop latched", DRV,
             "        if self.estopped or self.fault:\n            return (\"cannot enable",
             "        if False:\n            return (\"cannot enable",
             (RULES + "test_an_estop_stops_the_device_at_once_and_latches",
              RULES + "test_an_over_tension_abort_latches_until_reset_and_enable")),
    Mutation("driver: an e-stop does not latch", DRV,
             "        self.estopped = True\n", "        self.estopped = False\n",
             (RULES + "test_an_estop_stops_the_device_at_once_and_latches",)),
    Mutation("driver: an e-stop waits for the next tick to stop the device", DRV,
             "        try:  # do not wait for the next tick\n            self._send(",
             "        try:  # do not wait for the next tick\n            (lambda _c: None)(",
             (RULES + "test_an_estop_stops_the_device_at_once_and_latches",)),
    Mutation("driver: a stalled motor is never detected", DRV,
             "stalled = self._stall_timer > self.config.stall_timeout",
             "stalled = self._stall_timer > 1e9", (RULES + "test_a_stalled_motor_faults",)),
    Mutation("driver: a stuck load cell is never detected", DRV,
             "stuck = self._same_raw >= limit", "stuck = self._same_raw >= 10 ** 9",
             (RULES + "test_a_stuck_load_cell_faults",)),
    Mutation("driver: tare with the motors on", DRV,
             "if self.snapshot.motors_on or self.enable_requested:", "if False:",
             (RULES + "test_tare_needs_the_motors_disabled",)),
    # -- the link: safe state within the timeout, reconnect, motors off until enable
    Mutation("driver: the link timeout never fires", DRV,
             "elif now - self._last_valid > self.config.link_timeout:", "elif False:",
             (RULES + "test_a_silent_link_goes_safe_within_the_link_timeout",
              RULES + "test_a_corrupt_link_goes_safe")),
    Mutation("driver: the link timeout fires ten times late", DRV,
             "elif now - self._last_valid > self.config.link_timeout:",
             "elif now - self._last_valid > 10 * self.config.link_timeout:",
             (RULES + "test_a_silent_link_goes_safe_within_the_link_timeout",)),
    Mutation("driver: a link loss does not drop the command", DRV,
             "        self._drop(f\"link lost: {reason}\")\n        self._enter_safe",
             "        self._enter_safe",
             (RULES + "test_a_silent_link_goes_safe_within_the_link_timeout",
              RULES + "test_a_command_accepted_just_before_a_drop_never_runs")),
    Mutation("driver: a vanished port does not drop the command", DRV,
             "            self._drop(f\"link lost: {reason}\")\n        self.link_state, ",
             "            pass\n        self.link_state, ",
             (RULES + "test_a_vanished_port_reconnects_and_stays_off_until_enable",)),
    Mutation("driver: motors run while the link is not ok", DRV,
             "\n                  and self.link_state == \"ok\")", ")",
             (RULES + "test_after_a_link_loss_motors_wait_for_a_steady_stream_and_an_enable",)),
    Mutation("driver: the link is trusted at its first valid frame", DRV,
             "self._valid_streak >= cfg.recovery_frames", "self._valid_streak >= 0",
             (RULES + "test_after_a_link_loss_motors_wait_for_a_steady_stream_and_an_enable",)),
    Mutation("driver: enable while the port is gone", DRV,
             "if self.port is None or self.link_state == \"disconnected\":", "if False:",
             (RULES + "test_a_vanished_port_reconnects_and_stays_off_until_enable",)),
    Mutation("driver: a dropped command is still reported (no tick while the port is gone)",
             DRV, "        self.command_state = \"none\"\n        self.drop_reason = reason",
             "        self.drop_reason = reason",
             (RULES + "test_a_trajectory_dropped_by_a_vanished_port_is_not_reported_as_"
                      "running",)),
    Mutation("driver: a reconnect counts the outage as a host stall", DRV,
             "        self._last_read = self.monotonic()\n        return 0.0", "        return 0.0",
             (RULES + "test_a_reconnect_is_not_a_host_stall",)),
    Mutation("mock firmware: the watchdog removed", "tendon_arm_ros/sim/mcu.py",
             "if now - self.last_command > self.watchdog_ms / 1000.0:", "if False:",
             ("test/test_mcu_sim.py::test_watchdog_zeroes_duty_without_commands",
              RULES + "test_a_silent_link_goes_safe_within_the_link_timeout")),
    # -- the node: lifecycle, respawn, the action
    Mutation("driver node: enable while configured but not active", N + "driver_node.py",
             "if self.core is None or (request.data and not self._active):",
             "if self.core is None:",
             ("test/test_driver.py::test_lifecycle_and_tare_zeroes_load_cell_offsets",)),
    Mutation("driver node: deactivate leaves the motors on", N + "driver_node.py",
             "        if self.core is not None:\n            self.core.set_enabled(False)",
             "        if False:\n            self.core.set_enabled(False)",
             ("test/test_driver.py::test_deactivate_drops_the_trajectory_and_activate_does_not_"
              "resume_it",)),
    Mutation("driver node: activate always enables the motors", N + "driver_node.py",
             "if self._param(\"enable_on_activate\"):", "if True:",
             ("test/test_driver.py::test_with_enable_on_activate_false_activate_leaves_the_"
              "motors_off_until_enable",)),
    Mutation("bringup: a respawned driver enables its motors", N + "bringup.py",
             "{\"enable_on_activate\": False}", "{}",
             ("test/test_bringup.py::test_a_respawned_driver_comes_back_with_its_motors_off",)),
    Mutation("driver node: a cancel does not hold", N + "driver_node.py",
             "                if c.setpoint is command:\n                    c.hold()",
             "                if False:\n                    c.hold()",
             ("test/test_driver.py::test_action_runs_a_trajectory_with_feedback_and_a_result",)),
    Mutation("driver node: a path tolerance violation does not abort", N + "driver_node.py",
             "if state == \"running\" and over.any():", "if False:",
             ("test/test_driver.py::test_action_runs_a_trajectory_with_feedback_and_a_result",)),
    # -- the ik node: bounds, plan answers, what execute answers
    Mutation("ik: the arc-length bound dropped", M + "ik.py",
             "self._through_max = 3.0 * arm.axial_stiffness * arm.lengths * (1.0 - frac)",
             "self._through_max = 1e9 * arm.axial_stiffness * arm.lengths",
             ("test/test_model_ik.py",)),
    Mutation("ik: the tension cap dropped", M + "ik.py",
             "self.tension_max = float(lim.tension_max if tension_max is None else tension_max)",
             "self.tension_max = 1e4",
             ("test/test_model_ik.py", "test/test_ik_node.py")),
    Mutation("ik node: plan answers a path with out-of-tolerance waypoints", N + "ik_node.py",
             "outcome = self._solve(planner, targets, tolerance, policy=\"reject\")",
             "outcome = self._solve(planner, targets, tolerance, policy=\"clip\")",
             ("test/test_ik_node.py::test_unreachable_or_invalid_requests_give_an_empty_path_"
              "and_a_logged_reason",)),
    Mutation("ik node: execute without a plan", N + "ik_node.py",
             "if trajectory is None or plan is None:", "if False:",
             ("test/test_ik_node.py::test_execute_answers_why_it_cannot_run_a_plan",)),
    Mutation("ik node: execute without a driver", N + "ik_node.py",
             "elif not self._follow.server_is_ready():", "elif False:",
             ("test/test_ik_node.py::test_execute_answers_why_it_cannot_run_a_plan",)),
    Mutation("ik node: execute reports a refused plan as running", N + "ik_node.py",
             "if result.done() and result.result().result.error_code != 0:", "if False:",
             ("test/test_ik_node_execute.py::test_execute_during_estop_is_refused_with_the_"
              "reason_and_never_runs",)),
    Mutation("ik node: the tension-rate limit of the time parameterisation dropped",
             N + "ik_node.py", "tension_rate=planner.tension_rate)", "tension_rate=0.0)",
             ("test/test_ik_node.py::test_the_planned_trajectory_keeps_the_tension_rate_"
              "parameter",)),
    Mutation("driver: the controller runs on through the device's watchdog stop", DRV,
             "driving = motors and bool(state.status & _MOTORS_ENABLED)", "driving = motors",
             (RULES + "test_after_the_device_watchdog_stopped_the_motors_the_loop_restarts_"
                      "from_the_arm",)),
    Mutation("controller: a slack tendon's take-up not floored at its own rate",
             H + "controller.py",
             "        if np.count_nonzero(slack):\n            ref_velocity = self._slack_take_up(",
             "        if False:\n            ref_velocity = self._slack_take_up(",
             ("test/test_controller.py::test_the_controller_equals_its_direct_form",
              RULES + "test_after_a_stall_fault_the_pretension_is_taken_up_without_chatter")),
    Mutation("kernel: a slack tendon's take-up not floored at its own rate", H + "_kernel.pyx",
             "            if own > 0 and own > acc:", "            if False:", (KERNEL_STEP,)),
    # the compiled tick (hardware/_kernel.pyx, rebuilt in the copy): the limits it applies
    # are the Python step's, and the test that it equals the Python step must notice
    Mutation("kernel: command not clipped to tension_max", H + "_kernel.pyx",
             "target = _min(_max(command[i], t_min[i]), t_max[i])",
             "target = _max(command[i], t_min[i])", (KERNEL_STEP,)),
    Mutation("kernel: command not raised to tension_min", H + "_kernel.pyx",
             "target = _min(_max(command[i], t_min[i]), t_max[i])",
             "target = _min(command[i], t_max[i])", (KERNEL_STEP,)),
    Mutation("kernel: the setpoint's slew not limited", H + "_kernel.pyx",
             "t_ref[i] = t_ref_old[i] + _min(_max(gap_i, -step_max), step_max)",
             "t_ref[i] = t_ref_old[i] + gap_i", (KERNEL_STEP,)),
    Mutation("kernel: the following error not clamped", H + "_kernel.pyx",
             "x = _min(_max(x, lo), hi)", "x = x", (KERNEL_STEP,)),
    Mutation("kernel: the duty not limited", H + "_kernel.pyx",
             "duty[i] = _min(_max(d, -duty_limit), duty_limit)", "duty[i] = d",
             (KERNEL_STEP,)),
    Mutation("kernel: the over-limit flag inverted", H + "_kernel.pyx",
             "over[i] = tension[i] > abort[i]", "over[i] = tension[i] <= abort[i]",
             (KERNEL_STEP,)),
    Mutation("kernel: a non-finite planned rate kept", H + "_kernel.pyx",
             "            if not isfinite(r):", "            if False:", (KERNEL_STEP,)),
    Mutation("kernel: a NaN duty sent as full duty in the COMMAND frame", H + "_kernel.pyx",
             "            d = 0.0\n", "            d = 1.0\n", (KERNEL_FRAME,)),
    Mutation("kernel: a STATE frame with a bad CRC decoded", H + "_kernel.pyx",
             "    if _crc16(body, STATE_BODY - 2) != _u16(body + STATE_BODY - 2):\n",
             "    if False:\n", (KERNEL_STATE,)),
    Mutation("kernel: a frame of a STATE's size decoded whatever its type", H + "_kernel.pyx",
             "body[0] != 0x82 or ", "", (KERNEL_STATE,)),
    Mutation("kernel: a STATE frame decoded whatever its declared length", H + "_kernel.pyx",
             " or _u16(body + 2) != 88:", ":", (KERNEL_STATE,)),
    Mutation("kernel: a zero inside a COBS run accepted", H + "_kernel.pyx",
             "            if chunk[i] == 0 or o >= STATE_BODY:",
             "            if o >= STATE_BODY:",
             ("test/test_protocol.py::test_the_compiled_state_decoder_refuses_a_zero_written_"
              "into_a_run", KERNEL_STATE)),
    Mutation("kernel: the COMMAND frame's CRC polynomial", H + "_kernel.pyx",
             "crc = ((crc << 1) ^ 0x1021) & 0xFFFF", "crc = ((crc << 1) ^ 0x1022) & 0xFFFF",
             (KERNEL_FRAME,)),
)

# Operator sweep: every comparison, arithmetic and boolean operator of these functions
# flipped one at a time (``--sweep``), against the tests of that module.
SWEEP: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...] = (
    # single's per-section transforms are local_frames (shared with section_ends)
    (M + "kinematics.py", ("bending", "single", "local_frames", "arc_lengths",
                           "bending_vectors"), KIN_TESTS),
    (M + "kinematics.py", ("section_ends",), ("test/test_frames.py",)),
    (H + "controller.py", ("clip_command", "step", "_feedforward_rate", "interpolate_efforts"),
     ("test/test_controller.py",)),
    (H + "protocol.py", ("feed", "_check", "encode_frame"), ("test/test_protocol.py",)),
    (D, ("judge",), DOCTOR_TESTS),
)

_SWAP_CMP = {ast.Lt: ast.GtE, ast.GtE: ast.Lt, ast.Gt: ast.LtE, ast.LtE: ast.Gt,
             ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
             ast.In: ast.NotIn, ast.NotIn: ast.In}
_SWAP_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}
_SWAP_BOOL = {ast.And: ast.Or, ast.Or: ast.And}


def _offsets(text: str) -> list[int]:
    starts, pos = [0], 0
    for line in text.splitlines(keepends=True):
        pos += len(line)
        starts.append(pos)
    return starts


def sweep_mutations(path: str, functions: tuple[str, ...], tests: tuple[str, ...]
                    ) -> list[Mutation]:
    """One mutation per operator inside ``functions`` (methods included) of ``path``."""
    text = (REPO / path).read_text()
    tree = ast.parse(text)
    line_start = _offsets(text)
    out: list[Mutation] = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef) or fn.name not in functions:
            continue
        in_text = {id(n) for js in ast.walk(fn) if isinstance(js, ast.JoinedStr)
                   for n in ast.walk(js)}  # message formatting: not a rule
        for node in ast.walk(fn):
            if id(node) in in_text:
                continue
            variants: list[tuple[str, ast.AST]] = []
            if isinstance(node, ast.Compare):
                for k, op in enumerate(node.ops):
                    if type(op) in _SWAP_CMP:
                        ops = list(node.ops)
                        ops[k] = _SWAP_CMP[type(op)]()
                        variants.append((type(op).__name__, ast.Compare(node.left, ops,
                                                                        node.comparators)))
            elif isinstance(node, ast.BinOp) and type(node.op) in _SWAP_BIN:
                variants.append((type(node.op).__name__,
                                 ast.BinOp(node.left, _SWAP_BIN[type(node.op)](), node.right)))
            elif isinstance(node, ast.BoolOp):
                variants.append((type(node.op).__name__,
                                 ast.BoolOp(_SWAP_BOOL[type(node.op)](), node.values)))
            elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.Not):
                variants.append((type(node.op).__name__, node.operand))
            for label, mutated in variants:
                a = line_start[node.lineno - 1] + node.col_offset
                b = line_start[node.end_lineno - 1] + node.end_col_offset
                old = text[a:b]
                new = f"({ast.unparse(mutated)})"
                occurrence = text[:a].count(old) if old else 0
                # the occurrence index must point at this very span
                m = Mutation(f"{Path(path).name}:{node.lineno} {fn.name}: {label} in "
                             f"`{' '.join(old.split())[:60]}`", path, old, new, tests,
                             occurrence=occurrence)
                if text[:a].count(old) == occurrence and m.apply(text) is not None:
                    out.append(m)
    return out


@dataclass
class Outcome:
    mutation: Mutation
    status: str  # caught / survived / stale / timeout
    seconds: float
    detail: str = ""
    failed: list[str] = field(default_factory=list)


def _copy_repo(dest: Path) -> Path:
    """A copy of the repository beside a link to the shared reference data (tests read
    ``<repo>/../shared``)."""
    repo = dest / "repo"
    shutil.copytree(REPO, repo, ignore=IGNORE, symlinks=True)
    shared = REPO.parent / "shared"
    if shared.exists():
        (dest / "shared").symlink_to(shared.resolve())
    return repo


def _pytest(repo: Path, tests: tuple[str, ...], timeout: float) -> tuple[int, str]:
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONDONTWRITEBYTECODE="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
           "--timeout", str(int(timeout)), "-W", "ignore::DeprecationWarning", *tests]
    try:
        proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True,
                              timeout=timeout + 60)
    except subprocess.TimeoutExpired:
        return -1, "timeout"
    return proc.returncode, proc.stdout + proc.stderr


def run_one(m: Mutation, timeout: float) -> Outcome:
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="mutant_") as tmp:
        repo = _copy_repo(Path(tmp))
        target = repo / m.path
        mutated = m.apply(target.read_text()) if target.exists() else None
        if mutated is None:
            return Outcome(m, "stale", 0.0, f"snippet not found in {m.path}: {m.old!r}")
        target.write_text(mutated)
        if m.path.endswith(".pyx"):  # the compiled kernel: rebuilt in the copy
            build = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                                   cwd=repo, capture_output=True, text=True, timeout=timeout)
            if build.returncode != 0:
                return Outcome(m, "error (build)", time.monotonic() - t0,
                               (build.stdout + build.stderr)[-1500:])
        code, out = _pytest(repo, m.tests, timeout)
    failed = [ln.split(" ", 1)[1].split(" - ")[0] for ln in out.splitlines()
              if ln.startswith(("FAILED ", "ERROR "))]
    if code == -1:
        status = "caught (timeout)"
    elif code == 0:
        status = "survived"
    elif code in (1, 2, 3):
        status = "caught"
    else:
        status = f"error (pytest exit {code})"
    return Outcome(m, status, time.monotonic() - t0, out[-1500:] if status != "caught" else "",
                   failed)


def check_baseline(tests: set[str], timeout: float) -> None:
    """The unmutated copy passes the tests (else every mutant would look caught), and
    imports the copy, not the installed package."""
    with tempfile.TemporaryDirectory(prefix="mutant_base_") as tmp:
        repo = _copy_repo(Path(tmp))
        probe = subprocess.run([sys.executable, "-c", f"import {PKG}; print({PKG}.__file__)"],
                               cwd=repo, env=dict(os.environ, PYTHONPATH=str(repo)),
                               capture_output=True, text=True)
        if not probe.stdout.strip().startswith(str(repo)):
            sys.exit(f"mutate: the copy's package is not the one imported: {probe.stdout}"
                     f"{probe.stderr}")
        code, out = _pytest(repo, tuple(sorted(tests)), timeout)
        if code != 0:
            sys.exit(f"mutate: the tests fail without any mutation:\n{out[-3000:]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=2, help="mutants run side by side (2)")
    ap.add_argument("--sweep", action="store_true", help="add the operator sweep")
    ap.add_argument("--sample", type=int, default=0,
                    help="run only N sweep mutants, drawn with a fixed seed (0: all)")
    ap.add_argument("--only", action="append", default=[],
                    help="run the mutations whose name contains this text (repeatable)")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=600.0, help="per mutant, s (600)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the check that the unmutated tests pass")
    args = ap.parse_args(argv)

    named = list(NAMED)
    swept: list[Mutation] = []
    if args.sweep:
        for path, functions, tests in SWEEP:
            swept += sweep_mutations(path, functions, tests)
        if args.sample and args.sample < len(swept):
            swept = random.Random(15).sample(swept, args.sample)
    todo = named + swept
    if args.only:
        todo = [m for m in todo if any(s in m.name for s in args.only)]
    if args.list:
        for m in todo:
            target = REPO / m.path
            stale = not target.exists() or m.apply(target.read_text()) is None
            print(f"{'STALE ' if stale else ''}{m.name}  [{m.path}]  -> {' '.join(m.tests)}")
        return 0
    if not args.no_baseline:
        check_baseline({t for m in todo for t in m.tests}, args.timeout)

    t0 = time.monotonic()
    done = [0]

    def run(m: Mutation) -> Outcome:
        o = run_one(m, args.timeout)
        done[0] += 1
        print(f"[{done[0]}/{len(todo)} {time.monotonic() - t0:5.0f} s] {o.status}: {m.name}",
              file=sys.stderr, flush=True)
        return o

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        outcomes = list(pool.map(run, todo))
    print("| mutation | where | result | caught by |")
    print("|---|---|---|---|")
    for o in outcomes:
        by = ", ".join(f"`{f.split('::')[-1]}`" for f in o.failed[:2]) or "—"
        print(f"| {o.mutation.name} | `{o.mutation.path.removeprefix(PKG + '/')}` | "
              f"{o.status} | {by} |")
    for o in outcomes:
        if o.status not in ("caught", "caught (timeout)"):
            print(f"\n--- {o.status}: {o.mutation.name}\n{o.detail}", file=sys.stderr)
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    print(f"\n{len(outcomes)} mutants in {time.monotonic() - t0:.0f} s: "
          + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    bad_named = [o for o in outcomes if o.mutation in NAMED
                 and o.status not in ("caught", "caught (timeout)")]
    return 1 if bad_named else 0


if __name__ == "__main__":
    sys.exit(main())

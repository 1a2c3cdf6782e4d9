"""Tension trajectories with the semantics of ros2_control's joint_trajectory_controller.

In tension space, on the node's clock (seconds; ``use_sim_time`` gives simulated time):

* a trajectory starts at its start time ``start`` (the header stamp; an unset stamp is
  "now"); a start a little in the past (the message's transport, up to
  :data:`LATE_START_WARNING`) is kept, so the points stay on the sender's schedule as
  joint_trajectory_controller keeps them; one further in the past starts now, with a
  warning; one more than ``max_start_delay`` ahead is rejected (:func:`resolve_start`);
* it is *spliced* from the command in force when the control loop adopts it: the loop
  holds that command until ``start``, then interpolates linearly to ``points[0]`` over
  its ``time_from_start``, and on through the points;
* after the last point it *holds* that point, for as long as the driver runs it: a
  trajectory is not a dead-man command (the streamed ``tension_command`` is);
* a newer trajectory replaces the running one from the moment the loop adopts it,
  spliced from the command in force then, so the command never steps.

Every sample gives the desired tension and its rate (the derivative of the
interpolation, N/s), so that the tension loop can feed the rate forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LATE_START_WARNING = 0.1  # s: a start stamp further in the past than this is reported


class TrajectoryError(ValueError):
    """A trajectory that cannot be run; the message says why."""


def resolve_start(stamp: float | None, now: float, max_start_delay: float
                  ) -> tuple[float, str]:
    """The start time of a trajectory stamped ``stamp`` received at ``now`` (node clock).

    Returns ``(start, warning)``: a stamp in the past by at most
    :data:`LATE_START_WARNING` is the start (the delivery took that long: the points keep
    their times, as the sender planned them); further in the past it starts now, with
    ``warning`` saying so.  Raises TrajectoryError for a start more than
    ``max_start_delay`` seconds ahead.
    """
    if stamp is None:
        return now, ""
    ahead = stamp - now
    if ahead > max_start_delay:
        raise TrajectoryError(f"start stamp is {ahead:.1f} s ahead of the driver's clock "
                              f"(at most {max_start_delay:g} s allowed)")
    if -ahead > LATE_START_WARNING:
        return now, (f"start stamp is {-ahead:.1f} s in the past: starting now from the "
                     "command in force (points[0] after its time_from_start)")
    return stamp, ""


@dataclass(frozen=True)
class Spliced:
    """A trajectory joined to the command in force: knots at absolute times.

    ``times`` is non-decreasing; a repeated time is a step (e.g. ``points[0]`` at
    ``time_from_start`` 0), which :meth:`sample` takes at that time.
    """

    times: np.ndarray    # (M,) node-clock seconds
    efforts: np.ndarray  # (M, 9) N

    @property
    def end(self) -> float:
        return float(self.times[-1])

    def sample(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired tensions (9,) and their rate (9,) N/s at ``now``; held at the ends."""
        times, efforts = self.times, self.efforts
        k = int(np.searchsorted(times, now, side="right"))
        if k == 0:
            return efforts[0].copy(), np.zeros(efforts.shape[1])
        if k == len(times):
            return efforts[-1].copy(), np.zeros(efforts.shape[1])
        span = times[k] - times[k - 1]  # > 0: side="right" never lands in a zero span
        rate = (efforts[k] - efforts[k - 1]) / span
        return efforts[k - 1] + rate * (now - times[k - 1]), rate


def splice(times: np.ndarray, efforts: np.ndarray, start: float, now: float,
           current: np.ndarray) -> Spliced:
    """Join the points (``times`` after ``start``, ``efforts`` (N, 9)) to the command
    ``current`` in force at ``now``: hold it until ``start``, then ramp to the points.
    A ``start`` already past keeps the points on their absolute times: the ramp from
    ``current`` goes to the first point still ahead (points already due are skipped; if
    all are, the last is commanded from now).  With no points the result holds
    ``current``."""
    current = np.asarray(current, dtype=float)
    knot_t = [now]
    knot_e = [current]
    if start > now and len(times):
        knot_t.append(start)
        knot_e.append(current)
    absolute = start + np.asarray(times, dtype=float)
    points = np.asarray(efforts, dtype=float).reshape(len(times), current.size)
    ahead = absolute >= now if start >= now else absolute > now
    if len(times) and not ahead.any():
        ahead[-1], absolute = True, np.full_like(absolute, now)
    knot_t += [float(t) for t in absolute[ahead]]
    knot_e += list(points[ahead])
    return Spliced(np.asarray(knot_t), np.vstack(knot_e))

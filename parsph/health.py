"""Checks of a run's health after each step: a run that has gone wrong stops with one
clear message on every rank instead of producing numbers that mean nothing."""
from __future__ import annotations

import numpy as np

#: a particle faster than this many times the free-fall speed over the box (or the
#: largest prescribed speed) means the step has gone unstable
SPEED_FACTOR = 10.0


class RunFailure(RuntimeError):
    """The run cannot go on; the message says what, where and what to try."""


def speed_limit(body_force, box, wall_speed: float) -> float:
    """SPEED_FACTOR x max(sqrt(2 |g| L), the largest prescribed speed, 1 mm/s), m/s: ten
    times the speed of a fall (or a push by the body force ``g``, gravity and any
    driving force of the case, m/s^2) over the box's largest extent L."""
    g = float(np.linalg.norm(np.asarray(body_force, float)))
    extent = float((np.asarray(box.hi, float) - np.asarray(box.lo, float)).max())
    return SPEED_FACTOR * max(np.sqrt(2 * g * extent), wall_speed, 1e-3)


def check_step(report, t: float, step: int, limit: float) -> None:
    """Raise RunFailure on every rank alike (the report's numbers are global) when the
    largest speed is not finite or above ``limit``."""
    speed = report.max_speed
    if not np.isfinite(speed) or speed > limit:
        raise RunFailure(
            f"step {step}, t = {t:.6g} s: a particle moves at {speed:.3g} m/s, above the "
            f"{limit:.3g} m/s this case can reach (the step has gone unstable); try a smaller "
            f"time step (solver.cfl, solver.body_force_dt, solver.dt_max_s) or a finer spacing")

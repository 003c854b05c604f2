"""Test-only fault injection: make one rank meet a fault right after one step, so that
tests can check that every rank stops together with the right message.

``PARSPH_TEST_FAULT="rank=R,step=S,kind=K"`` (read once, by :meth:`Fault.from_env` at the
start of a run) makes rank R, right after step S, meet

- ``exception``: an unexpected Python exception (raised on that rank alone, while the
  others go on into the step's health collective);
- ``nan``: a NaN in the velocity of its first particle;
- ``cg``: a pressure CG that did not converge (as the step's solve reports it);
- ``escape``: its first non-wall particle moved 10 kernel supports beyond the box on the
  first non-periodic axis;
- ``fibre``: the second end of its first fibre moved along the fibre by 1e-3 L0;
- ``count``: its last particle that is no fibre end dropped.

Unset (the normal case), nothing happens.

``PARSPH_TEST_STEP_DELAY_S=D`` (:func:`step_delay_s`) makes every rank wait D seconds
after each step, so that a test which signals a running process meets it at an early
step whatever the machine's speed; the results do not change.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from decomposition import Box, ParticleSet

from .fibres import fibre_pairs
from .isph import CGFailure
from .kinds import WALL

FAULT_ENV = "PARSPH_TEST_FAULT"
KINDS = ("exception", "nan", "cg", "escape", "fibre", "count")
STEP_DELAY_ENV = "PARSPH_TEST_STEP_DELAY_S"


def step_delay_s(environ=None) -> float:
    """The wait after each step of ``PARSPH_TEST_STEP_DELAY_S``, s (0 when unset)."""
    text = (os.environ if environ is None else environ).get(STEP_DELAY_ENV, "").strip()
    if not text:
        return 0.0
    try:
        delay = float(text)
    except ValueError:
        delay = -1.0
    if not 0.0 <= delay < 60.0:
        raise ValueError(f"{STEP_DELAY_ENV}={text!r}: expected seconds in [0, 60)")
    return delay


class InjectedFault(RuntimeError):
    """The unexpected exception of ``kind=exception``."""


@dataclass(frozen=True)
class Fault:
    rank: int
    step: int
    kind: str

    @classmethod
    def from_env(cls, environ=None) -> "Fault | None":
        """The fault of ``PARSPH_TEST_FAULT``, or None when it is unset or empty."""
        text = (os.environ if environ is None else environ).get(FAULT_ENV, "").strip()
        if not text:
            return None
        try:
            spec = dict(item.split("=", 1) for item in text.split(","))
            fault = cls(int(spec["rank"]), int(spec["step"]), spec["kind"].strip())
        except (ValueError, KeyError) as e:
            raise ValueError(f"{FAULT_ENV}={text!r}: expected rank=R,step=S,kind=K ({e})") from None
        if fault.kind not in KINDS:
            raise ValueError(f"{FAULT_ENV}={text!r}: kind must be one of {', '.join(KINDS)}")
        return fault

    def inject(self, ps: ParticleSet, rank: int, step: int, box: Box, support_m: float,
               fibre_length_m: float, cg_maxiter: int) -> tuple[ParticleSet, CGFailure | None]:
        """The particles of ``rank`` after ``step`` with the fault in them (a copy), and
        the CG failure to report; ``ps`` itself on every other rank and step."""
        if rank != self.rank or step != self.step:
            return ps, None
        if self.kind == "exception":
            raise InjectedFault(f"injected test fault ({FAULT_ENV}) on rank {rank} after step {step}")
        if self.kind == "cg":
            return ps, CGFailure("pressure", cg_maxiter, 1e-3)
        ps = ps.take(np.arange(len(ps)))                    # never touch the step's arrays
        if self.kind == "nan":
            ps["v"][0, 0] = np.nan
        elif self.kind == "escape":
            axis = next((a for a, p in enumerate(box.periodic) if not p), None)
            moving = np.flatnonzero(ps["kind"] != WALL)
            if axis is None or not len(moving):
                raise ValueError(f"{FAULT_ENV}: kind=escape needs a non-periodic axis and a "
                                 f"fluid particle on rank {rank}")
            ps["x"][moving[0], axis] = box.hi[axis] + 10 * support_m
        elif self.kind == "fibre":
            _, a, b = fibre_pairs(ps.groups, ps.ids)
            if not len(a):
                raise ValueError(f"{FAULT_ENV}: kind=fibre needs a fibre on rank {rank}")
            d = box.minimum_image(ps["x"][b[:1]] - ps["x"][a[:1]])[0]
            ps["x"][b[0]] += 1e-3 * fibre_length_m * d / np.linalg.norm(d)
        elif self.kind == "count":
            loose = np.flatnonzero(ps.groups < 0)
            ps = ps.take(np.setdiff1d(np.arange(len(ps)), loose[-1:]))
        return ps, None

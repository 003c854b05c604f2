"""Wall time per phase of a run, for the benchmark and the summary (no global state: the
run makes one :class:`PhaseTimer` and hands it to every step).

A phase is timed as a lap: ``timer.lap("name")`` charges the wall time since the
previous lap (or :meth:`PhaseTimer.start`) to ``name``, so timing a phase costs one line
where it ends and one ``time.perf_counter()`` call. Time spent waiting for other ranks
at a collective falls to the phase that holds the collective.
"""
from __future__ import annotations

import time
from collections import defaultdict

#: the phases of a run, in the order a step meets them (DESIGN: one ISPH step)
PHASES = (
    "neighbours",          # active walls, halo build, ghosts, neighbour lists
    "surface",             # div r, grad C, the correction matrices
    "viscous_assembly",    # velocity gradient, rheology, weights, right-hand side
    "viscous_solve",       # the viscous CG
    "pressure_assembly",   # divergence, density, weights, boundary rows
    "pressure_solve",      # the pressure CG (every detach pass)
    "corrector",           # pressure gradient, corrector, advection, shifting, fibres
    "migration",           # migration and rebalance
    "output",              # snapshots and checkpoints
    "other",               # the rest of the run loop (time step, history, health)
)
#: the parts of a CG solve that :func:`decomposition.cg.cg` times itself
CG_PARTS = ("matvec", "refresh", "reduce", "precond")


class PhaseTimer:
    """Seconds per phase, summed over the steps; with ``keep_steps`` also one record per
    step (the seconds of that step per phase and its CG counts)."""

    def __init__(self, keep_steps: bool = False):
        self.seconds: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)
        self.keep_steps = keep_steps
        self.steps: list[dict] = []
        self._step_seconds: dict[str, float] = defaultdict(float)
        self._step_counts: dict[str, int] = defaultdict(int)
        self._t = time.perf_counter()
        self._cpu = time.process_time()

    def start(self) -> None:
        """Begin a lap here (the time before it is charged to nothing)."""
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        """Charge the wall time since the previous lap to ``name``."""
        now = time.perf_counter()
        self.add(name, now - self._t)
        self._t = now

    def add(self, name: str, seconds: float) -> None:
        self.seconds[name] += seconds
        self._step_seconds[name] += seconds

    def count(self, name: str, n: int = 1) -> None:
        self.counts[name] += n
        self._step_counts[name] += n

    def add_cg(self, solve: str, result) -> None:
        """The iterations of one CG solve and the split of its time
        (``result.seconds``, :data:`CG_PARTS`) under ``<solve>_cg_<part>``."""
        self.count(f"{solve}_solves")
        self.count(f"{solve}_iterations", result.iterations)
        for part, s in getattr(result, "seconds", {}).items():
            self.add(f"{solve}_cg_{part}", s)

    def end_step(self) -> None:
        """Close the current step's record (kept with ``keep_steps``), with the CPU
        seconds of this process since the previous one (on a shared machine a better
        gauge of the work than the wall time)."""
        if self.keep_steps:
            cpu = time.process_time()
            self.steps.append({"seconds": dict(self._step_seconds), "counts": dict(self._step_counts),
                               "cpu_s": cpu - self._cpu})
            self._cpu = cpu
        self._step_seconds = defaultdict(float)
        self._step_counts = defaultdict(int)

    def totals(self) -> dict[str, float]:
        """Seconds per phase of :data:`PHASES` (the CG parts are inside the solves)."""
        return {k: float(self.seconds.get(k, 0.0)) for k in PHASES}

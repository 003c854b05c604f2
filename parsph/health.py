"""Checks of a run's health after each step: a run that has gone wrong stops with one
clear message on every rank instead of producing numbers that mean nothing.

After every step :class:`HealthCheck` looks at the new particles of each rank and folds
what it finds into one small collective (an Allgather of :data:`COLUMNS`, a dozen numbers
per rank), so every rank reaches the same verdict at the same step:

- non-finite position, velocity or pressure;
- a speed above :func:`speed_limit` (the step has gone unstable);
- a CG solve (pressure or viscous) that did not converge within ``solver.cg_maxiter``;
- a particle (not a wall) outside the box on a non-periodic axis by more than the kernel
  support 2h: it has leaked through a wall;
- a fibre whose length is off L0 by more than :data:`FIBRE_LENGTH_TOLERANCE`;
- the invariants of the particle set against their values at the start: the global
  particle count, the sum of the particle ids, the number of fibre ends and the sum of
  their fibre ids, every fibre with its two ends on one rank, the total mass.

The same collective carries the stop request of a SIGTERM (:mod:`parsph.interrupt`),
which reaches the ranks at different moments. Only a failing step pays for a second
collective: a few offending ids from every rank for the message.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from decomposition import Distributor, ParticleSet
from decomposition.groups import group_members

from .fibres import length_errors
from .kinds import FIBRE_END, WALL

#: a particle faster than this many times the free-fall speed over the box (or the
#: largest prescribed speed) means the step has gone unstable
SPEED_FACTOR = 10.0
#: a fibre whose |L - L0| / L0 exceeds this after the step's length constraint (which
#: leaves 1e-15) has lost its constraint
FIBRE_LENGTH_TOLERANCE = 1e-6
#: the total mass may move by rounding only (the order of the sum changes as particles
#: migrate): about 1e-16 per particle
MASS_TOLERANCE = 1e-10
#: the advice where the mix went into a wall (a pocket of the pressure system, or a
#: particle out through a plate)
KEEP_MIX_OUT_ADVICE = ("keep the mix out of the walls (walls.keep_mix_out = true, the default of "
                       "the seed mixes' cases)")
#: offending ids shown per check and rank in a failure message
IDS_SHOWN = 5

#: the numbers every rank contributes after each step, in this order
COLUMNS = ("particles", "id_sum", "mass_kg", "fibre_ends", "fibre_id_sum", "broken_fibres",
           "non_finite", "escaped", "length_error", "fibre_arrivals", "cg_solver",
           "cg_iterations", "cg_residual", "stop")
_C = {name: k for k, name in enumerate(COLUMNS)}
#: the CG solvers by their code in the ``cg_solver`` column
CG_SOLVERS = ("", "viscous", "pressure")


class RunFailure(RuntimeError):
    """The run cannot go on; the message says what, where and what to try."""


class RunInterrupted(RuntimeError):
    """The run stopped on request (SIGTERM) after writing a checkpoint."""


def speed_limit(body_force, box, wall_speed: float) -> float:
    """SPEED_FACTOR x max(sqrt(2 |g| L), the largest prescribed speed, 1 mm/s), m/s: ten
    times the speed of a fall (or a push by the body force ``g``, gravity and any
    driving force of the case, m/s^2) over the box's largest extent L."""
    g = float(np.linalg.norm(np.asarray(body_force, float)))
    extent = float((np.asarray(box.hi, float) - np.asarray(box.lo, float)).max())
    return SPEED_FACTOR * max(np.sqrt(2 * g * extent), wall_speed, 1e-3)


def _fibre_labels(groups: np.ndarray) -> np.ndarray:
    return np.unique(groups[groups >= 0])


@dataclass
class Verdict:
    """What the check of one step found (the same on every rank)."""

    problems: list = field(default_factory=list)  # one sentence per failed check
    advice: list = field(default_factory=list)    # what to try, per failed check
    stop: bool = False                            # a SIGTERM reached some rank
    length_error: float = 0.0                     # largest |L - L0| / L0 of a fibre
    mass_drift: float = 0.0                       # |M - M0| / M0
    fibre_arrivals: int = 0                       # fibres that changed rank in the step

    @property
    def failed(self) -> bool:
        return bool(self.problems)

    def message(self, step: int, t: float) -> str:
        advice = list(dict.fromkeys(self.advice))
        return (f"step {step}, t = {t:.6g} s: " + "; ".join(self.problems) + ". Try: "
                + "; ".join(advice))


class HealthCheck:
    """The per-step checks of a run segment (module docstring).

    Parameters
    ----------
    dist
        the run's Distributor (box, reductions).
    reference
        the invariants at the start of the run (:meth:`measure`, kept in the checkpoint
        so a restart compares against the very first state), or None to measure ``ps``.
    ps
        the owned particles at the start of this segment.
    limit_m_s
        the speed limit (:func:`speed_limit`).
    support_m
        the kernel support 2h: how far beyond the box a particle has certainly escaped.
    fibre_length_m, cg_maxiter
        L0 and the CG iteration limit, for the messages.
    keep_mix_out
        whether the run keeps its mix out of the walls (``walls.keep_mix_out``): if not,
        a particle that leaves the box through a wall is advised to.
    """

    def __init__(self, dist: Distributor, ps: ParticleSet, reference: dict | None,
                 limit_m_s: float, support_m: float, fibre_length_m: float, cg_maxiter: int,
                 keep_mix_out: bool = False):
        self.dist = dist
        self.keep_mix_out = keep_mix_out
        self.limit = limit_m_s
        self.support = support_m
        self.fibre_length = fibre_length_m
        self.cg_maxiter = cg_maxiter
        self.reference = reference if reference is not None else self.measure(ps)

    def measure(self, ps: ParticleSet) -> dict:
        """The invariants of ``ps`` over every rank (collective)."""
        rows = self.dist.rows(self._local(ps, None, None, False))
        total = rows.sum(axis=0)
        return {k: float(total[_C[k]]) for k in ("particles", "id_sum", "mass_kg", "fibre_ends",
                                                  "fibre_id_sum")}

    def _local(self, ps: ParticleSet, before: ParticleSet | None, cg_failure, stop: bool) -> np.ndarray:
        """This rank's row of COLUMNS."""
        row = np.zeros(len(COLUMNS))
        x, v, p, kind = ps["x"], ps["v"], ps["p"], ps["kind"]
        groups, ids = ps.groups, ps.ids
        row[_C["particles"]] = len(ps)
        row[_C["id_sum"]] = float(ids.sum())          # exact below 2^53
        row[_C["mass_kg"]] = float(ps["m"].sum())
        grouped = groups >= 0
        row[_C["fibre_ends"]] = int(grouped.sum())
        row[_C["fibre_id_sum"]] = float(groups[grouped].sum())
        broken = self._broken_fibres(groups, kind)
        row[_C["broken_fibres"]] = len(broken)
        row[_C["non_finite"]] = int(self._non_finite(x, v, p).sum())
        row[_C["escaped"]] = int(self._escaped(x, kind).sum())
        if grouped.any() and not len(broken):
            _, err = length_errors(x, groups, ids, self.fibre_length, self.dist.box)
            err = err[np.isfinite(err)]                # a NaN is the non-finite check's
            row[_C["length_error"]] = float(err.max()) if len(err) else 0.0
        if before is not None and grouped.any():
            row[_C["fibre_arrivals"]] = len(np.setdiff1d(_fibre_labels(groups),
                                                         _fibre_labels(before.groups)))
        if cg_failure is not None:
            row[_C["cg_solver"]] = CG_SOLVERS.index(cg_failure.solver)
            row[_C["cg_iterations"]] = cg_failure.iterations
            row[_C["cg_residual"]] = cg_failure.residual
        row[_C["stop"]] = float(stop)
        return row

    @staticmethod
    def _broken_fibres(groups: np.ndarray, kind: np.ndarray) -> np.ndarray:
        """Local fibre ids without exactly two ends here, or with an end of another kind
        (-1 for a fibre end with no fibre id)."""
        labels, offsets, members = group_members(groups)
        bad = labels[np.diff(offsets) != 2]
        wrong = np.unique(groups[(groups >= 0) != (kind == FIBRE_END)])
        return np.union1d(bad, wrong)

    @staticmethod
    def _non_finite(x, v, p) -> np.ndarray:
        finite = np.isfinite(p)
        for a in range(3):  # column by column: .all(axis=1) over (n, 3) is slower
            finite &= np.isfinite(x[:, a]) & np.isfinite(v[:, a])
        return ~finite

    def _escaped(self, x: np.ndarray, kind: np.ndarray) -> np.ndarray:
        box = self.dist.box
        out = np.zeros(len(x), bool)
        for axis, periodic in enumerate(box.periodic):
            if not periodic:
                out |= ((x[:, axis] < box.lo[axis] - self.support)
                        | (x[:, axis] > box.hi[axis] + self.support))
        return out & (kind != WALL)

    def check(self, ps: ParticleSet, before: ParticleSet, report, t: float, step: int,
              cg_failure=None, stop: bool = False) -> Verdict:
        """Check the owned particles ``ps`` after a step (``before``: those before it;
        ``report``: the step's StepReport, None when a CG failed; ``cg_failure``: the
        CGFailure this rank met; ``stop``: a SIGTERM reached this rank). Collective: one
        Allgather, and a second one on failure for the offending ids."""
        rows = self.dist.rows(self._local(ps, before, cg_failure, stop))
        total, top = rows.sum(axis=0), rows.max(axis=0)
        ref = self.reference
        out = Verdict(stop=bool(top[_C["stop"]]), length_error=float(top[_C["length_error"]]),
                      mass_drift=abs(total[_C["mass_kg"]] / ref["mass_kg"] - 1.0),
                      fibre_arrivals=int(total[_C["fibre_arrivals"]]))
        unstable = ("the step has gone unstable: try a smaller time step (solver.cfl, "
                    "solver.dt_max_s, solver.dt_max_after_lift_s, solver.body_force_dt, "
                    "solver.body_force_dt_after_lift) "
                    "or a finer spacing")
        bug = ("this is a bug, please report it with the run directory; a restart from the "
               "last good state (on another rank count too) may get past it")
        bad = {}  # check -> the local offending ids, gathered below on failure
        if total[_C["non_finite"]]:
            out.problems.append(f"{int(total[_C['non_finite']])} particle(s) have a non-finite "
                                f"position, velocity or pressure")
            out.advice.append(unstable)
            bad["non_finite"] = ps.ids[self._non_finite(ps["x"], ps["v"], ps["p"])]
        speed = report.max_speed if report is not None else 0.0
        if np.isfinite(speed) and speed > self.limit:
            out.problems.append(f"a particle moves at {speed:.3g} m/s, above the {self.limit:.3g} "
                                f"m/s this case can reach")
            out.advice.append(unstable)
            bad["fast"] = ps.ids[np.sqrt((ps["v"] ** 2).sum(axis=1)) > self.limit]
        if top[_C["cg_solver"]]:
            solver = CG_SOLVERS[int(top[_C["cg_solver"]])]
            out.problems.append(f"the {solver} CG did not converge in "
                                f"{int(top[_C['cg_iterations']])} iterations (relative residual "
                                f"{top[_C['cg_residual']]:.2e}; solver.cg_maxiter = "
                                f"{self.cg_maxiter})")
            if cg_failure is not None and cg_failure.pockets:
                out.problems.append(cg_failure.pockets)
                out.advice.append(f"{KEEP_MIX_OUT_ADVICE}, or take a smaller time step "
                                  "(solver.cfl, solver.dt_max_s, solver.dt_max_after_lift_s, "
                                  "solver.body_force_dt_after_lift)")
            else:
                out.advice.append(f"raise solver.cg_maxiter, loosen solver.{solver}_rtol, or take a "
                                  f"smaller time step (solver.cfl, solver.dt_max_s): a CG that stalls "
                                  f"often means the flow is going unstable")
        if total[_C["escaped"]]:
            out.problems.append(f"{int(total[_C['escaped']])} particle(s) left the box by more "
                                f"than the kernel support {self.support:.3g} m on a "
                                f"non-periodic axis (through a wall)")
            out.advice.append("a particle crosses a wall when a step carries it further than "
                              "the wall is thick: try a smaller time step (solver.cfl, "
                              "solver.dt_max_s), or check that the walls close the fluid in")
            if not self.keep_mix_out:
                # the walls' pressure alone lets the mix into them, and a plate only three
                # spacings thick can let a particle through: Mix 1's slump at 4.5 mm lost
                # a mortar particle through its plate at 16 s (docs/slump-notes.md, "How far the
                # Bingham law lets a slump creep")
                out.advice.append(f"{KEEP_MIX_OUT_ADVICE}: without it the walls' pressure alone "
                                  "holds the mix, and a particle can sink through a plate")
            bad["escaped"] = ps.ids[self._escaped(ps["x"], ps["kind"])]
        if not out.length_error <= FIBRE_LENGTH_TOLERANCE:
            out.problems.append(f"a fibre is off its length L0 = {self.fibre_length:.4g} m by "
                                f"{out.length_error:.3g} of L0 (tolerance "
                                f"{FIBRE_LENGTH_TOLERANCE:g})")
            out.advice.append("the length constraint did not hold (a fibre stretched too far in "
                              "one step, or its ends were corrupted): try a smaller time step "
                              "(solver.cfl, solver.dt_max_s); if it persists, " + bug)
            if ps.groups.max(initial=-1) >= 0 and not total[_C["broken_fibres"]]:
                labels, err = length_errors(ps["x"], ps.groups, ps.ids, self.fibre_length,
                                            self.dist.box)
                bad["fibre_length"] = labels[err > FIBRE_LENGTH_TOLERANCE]
        n, n0 = int(total[_C["particles"]]), int(ref["particles"])
        if n != n0:
            out.problems.append(f"the particle count changed: {n} particles, {n0} at the start")
            out.advice.append(bug)
        elif total[_C["id_sum"]] != ref["id_sum"]:
            out.problems.append("the particle ids changed (their sum differs from the start's)")
            out.advice.append(bug)
        ends, ends0 = int(total[_C["fibre_ends"]]), int(ref["fibre_ends"])
        if total[_C["broken_fibres"]] or ends != ends0 or total[_C["fibre_id_sum"]] != ref["fibre_id_sum"]:
            out.problems.append(f"the fibres are broken: {int(total[_C['broken_fibres']])} fibre(s) "
                                f"without their two ends on one rank, {ends} fibre ends "
                                f"({ends0} at the start)")
            out.advice.append(bug)
            bad["fibre_groups"] = self._broken_fibres(ps.groups, ps["kind"])
        if n == n0 and not out.mass_drift <= MASS_TOLERANCE:
            out.problems.append(f"the total mass changed by {out.mass_drift:.3g} of its start value")
            out.advice.append(bug)
        if out.failed:
            self._name_offenders(out, ps, bad, n != n0 or total[_C["id_sum"]] != ref["id_sum"])
        return out

    def _name_offenders(self, out: Verdict, ps: ParticleSet, bad: dict, ids_changed: bool) -> None:
        """Append to each problem the first offending ids of every rank (a second
        collective, on failure only), and the missing or doubled ids when the count or
        the ids changed (a global tally by id)."""
        words = {"non_finite": "non-finite: particle ids", "fast": "too fast: particle ids",
                 "escaped": "outside the box: particle ids",
                 "fibre_length": "off length: fibre ids", "fibre_groups": "broken: fibre ids"}
        kinds = tuple(words)
        local = np.full((len(kinds), IDS_SHOWN), -2, dtype=np.int64)
        for k, name in enumerate(kinds):
            ids = np.sort(np.asarray(bad.get(name, []), dtype=np.int64))[:IDS_SHOWN]
            local[k, :len(ids)] = ids
        rows = self.dist.rows(local)                     # (ranks, kinds, IDS_SHOWN)
        where = []
        for k, name in enumerate(kinds):
            per_rank = [f"{[int(i) for i in rows[r, k] if i != -2]} on rank {r}"
                        for r in range(rows.shape[0]) if (rows[r, k] != -2).any()]
            if per_rank:
                where.append(f"{words[name]} {', '.join(per_rank)}")
        if ids_changed:
            n0 = int(self.reference["particles"])
            ids = ps.ids[(ps.ids >= 0) & (ps.ids < n0)]
            tally = self.dist.sum(np.bincount(ids, minlength=n0).astype(np.float64))
            missing, doubled = np.flatnonzero(tally == 0), np.flatnonzero(tally > 1)
            outside = self.dist.count(int(len(ps) - len(ids)))
            where.append(f"missing ids {missing[:IDS_SHOWN].tolist()}"
                         f"{' ...' if len(missing) > IDS_SHOWN else ''} ({len(missing)}), doubled "
                         f"ids {doubled[:IDS_SHOWN].tolist()} ({len(doubled)}), ids out of range "
                         f"{outside}")
        if where:
            out.problems.append("where: " + "; ".join(where))

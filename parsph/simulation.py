"""Running a case: build (or restart), step to the end time with snapshots and
checkpoints, write the summary and the final state."""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from decomposition import Distributor, ParticleSet, cell_order

from . import checkpoint, compiled
from . import operators as op
from .cases import BUILDERS
from .checkpoint import Checkpointer, RunState, run_stream
from .aggregates import tag_aggregates
from .faults import Fault, step_delay_s
from .fibres import fibre_count, place_fibres
from .h5io import code_version
from .health import HealthCheck, RunFailure, RunInterrupted, speed_limit
from .interrupt import StopRequest
from .isph import (CGFailure, Physics, active_particles, lattice_kernel_sum, lattice_laplacian_factor, step, surface_depth_table,
                   time_step)
from .kinds import FIBRE_END, FLUID, WALL
from .neighbours import build_neighbours
from .progress import LOG_NAME, Progress
from .snapshots import SNAPSHOT_FIELDS, XDMF_NAME, SnapshotSeries, local_fibres, write_state
from .timing import PhaseTimer
from .verlet import VerletLists


def physics_from_config(cfg) -> Physics:
    """The step's parameters; a case may add a body force of its own to gravity
    (its ``body_force(cfg)``, m/s^2)."""
    s = cfg.solver
    case = BUILDERS[cfg.case]
    body = np.asarray(cfg.gravity_m_s2, dtype=np.float64)
    if hasattr(case, "body_force"):
        body = body + case.body_force(cfg)
    return Physics(
        dx=cfg.spacing_m, h=cfg.h_over_dx * cfg.spacing_m, gravity=tuple(body.tolist()),
        eta=cfg.fluid.viscosity_pa_s, tau0=cfg.fluid.yield_stress_pa, m_reg=cfg.fluid.regularisation_s,
        eta_cap=cfg.fluid.viscosity_cap_pa_s, slip_walls=cfg.walls.slip,
        free_surface_threshold=s.free_surface_threshold, shifting=s.shifting,
        shifting_speed=s.shifting_speed,
        pressure_rtol=s.pressure_rtol, viscous_rtol=s.viscous_rtol, cg_maxiter=s.cg_maxiter,
        cfl=s.cfl, dt_max=s.dt_max_s, density_relaxation=s.density_relaxation,
        picard_iterations=s.picard_iterations,
        lattice_density=lattice_kernel_sum(cfg.h_over_dx),
        laplacian_factor=lattice_laplacian_factor(cfg.h_over_dx),
        fibre_length=cfg.fibres.length_m,
        body_force_dt=s.body_force_dt,
        preconditioner=s.preconditioner,
        incremental_projection=s.incremental_projection,
        rheology_from_prediction=s.rheology_from_prediction,
        keep_mix_out=cfg.walls.keep_mix_out,
        free_surface_hysteresis=s.free_surface_hysteresis,
        surface_weight_floor=s.surface_weight_floor,
        surface_table=surface_depth_table(cfg.h_over_dx) if s.surface_offset == "kernel-sum" else (),
    )


def physics_after_lift(cfg, ph: Physics) -> Physics | None:
    """The step's numbers once a case's lifted wall (the slump's cone, the L-box's gate)
    has stopped, with ``solver.body_force_dt_after_lift`` set (None without it, for a
    case without a lift, and for an instant removal, which has no lift to end): the
    body-force limit dt <= C sqrt(h/|g|) with that C, the longest step
    ``solver.dt_max_after_lift_s`` (where set), and the strain rate from the last
    viscous prediction (``solver.rheology_from_prediction``), without which a resting
    plug creeps at the longer step (docs/performance-log.md). The lift, where the mix falls
    out of the cone and its t500 is read, keeps the step of ``solver.body_force_dt``."""
    case = BUILDERS[cfg.case]
    c = cfg.solver.body_force_dt_after_lift
    if c <= 0 or not (hasattr(case, "lift_speed") and case.lift_speed(cfg) > 0):
        return None
    dt_max = cfg.solver.dt_max_after_lift_s if cfg.solver.dt_max_after_lift_s > 0 else ph.dt_max
    return dataclasses.replace(ph, body_force_dt=c, dt_max=dt_max, rheology_from_prediction=True)


#: the key of the random stream that picks the aggregate particles
AGGREGATE_STREAM = 2


def initial_particles(cfg, comm):
    """The case's particles, each rank keeping those in its share of the box. Fibres
    (``[fibres]``) are placed at random among the fluid unless the case placed its own."""
    case = BUILDERS[cfg.case]
    box, fields = case.setup(cfg)
    if not np.any(fields["kind"] == FIBRE_END):
        count = fibre_count(cfg, int(np.sum(fields["kind"] == FLUID)))
        # every rank draws the same fibres from the same seed
        fields = place_fibres(fields, cfg, count, np.random.default_rng(cfg.seed), box)
    # a stream of its own, so that the fibres are the same with and without aggregate
    fields = tag_aggregates(fields, cfg, np.random.default_rng([cfg.seed, AGGREGATE_STREAM]))
    dist = Distributor(box, axis=cfg.parallel.axis, comm=comm,
                       rebalance_threshold=cfg.parallel.rebalance_threshold)
    # every rank builds the same global set and keeps an even share of it by id;
    # migration then sends each particle to its slab owner
    n = len(fields["id"])
    # a group (a fibre's two ends) must start on one rank: share out by the group's
    # lowest index
    lead = np.arange(n)
    grouped = np.flatnonzero(fields.get("group", np.full(n, -1)) >= 0)
    if len(grouped):
        first = np.full(int(fields["group"].max()) + 1, n)
        np.minimum.at(first, fields["group"][grouped], grouped)
        lead[grouped] = first[fields["group"][grouped]]
    mine = (lead >= comm.rank * n // comm.size) & (lead < (comm.rank + 1) * n // comm.size)
    ps = dist.migrate(ParticleSet({k: v[mine] for k, v in fields.items()}))
    support = 2.0 * cfg.h_over_dx * cfg.spacing_m
    ps, _ = dist.rebalance(ps, work(ps, dist, support), force=True)
    # the arrivals of the migration come after the particles a rank kept
    ps = ps.take(cell_order(ps["x"], support))
    return case, dist, ps, n


#: steps between two looks at the load balance (the slabs are recut when it is off by
#: more than parallel.rebalance_threshold)
REBALANCE_EVERY = 20
#: the per-step record of the health checks in summary.json (kept over restarts):
#: steps checked, the largest fibre length error after a step and the largest mass
#: drift, fibres that changed rank in a step, recuts of the slabs; and the stretch a
#: fibre gets in one step before its length constraint
RECORD_KEYS = ("invariant_checks", "fibre_length_error_max", "mass_drift_max",
               "fibre_slab_crossings", "rebalances", "fibre_stretch_per_step_max",
               "neighbour_searches")

#: the cost of a wall particle in a step relative to a fluid one (walls join the
#: neighbour search but carry no viscous unknowns and light pressure rows)
WALL_WORK = 0.25
#: the cost of a wall particle that sits the step out (far from the mix:
#: isph.active_particles), which only moves with its wall: weighed as an active one,
#: the dam break's tank ahead of the column drew the cut into the column's face, and 2
#: ranks ran its 5 mm case no faster than 1 (45.4 s against 43.6 s)
IDLE_WALL_WORK = 0.02


def work(ps: ParticleSet, dist: Distributor, reach_m: float) -> np.ndarray:
    """The load weight of each particle, for balancing the slabs: 1 for the mix,
    WALL_WORK for a wall within about ``reach_m`` of it (a step's kernel support) and
    IDLE_WALL_WORK for the others. Collective."""
    wall = ps["kind"] == WALL
    idle = wall & ~active_particles(ps, dist, reach_m)
    return np.where(idle, IDLE_WALL_WORK, np.where(wall, WALL_WORK, 1.0))


#: a pair nearer than this many spacings counts as close in :func:`interior_gauges`
CLOSE_PAIR_DX = 0.8
#: the width of the histogram bins of :func:`interior_gauges`'s median, in spacings
NEAREST_BIN_DX = 0.005


def _full_supports(ps: ParticleSet, dist: Distributor, ph: Physics):
    """The neighbour lists of the mix particles (``off``, ``r``; the mix's rows only),
    which of them have a full kernel support (div r > 2.9: ``sel``), and the mean over
    those of the kernel density sum_j m_j W_ij relative to their reference density,
    how many they are on all ranks (at least 1), and ``mix_a``, which of the rows and
    ghosts are mix. Collective."""
    dist.build_halo(ps, 2 * ph.h)
    gh = dist.ghosts(ps, ["x", "m", "vol", "kind"])
    # the rows of the mix alone, put first: the walls' rows are not needed, and with
    # them (three quarters of a slump's particles, with their pairs among themselves)
    # this search set the peak memory of a run
    mix = ps["kind"] != WALL
    order = np.concatenate([np.flatnonzero(mix), np.flatnonzero(~mix)])
    xa = np.concatenate([ps["x"][order], gh["x"]])
    off, idx, r = build_neighbours(xa, 2 * ph.h, int(mix.sum()))
    vol_a = np.concatenate([ps["vol"][order], gh["vol"]])
    divr = op.support_sums(off, idx, r, xa, vol_a, ph.h, ph.dx, np.ones(len(off) - 1, np.bool_))[0]
    rho = op.kernel_density(off, idx, r, np.concatenate([ps["m"][order], gh["m"]]), ph.h)
    sel = divr > 2.9
    n_sel = max(dist.count(int(sel.sum())), 1)
    density = dist.sum((rho[sel] / ps["rho"][mix][sel]).sum()) / n_sel
    mix_a = np.concatenate([ps["kind"][order] != WALL, gh["kind"] != WALL])
    return off, idx, r, sel, density, n_sel, mix_a


def mean_interior_density(ps: ParticleSet, dist: Distributor, ph: Physics) -> float:
    """The mean kernel density sum_j m_j W_ij over fluid particles with a full kernel
    support (div r > 2.9), relative to their reference density: a volume-drift gauge
    (:func:`interior_gauges` adds the particles' order). Collective."""
    return _full_supports(ps, dist, ph)[4]


def interior_gauges(ps: ParticleSet, dist: Distributor, ph: Physics) -> dict:
    """Gauges of the mix particles with a full kernel support (div r > 2.9), from one
    neighbour search: ``density``, the volume-drift gauge of
    :func:`mean_interior_density`; and their order among themselves,
    ``nearest_median_dx``, the median distance to the nearest mix particle in spacings
    (1 on the starting lattice), and ``close_per_particle``, the mean number of mix
    particles nearer than CLOSE_PAIR_DX spacings. A wall particle does not count: the
    mix on a plate lies half a spacing above its top layer's centres where the walls
    let it sink to the surface (``walls.keep_mix_out`` puts it there), a wall's
    lattice and not the mix pairing (Mix 1's slump at rest: 1.12 close neighbours a
    particle with the walls counted, 0.91 without; docs/slump-notes.md, "The shift's
    speed"). The kernel sum rises when particles pair up as well as when the mix is
    compressed, and pairs leave the distances short: in the L-box at rest the sum rose
    by 11% while the neighbours within the support fell by 7% (docs/slump-notes.md, "The
    volume gauge"). Collective."""
    off, idx, r, sel, density, n_sel, mix_a = _full_supports(ps, dist, ph)
    r_mix = np.where(mix_a[idx], r, np.inf)
    # each row's pairs are contiguous: a reduction from each non-empty row's start runs
    # to the next one's, which is its own end (a full support is never empty)
    filled = np.flatnonzero(np.diff(off) > 0)
    nearest = np.full(len(off) - 1, np.inf)
    close = np.zeros(len(off) - 1)
    if filled.size:
        nearest[filled] = np.minimum.reduceat(r_mix, off[filled]) / ph.dx
        close[filled] = np.add.reduceat((r_mix < CLOSE_PAIR_DX * ph.dx).astype(np.float64), off[filled])
    # the median from the histogram summed over the ranks, to NEAREST_BIN_DX
    bins = int(round(2.0 * ph.h / ph.dx / NEAREST_BIN_DX))
    counts = dist.sum(np.histogram(nearest[sel], bins=bins, range=(0.0, bins * NEAREST_BIN_DX))[0]
                      .astype(np.float64))
    total = float(counts.sum())
    median = float("nan")
    if total > 0:
        below = np.cumsum(counts)
        b = int(np.searchsorted(below, 0.5 * total))
        before = below[b - 1] if b > 0 else 0.0
        median = float((b + (0.5 * total - before) / counts[b]) * NEAREST_BIN_DX)
    return {"density": density, "nearest_median_dx": median,
            "close_per_particle": dist.sum(float(close[sel].sum())) / n_sel}


def fresh_state(cfg, comm: MPI.Comm, ph: Physics) -> RunState:
    """The state of a new run at t = 0: the case's particles, distributed."""
    _, dist, ps, n_total = initial_particles(cfg, comm)
    return RunState(ps=ps, dist=dist, n_total=n_total, rng=run_stream(cfg.seed),
                    rho0=mean_interior_density(ps, dist, ph))


def run(cfg, out: Path, comm: MPI.Comm = MPI.COMM_WORLD, restart: bool = False,
        timer: PhaseTimer | None = None) -> dict:
    """Run ``cfg`` to its end time in the run directory ``out``: snapshots with their
    XDMF series every ``output.interval_s``, checkpoints every
    ``output.checkpoint_interval_s`` and at the end, ``run.log``, ``summary.json`` and
    ``final_state.h5``. With ``restart``, continue from ``out/checkpoint.h5`` (on any
    rank count). Returns the summary (on every rank). ``timer`` collects the wall time
    of each phase of every step (a benchmark passes its own to read it per step).

    After every step the health checks (:mod:`parsph.health`) may stop the run: then
    ``checkpoint.h5`` holds the state before that step and RunFailure is raised on
    every rank. A SIGTERM at any moment stops the run after the step under way (the
    first, during the set-up) with a checkpoint of it, raising RunInterrupted; during
    the final output it is ignored."""
    timer = PhaseTimer() if timer is None else timer
    with StopRequest() as stop:
        return _run(cfg, Path(out), comm, restart, stop, timer)


def _run(cfg, out: Path, comm: MPI.Comm, restart: bool, stop: StopRequest,
         timer: PhaseTimer) -> dict:
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.Barrier()
    case = BUILDERS[cfg.case]
    ph = physics_from_config(cfg)
    ph_after_lift = physics_after_lift(cfg, ph)
    version = code_version(comm)
    until_rest = hasattr(case, "done")
    progress = Progress(out, comm, quiet=cfg.output.quiet, end_time=cfg.end_time_s, until_rest=until_rest)
    end = f"to t = {cfg.end_time_s:g} s" + (" or rest" if until_rest else "")
    if restart:
        state = checkpoint.load(out, cfg, comm, lambda ps, dist: work(ps, dist, 2.0 * ph.h))
        sched = state.schedule
        series = SnapshotSeries(out, cfg.output.interval_s, comm, index=sched["snapshot_index"],
                                next_k=sched["snapshot_next_k"], last_step=state.steps)
        checkpoints = Checkpointer(out, cfg.output.checkpoint_interval_s, comm,
                                   next_k=sched["checkpoint_next_k"])
        series.resume()
        progress.start(f"[parsph] restart {cfg.case} from {out / checkpoint.CHECKPOINT_NAME} at "
                       f"step {state.steps}, t = {state.t:.6g} s: {state.n_total} particles on "
                       f"{comm.size} rank(s), {end}", state.t)
    else:
        state = fresh_state(cfg, comm, ph)
        series = SnapshotSeries(out, cfg.output.interval_s, comm)
        checkpoints = Checkpointer(out, cfg.output.checkpoint_interval_s, comm)
        series.resume()
        if comm.rank == 0:  # a new run in DIR replaces what an earlier one left there
            (out / "config.toml").write_text(cfg.to_toml())
            for stale in (LOG_NAME, checkpoint.CHECKPOINT_NAME, checkpoint.CHECKPOINT_NAME + ".tmp"):
                (out / stale).unlink(missing_ok=True)
        progress.start(f"[parsph] start {cfg.case} ({version}): {state.n_total} particles on "
                       f"{comm.size} rank(s), {end}, in {out}", state.t)
    snapshot_s = []

    def snapshot() -> None:
        path, size, secs = series.write(state.ps, state.n_total, cfg, state.t, state.steps, version)
        snapshot_s.append((size, secs))
        progress.say(f"[parsph] snapshot {series.index - 1} at t = {state.t:.6g} s, step "
                     f"{state.steps}: {path.name}, {size / 1e6:.2f} MB in {secs:.3f} s", terminal=False)

    t_wall0, wall_before = time.perf_counter(), state.wall_s

    def save() -> None:
        state.wall_s = wall_before + comm.allreduce(time.perf_counter() - t_wall0, op=MPI.MAX)
        state.schedule.update(snapshot_index=series.index, snapshot_next_k=series.next_k)
        size, secs = checkpoints.write(state, cfg, version)
        progress.say(f"[parsph] checkpoint at t = {state.t:.6g} s, step {state.steps}: "
                     f"{size / 1e6:.2f} MB in {secs:.3f} s", terminal=False)

    if not restart:
        snapshot()
    wall_speed = case.lift_speed(cfg) if hasattr(case, "lift_speed") else 0.0
    wall_speed = max(wall_speed, state.dist.max(np.sqrt((state.ps["v"] ** 2).sum(axis=1)), empty=0.0))
    health = HealthCheck(state.dist, state.ps, state.extra.get("health_reference"),
                         speed_limit(ph.gravity, state.dist.box, wall_speed), 2.0 * ph.h,
                         cfg.fibres.length_m, ph.cg_maxiter, keep_mix_out=cfg.walls.keep_mix_out)
    x = state.extra
    x["health_reference"] = health.reference
    for key in RECORD_KEYS:
        x.setdefault(key, 0)
    fault, delay = Fault.from_env(), step_delay_s()
    # the case's figures for the progress line, computed only when a line is written
    case_text = ((lambda: case.progress_text(state.history, cfg))
                 if hasattr(case, "progress_text") else None)
    health_s = 0.0  # wall seconds in the checks, this rank, this run segment
    skin = cfg.solver.neighbour_skin * cfg.spacing_m
    lists = VerletLists(skin) if skin > 0 else None
    timer.start()
    while state.t < cfg.end_time_s * (1 - 1e-12) and (cfg.solver.max_steps == 0
                                                       or state.steps < cfg.solver.max_steps):
        if hasattr(case, "wall_velocity"):
            case.wall_velocity(state.ps, state.t, cfg)
        left, ph_now = cfg.end_time_s - state.t, ph
        if hasattr(case, "max_step"):
            to_lift_end = case.max_step(state.t, cfg)
            left = min(left, to_lift_end)
            if ph_after_lift is not None and np.isinf(to_lift_end):
                ph_now = ph_after_lift
        dt = time_step(state.ps, state.dist, ph_now, left)
        timer.lap("other")
        # the last good state: the step builds new arrays (and a new set), so a
        # shallow copy of the set keeps the state before the step
        before = ParticleSet(dict(state.ps.items()))
        t_new, steps_new = state.t + dt, state.steps + 1
        cg_failure = None
        searched = lists is None or not lists.ready
        try:
            ps, rep = step(state.ps, state.dist, ph_now, dt, timer, lists)
        except CGFailure as e:  # raised on every rank alike
            ps, rep, cg_failure = before, None, e
            if lists is not None:
                lists.clear()
        if fault is not None:
            ps, injected = fault.inject(ps, comm.rank, steps_new, state.dist.box, 2.0 * ph.h,
                                        cfg.fibres.length_m, ph.cg_maxiter)
            cg_failure = cg_failure or injected
        if delay:
            time.sleep(delay)
        t_check = time.perf_counter()
        verdict = health.check(ps, before, rep, t_new, steps_new, cg_failure, stop.requested)
        health_s += time.perf_counter() - t_check
        if verdict.failed:
            state.ps = before
            save()
            message = (f"{verdict.message(steps_new, t_new)}. The last good state (step "
                       f"{state.steps}, t = {state.t:.6g} s) is in "
                       f"{out / checkpoint.CHECKPOINT_NAME}: 'parsph run --restart {out} "
                       f"--set KEY=VALUE' continues from it")
            progress.say(f"[parsph] run failed: {message}", terminal=False)
            raise RunFailure(message)
        state.ps, state.t, state.steps = ps, t_new, steps_new
        x["invariant_checks"] += 1
        x["neighbour_searches"] += int(searched)
        x["fibre_length_error_max"] = max(x["fibre_length_error_max"], verdict.length_error)
        x["mass_drift_max"] = max(x["mass_drift_max"], verdict.mass_drift)
        x["fibre_slab_crossings"] += verdict.fibre_arrivals
        if hasattr(case, "history"):
            state.history.append((state.t, case.history(state.ps, state.dist, cfg)))
        # the stretch the flow gives a fibre in one step, before the constraint,
        # relative to L0
        x["fibre_stretch_per_step_max"] = max(x["fibre_stretch_per_step_max"], rep.fibre_stretch)
        state.p_iters.append(rep.pressure_iterations)
        state.v_iters.append(rep.viscous_iterations)
        timer.lap("other")
        if state.steps % REBALANCE_EVERY == 0:
            if lists is not None and lists.ready:
                # kept lists let particles stand beyond their slabs: home first; the
                # new order below needs a new search anyway
                state.ps = state.dist.migrate(state.ps)
                lists.clear()
            state.ps, moved = state.dist.rebalance(state.ps, work(state.ps, state.dist, 2.0 * ph.h))
            x["rebalances"] += int(moved)
            # neighbours in space near in memory again (decomposition.locality): the
            # lattice order decays as the mix flows, migrates and as walls join the step
            state.ps = state.ps.take(cell_order(state.ps["x"], 2.0 * ph.h))
            timer.lap("migration")
        progress.step(state.t, state.steps, dt, rep.pressure_iterations, rep.viscous_iterations,
                      rep.max_speed, force=state.steps == 1, case_text=case_text)
        if series.due(state.t):
            snapshot()
        if checkpoints.due(state.t):
            save()
        timer.lap("output")
        timer.end_step()
        if verdict.stop:
            if checkpoints.last_step != state.steps:
                save()
            message = (f"stopped by SIGTERM after step {state.steps}, t = {state.t:.6g} s; "
                       f"the checkpoint {out / checkpoint.CHECKPOINT_NAME} holds this state: "
                       f"'parsph run --restart {out}' continues the run")
            progress.say(f"[parsph] {message}", terminal=False)
            raise RunInterrupted(message)
        if hasattr(case, "done") and case.done(state.history, cfg):
            break
    if series.last_step != state.steps:
        snapshot()
    if checkpoints.last_step != state.steps:
        save()
    summary = summarise(cfg, state, ph, version, series.index, snapshot_s,
                        health_s=state.dist.max(np.array([health_s])),
                        segment_s=comm.allreduce(time.perf_counter() - t_wall0, op=MPI.MAX),
                        timer=timer)
    if comm.rank == 0:
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    progress.say(result_lines(summary, out))
    write_final_state(out / "final_state.h5", state.ps, state.n_total, cfg, comm, state.t,
                      state.steps, version)
    progress.say(f"[parsph] end: {series.index} snapshots in {out / XDMF_NAME}, checkpoint at "
                 f"step {state.steps} in {out / checkpoint.CHECKPOINT_NAME}, log in {out / LOG_NAME}")
    return summary


def orientation_summary(ps: ParticleSet, dist: Distributor) -> dict:
    """The orientation of all fibres at the end (DESIGN.md section 3), over every rank:
    the volume orientation factors eta_volume = <|p . e|> about the axes x, y, z, and the
    orientation tensor a2 = <p p> (Advani & Tucker) with its eigenvalues (descending) and
    principal direction. Section factors come from ``parsph orientation``."""
    from .fibres import directions

    _, p = directions(ps["x"], ps.groups, ps.ids, dist.box)
    n = dist.count(len(p))
    eta = dist.sum(np.abs(p).sum(axis=0)) / n
    a2 = dist.sum((p.T @ p).ravel()).reshape(3, 3) / n
    w, vec = np.linalg.eigh(a2)
    principal = vec[:, -1] * np.sign(vec[np.argmax(np.abs(vec[:, -1])), -1])
    return {
        "fibres": int(n),
        "eta_volume_x": float(eta[0]), "eta_volume_y": float(eta[1]), "eta_volume_z": float(eta[2]),
        "a2": a2.tolist(),
        "a2_eigenvalues": w[::-1].tolist(),
        "a2_principal_direction": principal.tolist(),
    }


def summarise(cfg, state: RunState, ph: Physics, version: str, snapshots: int,
              snapshot_s: list, health_s: float = 0.0, segment_s: float = 0.0,
              timer: PhaseTimer | None = None) -> dict:
    """The run's summary.json: size and cost, the output, the record of the health
    checks (``health_s`` of the ``segment_s`` wall seconds of this run segment went into
    them), then the case's metrics; ``phase_wall_s`` holds the wall seconds of each
    phase of the steps of this run segment (:mod:`parsph.timing`), the mean over the
    ranks."""
    ps, dist, n_total = state.ps, state.dist, state.n_total
    wall = state.wall_s
    p_iters, v_iters = state.p_iters, state.v_iters
    gauges = interior_gauges(ps, dist, ph)
    summary = {
        "case": cfg.case,
        "parsph_version": version,
        "particles": n_total,
        "fluid_particles": dist.count(int((ps["kind"] != WALL).sum())),
        "fibres": dist.count(len(local_fibres(ps)[0])),
        "ranks": dist.size,
        "steps": state.steps,
        "simulated_time_s": state.t,
        "wall_time_s": wall,
        "particle_steps_per_s": n_total * state.steps / wall if wall > 0 else 0.0,
        "pressure_cg_iterations_mean": float(np.mean(p_iters)) if p_iters else 0.0,
        "pressure_cg_iterations_max": int(np.max(p_iters)) if p_iters else 0,
        "viscous_cg_iterations_mean": float(np.mean(v_iters)) if v_iters else 0.0,
        "viscous_cg_iterations_max": int(np.max(v_iters)) if v_iters else 0,
        "volume_drift": state.rho0 / gauges["density"] - 1.0,
        "restarts": state.restarts,
        "snapshots": snapshots,
        "spacing_m": cfg.spacing_m,
        # the order of the particles with a full support (interior_gauges): pairs raise
        # the volume gauge's kernel sum without a loss of volume
        "nearest_neighbour_median_over_dx": gauges["nearest_median_dx"],
        "close_pairs_per_particle": gauges["close_per_particle"],
        # the kernels compiled ahead of time (the default), or numba's JIT (PARSPH_AOT=0,
        # or an extension built from other sources): the same numbers, other memory
        "kernels_compiled_ahead": compiled.extension_in_use(),
    }
    if timer is not None:
        phases = timer.totals()
        mean = dist.sum(np.array(list(phases.values()))) / dist.size
        summary["phase_wall_s"] = dict(zip(phases, mean.tolist()))
    if snapshot_s:
        summary["snapshot_bytes_per_particle"] = snapshot_s[-1][0] / n_total
        summary["snapshot_write_s_median"] = float(np.median([s for _, s in snapshot_s]))
    summary.update({k: state.extra.get(k, 0) for k in ("invariant_checks", "mass_drift_max",
                                                       "rebalances", "neighbour_searches")})
    summary["health_check_s"] = health_s
    summary["health_check_share"] = health_s / segment_s if segment_s > 0 else 0.0
    if summary["fibres"]:
        summary.update({k: state.extra[k] for k in ("fibre_stretch_per_step_max", "fibre_length_error_max",
                                                    "fibre_slab_crossings") if k in state.extra})
        summary["orientation"] = orientation_summary(ps, dist)
    summary.update(BUILDERS[cfg.case].metrics(ps, dist, cfg, state.history))
    summary["config"] = cfg.to_dict()
    return summary


#: the datasets of final_state.h5: those of a snapshot, and the mass and density
FINAL_FIELDS = {**SNAPSHOT_FIELDS, "m": "kg", "rho": "kg/m3"}


def write_final_state(path: Path, ps: ParticleSet, n_total: int, cfg, comm: MPI.Comm,
                      t: float, steps: int, version: str | None = None) -> None:
    """The owned particles of every rank, written collectively by global id (row k holds
    the particle with id k), so the file does not depend on the rank count; the layout
    of a snapshot (:mod:`parsph.snapshots`: with ``group``, the ``fibres`` group and the
    ``spacing_m`` attribute) plus the mass ``m`` and density ``rho``."""
    write_state(path, ps, n_total, cfg, comm, t, steps, fields=FINAL_FIELDS, version=version)


def result_lines(summary: dict, out: Path) -> str:
    """The end-of-run report: size and cost, then every scalar metric of the case."""
    lead = (f"[parsph] {summary['case']}: {summary['particles']} particles on {summary['ranks']} "
            f"rank(s), {summary['steps']} steps to t = {summary['simulated_time_s']:.4g} s in "
            f"{summary['wall_time_s']:.1f} s ({summary['particle_steps_per_s']:.3g} particle-steps/s), "
            f"CG p/v {summary['pressure_cg_iterations_mean']:.1f}/{summary['viscous_cg_iterations_mean']:.1f} "
            f"iterations per step, volume drift {summary['volume_drift']:.2e}")
    skip = set(list(summary)[:list(summary).index("spacing_m") + 1]) | {"config"}
    rows = [f"  {k} = {v:.4g}" for k, v in summary.items()
            if k not in skip and isinstance(v, (int, float)) and not isinstance(v, bool)]
    return "\n".join([lead, *rows, f"  results in {out}/summary.json"])

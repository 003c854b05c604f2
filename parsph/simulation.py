"""Running a case: build, step to the end time, write the summary and the final state."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from decomposition import Distributor, ParticleSet

from . import __version__
from . import operators as op
from .cases import BUILDERS
from .fibres import fibre_count, length_error, place_fibres
from .health import check_step, speed_limit
from .isph import Physics, lattice_kernel_sum, lattice_laplacian_factor, step, time_step
from .kinds import FIBRE_END, FLUID, WALL
from .neighbours import build_neighbours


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
        pressure_rtol=s.pressure_rtol, viscous_rtol=s.viscous_rtol, cg_maxiter=s.cg_maxiter,
        cfl=s.cfl, dt_max=s.dt_max_s, density_relaxation=s.density_relaxation,
        picard_iterations=s.picard_iterations,
        lattice_density=lattice_kernel_sum(cfg.h_over_dx),
        laplacian_factor=lattice_laplacian_factor(cfg.h_over_dx),
        fibre_length=cfg.fibres.length_m,
        body_force_dt=s.body_force_dt,
    )


def initial_particles(cfg, comm):
    """The case's particles, each rank keeping those in its share of the box. Fibres
    (``[fibres]``) are placed at random among the fluid unless the case placed its own."""
    case = BUILDERS[cfg.case]
    box, fields = case.setup(cfg)
    if not np.any(fields["kind"] == FIBRE_END):
        count = fibre_count(cfg, int(np.sum(fields["kind"] == FLUID)))
        # every rank draws the same fibres from the same seed
        fields = place_fibres(fields, cfg, count, np.random.default_rng(cfg.seed), box)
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
    ps, _ = dist.rebalance(ps, work(ps), force=True)
    return case, dist, ps, n


#: the cost of a wall particle in a step relative to a fluid one (walls join the
#: neighbour search but carry no viscous unknowns and light pressure rows)
WALL_WORK = 0.25


def work(ps: ParticleSet) -> np.ndarray:
    """The load weight of each particle, for balancing the slabs."""
    return np.where(ps["kind"] == WALL, WALL_WORK, 1.0)


def mean_interior_density(ps: ParticleSet, dist: Distributor, ph: Physics) -> float:
    """The mean kernel density sum_j m_j W_ij over fluid particles with a full kernel
    support (div r > 2.9), relative to their reference density: a volume-drift gauge."""
    dist.build_halo(ps, 2 * ph.h)
    gh = dist.ghosts(ps, ["x", "m", "vol"])
    xa = np.concatenate([ps["x"], gh["x"]])
    off, idx, r = build_neighbours(xa, 2 * ph.h, len(ps))
    vol_a = np.concatenate([ps["vol"], gh["vol"]])
    divr = op.divergence_of_position(off, idx, xa, vol_a, ph.h)
    rho = op.kernel_density(off, idx, r, np.concatenate([ps["m"], gh["m"]]), ph.h)
    sel = (ps["kind"] != WALL) & (divr > 2.9)
    return dist.sum((rho[sel] / ps["rho"][sel]).sum()) / max(dist.count(int(sel.sum())), 1)


def run(cfg, out: Path, comm: MPI.Comm = MPI.COMM_WORLD) -> dict:
    """Run ``cfg`` to its end time; write ``out/summary.json`` and ``out/final_state.h5``.
    Returns the summary (on every rank)."""
    out = Path(out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.Barrier()
    quiet = cfg.output.quiet or comm.rank != 0
    case, dist, ps, n_total = initial_particles(cfg, comm)
    ph = physics_from_config(cfg)
    rho0 = mean_interior_density(ps, dist, ph)
    t, steps = 0.0, 0
    p_iters, v_iters, history = [], [], []
    n_fibres = dist.count(int(np.sum(ps["kind"] == FIBRE_END))) // 2
    stretch_max, length_error_max = 0.0, 0.0
    wall_speed = case.lift_speed(cfg) if hasattr(case, "lift_speed") else 0.0
    wall_speed = max(wall_speed, dist.max(np.sqrt((ps["v"] ** 2).sum(axis=1)), empty=0.0))
    limit = speed_limit(cfg, dist.box, wall_speed)
    t0 = time.perf_counter()
    last_print = t0
    while t < cfg.end_time_s * (1 - 1e-12) and (cfg.solver.max_steps == 0 or steps < cfg.solver.max_steps):
        if hasattr(case, "wall_velocity"):
            case.wall_velocity(ps, t, cfg)
        left = cfg.end_time_s - t
        dt = time_step(ps, dist, ph, min(left, case.max_step(t, cfg)) if hasattr(case, "max_step") else left)
        ps, rep = step(ps, dist, ph, dt)
        t += dt
        steps += 1
        check_step(rep, t, steps, limit)
        if hasattr(case, "history"):
            history.append((t, case.history(ps, dist, cfg)))
        if n_fibres:
            stretch_max = max(stretch_max, rep.fibre_stretch)
            length_error_max = max(length_error_max, dist.max(np.array([length_error(
                ps["x"], ps.groups, ps.ids, cfg.fibres.length_m, dist.box)])))
        p_iters.append(rep.pressure_iterations)
        v_iters.append(rep.viscous_iterations)
        if steps % 20 == 0:
            ps, _ = dist.rebalance(ps, work(ps))
        if hasattr(case, "done") and case.done(history, cfg):
            break
        now = time.perf_counter()
        if not quiet and (now - last_print > 5.0 or steps == 1):
            last_print = now
            done = t / cfg.end_time_s
            eta_s = (now - t0) * (1 - done) / max(done, 1e-12)
            print(f"[parsph] t = {t:.4f} s ({100 * done:.1f}%), step {steps}, dt = {dt:.2e} s, "
                  f"CG p/v = {rep.pressure_iterations}/{rep.viscous_iterations}, "
                  f"|u|max = {rep.max_speed:.3g} m/s, wall {now - t0:.1f} s, ~{eta_s:.0f} s left",
                  flush=True)
    wall = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    drift = rho0 / mean_interior_density(ps, dist, ph) - 1.0
    n_fluid = dist.count(int((ps["kind"] != WALL).sum()))
    summary = {
        "case": cfg.case,
        "parsph_version": __version__,
        "particles": n_total,
        "fluid_particles": n_fluid,
        "fibres": n_fibres,
        "ranks": comm.size,
        "steps": steps,
        "simulated_time_s": t,
        "wall_time_s": wall,
        "particle_steps_per_s": n_total * steps / wall if wall > 0 else 0.0,
        "pressure_cg_iterations_mean": float(np.mean(p_iters)) if p_iters else 0.0,
        "pressure_cg_iterations_max": int(np.max(p_iters)) if p_iters else 0,
        "viscous_cg_iterations_mean": float(np.mean(v_iters)) if v_iters else 0.0,
        "viscous_cg_iterations_max": int(np.max(v_iters)) if v_iters else 0,
        "volume_drift": drift,
        "spacing_m": cfg.spacing_m,
    }
    if n_fibres:
        # the stretch the flow gives a fibre in one step, and what is left after the
        # constraint (and the migration): relative to L0
        summary["fibre_stretch_per_step_max"] = stretch_max
        summary["fibre_length_error_max"] = length_error_max
    summary.update(case.metrics(ps, dist, cfg, history))
    summary["config"] = cfg.to_dict()
    if comm.rank == 0:
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if not cfg.output.quiet:
            print(result_lines(summary, out), flush=True)
    write_final_state(out / "final_state.h5", ps, n_total, comm)
    return summary


FINAL_FIELDS = {"x": "m", "v": "m/s", "p": "Pa", "eta": "Pa s", "gdot": "1/s", "kind": "",
                "free_surface": "", "m": "kg", "rho": "kg/m3"}


def write_final_state(path: Path, ps: ParticleSet, n_total: int, comm: MPI.Comm) -> None:
    """The owned particles of every rank, written collectively by global id (row k holds
    the particle with id k), so the file does not depend on the rank count."""
    import h5py

    order = np.argsort(ps.ids)
    ids = ps.ids[order]
    with h5py.File(path, "w", driver="mpio", comm=comm) as f:
        for name, unit in FINAL_FIELDS.items():
            a = ps[name][order]
            d = f.create_dataset(name, shape=(n_total,) + a.shape[1:], dtype=a.dtype)
            d.attrs["unit"] = unit
            with d.collective:
                d[ids] = a
        f.attrs["parsph_version"] = __version__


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

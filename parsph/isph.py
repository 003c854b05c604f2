r"""One step of projection ISPH for the regularised Bingham fluid.

The phases, in order (Cummins & Rudman 1999; Shao & Lo 2003):

1. neighbours: halo of width 2h, CSR neighbour lists of owned + ghost particles, free
   surface from div r (Lee et al. 2008); with ``solver.neighbour_skin`` the halo and
   the lists of a search 2h plus the skin wide serve until a particle has moved by half
   the skin, and each step keeps the pairs within 2h (:mod:`parsph.verlet`);
2. rheology: shear rate from the corrected velocity gradient of :math:`u^n` (of the last
   step's viscous prediction :math:`u^*` with ``solver.rheology_from_prediction``),
   apparent Bingham viscosity (:mod:`parsph.rheology`);
3. viscous predictor, implicit, incremental (van Kan 1986):
   :math:`\rho (u^* - u^n)/\Delta t = \nabla\cdot(\eta\nabla u^*) + \rho g - \nabla p^n`,
   written as the SPD system
   :math:`m_i u^*_i + \Delta t \sum_j c_{ij} (u^*_i - u^*_j) = m_i (u^n_i + \Delta t (g - \nabla p^n_i/\rho_i))`
   with the Morris weights :math:`c_{ij}` (:func:`parsph.operators.laplacian_weights`);
   wall velocities are known values (no-slip) or uncoupled (slip). One distributed CG
   solves the three components together;
4. pressure Poisson equation :math:`\nabla\cdot(\nabla p/\rho) = \nabla\cdot \tilde u/\Delta t`
   for the whole new pressure, :math:`\tilde u = u^* + \Delta t \nabla p^n/\rho` (the
   corrector then adds only the change of the pressure), SPD with p = 0 at the free
   surface, beyond each free-surface particle along its outward normal
   (:func:`parsph.operators.surface_weights`) as far as its kernel sum puts it below a
   flat surface, from half a spacing on the top layer to 1.5 a layer down
   (:func:`surface_depth`; ``solver.surface_offset``; a particle's free-surface flag has
   a hysteresis, ``solver.free_surface_hysteresis``; where its outward direction is lost
   it follows its neighbours instead, :func:`surface_rows`); wall particles carry unknown
   pressures, which gives the wall its pressure. A density-invariant term
   :math:`\alpha (1 - \rho_i/\rho_0)/\Delta t^2` on the right (Asai et al. 2012) removes
   the compression that the approximate projection leaves. Distributed CG, warm-started;
5. corrector :math:`u^{n+1} = \tilde u - \Delta t \nabla p / \rho` with the corrected
   gradient (Bonet & Lok 1999);
6. advection :math:`x^{n+1} = x^n + \Delta t u^{n+1}`, then particle shifting against
   volume drift and clumping (Lind et al. 2012), by each particle's own speed or the
   mix's largest (:func:`shift_reach`), only along the surface near the free surface
   (:func:`shift_direction`) and not on fibre ends (they follow the flow); the fibres
   are then restored to their length with no end in a wall
   (:func:`parsph.fibres.hold_off_walls`);
7. migration of the particles to their new owners (with kept lists, only when they
   expire).

The physics asks the :class:`decomposition.Distributor` for halos and reductions and
never calls MPI itself.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from decomposition import Distributor, ParticleSet

from . import csr
from . import operators as op
from .fibres import hold_off_walls, keep_off_walls
from .kinds import FIBRE_END, WALL
from .neighbours import GUESS_PER_QUERY, build_neighbours, filter_neighbours
from .pockets import describe as describe_pockets, ungrounded
from .preconditioner import preconditioner
from .rheology import apparent_viscosity
from .timing import PhaseTimer
from .verlet import VerletLists

#: |grad C| h above which a particle is on the free surface: about 0.43 to 0.64 on a
#: flat surface, at a corner and at an edge beside a wall; below 0.04 one layer in
FREE_SURFACE_GRADIENT = 0.2
#: div r above which a particle's support counts as full (3 exactly, 2.94 on a lattice
#: with h = 1.3 dx; 2.3 to 2.5 at a surface edge beside a wall)
FULL_SUPPORT = 2.8

#: the free surface lies this many spacings beyond the centres of the top layer's
#: particles (every free-surface particle's with solver.surface_offset = half-spacing);
#: p = 0 is imposed there (0: on the particles themselves)
SURFACE_OFFSET = 0.5

#: the field that holds each particle's velocity from the last step's viscous prediction
#: (m/s), the one its strain rate is taken from (``solver.rheology_from_prediction``)
PREDICTED = "v_pred"
#: the fields a ghost needs for every pass of a step (and PREDICTED with
#: ``solver.rheology_from_prediction``)
GHOST_FIELDS = ["x", "v", "vol", "rho", "m", "kind", "eta", "wall_normal", "wall_depth", "wall_slip"]
#: the most repeated pressure solves per step that release walls under suction
DETACH_PASSES = 3
#: the cap on d_wall / d_fluid in the no-slip extrapolation (Morris et al. 1997)
NO_SLIP_BETA_MAX = 1.5
#: the Picard passes stop once the predicted velocity moves by less than this share
#: of the largest speed
PICARD_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Physics:
    """The numbers the step needs, in SI units, derived once from the configuration."""

    dx: float                 # particle spacing, m
    h: float                  # smoothing length, m (support 2h)
    gravity: tuple            # body force per unit mass, m/s^2
    eta: float                # plastic viscosity, Pa s
    tau0: float               # yield stress, Pa
    m_reg: float              # Bingham regularisation m, s
    eta_cap: float            # cap on the apparent viscosity, Pa s (0: none)
    slip_walls: bool
    free_surface_threshold: float
    shifting: float           # Lind et al. A (dimensionless)
    pressure_rtol: float
    viscous_rtol: float
    cg_maxiter: int
    cfl: float
    dt_max: float
    density_relaxation: float  # alpha of the density-invariant source term
    lattice_density: float     # sum_j V_j W_ij of a full cubic lattice (about 0.99)
    picard_iterations: int = 1  # viscosity <-> viscous solve passes per step
    laplacian_factor: float = 1.0  # lattice normalisation of the viscous Laplacian
    fibre_length: float = 0.0  # fibre length L0, m
    body_force_dt: float = 0.05  # C of dt <= C sqrt(h/|g|)
    preconditioner: str = "two-level"  # of both CG solves (parsph.preconditioner)
    incremental_projection: bool = True  # the predictor carries the last pressure gradient
    rheology_from_prediction: bool = False  # gdot from the last viscous prediction, not u^n
    keep_mix_out: bool = False  # matrix particles a step takes into a wall are put back on it
    free_surface_hysteresis: float = 0.15  # band of div r within which a particle keeps its side
    surface_table: tuple = ()  # (C, d) of surface_depth_table: p = 0 that deep; (): SURFACE_OFFSET
    surface_weight_floor: float = 0.05  # least w / sum_j c_ij of a free-surface row (0: p = 0 below w = 0)
    shifting_speed: str = "own"  # U of the shift: own |u_i|, or largest (inside; own on the surface)


@dataclass
class StepReport:
    dt: float
    pressure_iterations: int
    viscous_iterations: int
    pressure_residual: float
    viscous_residual: float
    free_surface: int
    max_speed: float
    fibre_stretch: float = 0.0  # largest |L - L0| / L0 of a fibre before the correction


class CGFailure(RuntimeError):
    """A CG solve of the step did not reach its tolerance within ``solver.cg_maxiter``.
    Raised on every rank alike: the convergence test is on global norms, so every rank
    leaves the solve at the same iteration with the same verdict."""

    def __init__(self, solver: str, iterations: int, residual: float, pockets: str = ""):
        self.solver, self.iterations, self.residual = solver, int(iterations), float(residual)
        #: the pressure system's parts with no free surface, if any (:mod:`parsph.pockets`):
        #: the same sentence on every rank
        self.pockets = pockets
        super().__init__(f"{solver} CG did not converge in {self.iterations} iterations "
                         f"(relative residual {self.residual:.2e})" + (f": {pockets}" if pockets else ""))


def _lattice_points(h_over_dx: float) -> np.ndarray:
    """The integer vectors k of a cube that holds the kernel support 2h (in units of dx),
    as floats, shape (m, 3)."""
    reach = int(np.ceil(2 * h_over_dx))
    k = np.arange(-reach, reach + 1)
    return np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3).astype(float)


def _lattice(h_over_dx: float) -> np.ndarray:
    """|k| for the integer vectors k of :func:`_lattice_points`."""
    return np.sqrt((_lattice_points(h_over_dx) ** 2).sum(axis=1))


def lattice_laplacian_factor(h_over_dx: float) -> float:
    r"""3 / (-\sum_k V F~(|k| dx) |k dx|^2) over a cubic lattice: the factor that makes
    the SPH Laplacian of a quadratic exact on the resting lattice (without it the Morris
    operator is 3% weak at h = 1.3 dx, which shows as a 3% fast Poiseuille flow)."""
    from .kernels import f_wendland
    from .operators import EPS2

    r = _lattice(h_over_dx)
    r = r[r > 0]
    f = np.array([f_wendland.py_func(ri, h_over_dx) for ri in r])
    s = -(f * r ** 2 * r ** 2 / (r ** 2 + EPS2 * h_over_dx ** 2)).sum()
    return float(3.0 / s)


def lattice_kernel_sum(h_over_dx: float) -> float:
    """sum_k W(|k| dx) dx^3 over the integer lattice: the kernel density of a resting
    cubic lattice over its true density (0.99 for h = 1.3 dx), the reference the
    density-invariant term compares against so that the initial lattice is at rest."""
    from .kernels import w_wendland

    return float(sum(w_wendland.py_func(ri, h_over_dx) for ri in _lattice(h_over_dx)))


#: the deepest a free-surface particle's surface is put by its kernel sum, in spacings:
#: beyond, a flat surface no longer shows in the sum (0.9965 of a full one at 1.5
#: spacings at h = 1.3 dx, 0.9974 at 1.75), and the particles' disorder would decide
SURFACE_DEPTH_MAX = 1.5


def surface_depth_table(h_over_dx: float) -> tuple[tuple, tuple]:
    r"""(C, d): the kernel sum of a resting cubic lattice filled up to a flat free
    surface d spacings above a particle, over that of the full lattice,
    :math:`C(d) = \sum_k f_k W(|k| dx) / \sum_k W(|k| dx)` with the layer of
    :math:`k_z` filled by :math:`f_k = \min(\max(d - k_z + 1/2, 0), 1)` (a layer of
    particles fills a spacing), for d from SURFACE_OFFSET (the top layer: 0.79 at
    h = 1.3 dx) to SURFACE_DEPTH_MAX (1.00). Increasing, so that a free-surface
    particle's depth below its surface reads off its kernel sum
    (:func:`surface_depth`)."""
    from .kernels import w_wendland

    g = _lattice_points(h_over_dx)
    w = np.array([w_wendland.py_func(r, h_over_dx) for r in _lattice(h_over_dx)])
    d = np.linspace(SURFACE_OFFSET, SURFACE_DEPTH_MAX, 21)
    c = [float((w * np.clip(di - g[:, 2] + 0.5, 0.0, 1.0)).sum() / w.sum()) for di in d]
    return tuple(c), tuple(float(di) for di in d)


def surface_depth(rho_k: np.ndarray, table: tuple[tuple, tuple]) -> np.ndarray:
    """Each particle's depth below a flat free surface, in spacings, from its kernel sum
    over the resting lattice's ``rho_k`` through :func:`surface_depth_table`: the table's
    depth where the sum falls between its entries, SURFACE_OFFSET below them (an edge or
    corner of the mix, whose sum is short on two sides) and SURFACE_DEPTH_MAX above."""
    c, d = table
    return np.interp(rho_k, c, d)


def time_step(ps: ParticleSet, dist: Distributor, ph: Physics, remaining: float) -> float:
    r"""dt = min(CFL h / |u|_max, C sqrt(h/|g|), dt_max, time remaining), reduced over all
    ranks. C is ``solver.body_force_dt``: Monaghan's 0.25 for weakly compressible SPH lets
    a resting column compress by 5% in 1 s here (hydrostatic, h = 1.3 cm); the default
    0.05 with density_relaxation 0.01 keeps the volume drift near 3e-5 over 0.6 s
    (measured with `parsph run hydrostatic --set end_time_s=0.6`). When the time
    remaining (to the end of the run, or of a cone's lift) is between one and two such
    steps it is split in two equal steps: a sliver of a step would make the
    density-invariant term, which corrects a fraction of the density error per step
    (its velocity goes as 1/dt), kick the whole mix (10 mm/s upward over a resting spread
    at the end of a run, measured)."""
    speed = op.row_norms(ps["v"])
    vmax = dist.max(speed, empty=0.0)
    dt = ph.dt_max
    if vmax > 0:
        dt = min(dt, ph.cfl * ph.h / vmax)
    g = float(np.linalg.norm(ph.gravity))
    if g > 0:
        dt = min(dt, ph.body_force_dt * np.sqrt(ph.h / g))
    if dt < remaining < 2.0 * dt:
        return 0.5 * remaining
    return min(dt, remaining)


#: most cells of the dense grid that finds the idle walls (8 MB summed over the ranks
#: every step); beyond, its cells grow
ACTIVE_GRID_MAX = 1_000_000


def active_particles(ps: ParticleSet, dist: Distributor, reach: float) -> np.ndarray:
    """Which owned particles take part in a step: every non-wall particle, and the wall
    particles within about ``reach`` of a non-wall particle on any rank. A wall far from
    the mix (most of a slump test's base plate, early on) has no effect on it and would
    only cost time. The test is on a grid of cells of size ``reach`` over the box (larger
    if that grid would have more than ACTIVE_GRID_MAX cells): a wall is active when its
    cell or one of the 26 around it holds a non-wall particle (so every wall within
    ``reach`` is, and some up to two cells away)."""
    wall = ps["kind"] == WALL
    box = dist.box
    lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)
    shape = np.maximum(np.ceil((hi - lo) / reach).astype(np.int64), 1)
    while np.prod(shape) > ACTIVE_GRID_MAX:
        reach *= 1.25
        shape = np.maximum(np.ceil((hi - lo) / reach).astype(np.int64), 1)
    if dist.count(int(wall.sum())) == 0:
        return np.ones(len(ps), bool)

    def cell_of(x):
        return np.clip(np.floor((x - lo) / reach).astype(np.int64), 0, shape - 1)

    occupied = np.zeros(shape)
    c = cell_of(ps["x"][~wall])
    occupied[c[:, 0], c[:, 1], c[:, 2]] = 1.0
    occupied = dist.sum(occupied.ravel()).reshape(shape) > 0
    # one cell of margin on every side; across a periodic face it is the far side's cells
    near = occupied
    for axis, periodic in enumerate(box.periodic):
        width = [(1, 1) if a == axis else (0, 0) for a in range(3)]
        near = np.pad(near, width, mode="wrap" if periodic else "constant")
    grown = np.zeros_like(occupied)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                grown |= near[i:i + shape[0], j:j + shape[1], k:k + shape[2]]
    c = cell_of(ps["x"][wall])
    active = np.ones(len(ps), bool)
    active[wall] = grown[c[:, 0], c[:, 1], c[:, 2]]
    return active


def step(ps: ParticleSet, dist: Distributor, ph: Physics, dt: float,
         timer: PhaseTimer | None = None, lists: VerletLists | None = None
         ) -> tuple[ParticleSet, StepReport]:
    """Advance the owned particles ``ps`` by ``dt``; returns the new owned set. Walls far
    from the mix (:func:`active_particles`) sit the step out and only move with their
    prescribed velocity. ``timer`` (:class:`parsph.timing.PhaseTimer`) collects the wall
    time of each phase. With ``lists`` (:class:`parsph.verlet.VerletLists`) the
    neighbour search, the halo, the choice of the active walls and the migration are
    made only when the lists expire; the particles then come back in the order they
    went in, the active ones first."""
    tm = PhaseTimer() if timer is None else timer
    tm.start()
    if ph.rheology_from_prediction and PREDICTED not in ps:
        # a fresh set, or a checkpoint written without the option: no prediction yet
        ps[PREDICTED] = ps["v"].copy()
    # in a fast flow the lists would not last (parsph.verlet): a plain step
    kept = lists if lists is not None and (lists.ready or lists.worth(dt)) else None
    reuse = kept is not None and kept.ready
    if reuse:
        # the order the last step returned: the active particles first
        split = kept.n_active < len(ps)
    else:
        keep = active_particles(ps, dist, 2.0 * ph.h + (0.0 if kept is None else kept.skin_m))
        split = dist.count(int(keep.sum())) != dist.count(len(ps))
    idle = None
    x_seen = ps["x"]
    if split:
        if reuse:
            # views, not copies: the step writes into no array of the set it is given,
            # so the state before the step stays as it was
            ps, idle = ps.split(kept.n_active)
        else:
            idle = ps.take(np.flatnonzero(~keep))
            ps = ps.take(np.flatnonzero(keep))
            x_seen = np.concatenate([ps["x"], idle["x"]])
        idle["x"] = idle["x"] + dt * idle["v"]
    ps, report = _step_active(ps, dist, ph, dt, tm, kept, x_seen)
    if lists is not None:
        lists.last_speed = report.max_speed
    if idle is not None:
        ps = ParticleSet.concatenate([ps, idle])
    tm.lap("corrector")
    # 7. migration
    if kept is None or kept.expired(ps["x"], dist):
        ps = dist.migrate(ps)
        if kept is not None:
            kept.clear()
    tm.lap("migration")
    return ps, report


def _step_active(ps: ParticleSet, dist: Distributor, ph: Physics, dt: float,
                 tm: PhaseTimer, lists: VerletLists | None, x_seen: np.ndarray
                 ) -> tuple[ParticleSet, StepReport]:
    """The step of the particles that take part (``ps``); ``lists`` kept over steps (or
    None), ``x_seen`` the positions of all owned particles at the start of the step, the
    active ones first (what kept lists measure the moves from)."""
    n = len(ps)
    h, support = ph.h, 2.0 * ph.h
    reuse = lists is not None and lists.ready

    # 1. neighbours and free surface
    if reuse:
        dist.halo = lists.halo
    else:
        dist.build_halo(ps, support + (0.0 if lists is None else lists.skin_m))
    gh = dist.ghosts(ps, GHOST_FIELDS + ([PREDICTED] if ph.rheology_from_prediction else []))
    xa = np.concatenate([ps["x"], gh["x"]])
    vol_a = np.concatenate([ps["vol"], gh["vol"]])
    rho_a = np.concatenate([ps["rho"], gh["rho"]])
    kind_a = np.concatenate([ps["kind"], gh["kind"]])
    # a wall's row needs its fluid neighbours only (its pressure row couples to the
    # fluid alone, its viscous row is known): the pairs of two walls are left out, half
    # of a slump's pairs once the spread covers the plate
    if lists is None:
        off, idx, r_ij = build_neighbours(xa, support, n, skip=kind_a == WALL)
    else:
        if not reuse:
            # the search's own arrays (its int64 indices, its distances) end here
            room = int(np.ceil(GUESS_PER_QUERY * (1.0 + lists.skin_m / support) ** 3))
            lists.keep(*build_neighbours(xa, support + lists.skin_m, n, skip=kind_a == WALL,
                                         room=room)[:2],
                       dist.halo, n, x_seen)
        off, idx, r_ij = filter_neighbours(lists.offsets, lists.indices, xa, support)
    tm.lap("neighbours")
    wall = ps["kind"] == WALL
    normal_a = np.concatenate([ps["wall_normal"], gh["wall_normal"]])
    depth_a = np.concatenate([ps["wall_depth"], gh["wall_depth"]])
    v_a = np.concatenate([ps["v"], gh["v"]])
    # slip walls do not shear the fluid: beta = -1 makes them move with it
    slip_a = ph.slip_walls | (np.concatenate([ps["wall_slip"], gh["wall_slip"]]) != 0)
    beta_a = np.where(slip_a, -1.0, NO_SLIP_BETA_MAX)
    # the strain rate of the last prediction, not of u^n: the projection's correction
    # dt grad(p^{n+1} - p^n)/rho carries a particle-scale noise that the viscous solve
    # never sees. At rest (Roussel & Coussot, 200 Pa, the paper's spacing, a body-force
    # factor of 0.5) it shears u^n at a median 0.1 to 0.5/s, which yields a plug that
    # stands exactly at its yield stress, and the spread creeps on at 8 to 10 mm/s; from
    # the prediction it comes to rest (walls keep their prescribed velocity). Not the
    # default: it moves Mix 1's t500 by 1.3% at the same step (docs/performance-log.md); the
    # slump cases take it after the lift, with their longer step (physics_after_lift)
    u_a = v_a
    if ph.rheology_from_prediction:
        u_a = np.where((kind_a == WALL)[:, None], v_a,
                       np.concatenate([ps[PREDICTED], gh[PREDICTED]]))
    # the last pressure, whose gradient the predictor feels (below)
    p_old = (np.concatenate([ps["p"], dist.refresh(ps["p"])]) if ph.incremental_projection
             else np.zeros(len(xa)))
    # a wall's row needs none of the sums, nor a velocity gradient, viscous weights or
    # a pressure gradient below: about a fifth of a late slump's pairs
    divr, gc, corr, vsum, gp_old, grad_u = op.start_sums(off, idx, r_ij, xa, vol_a, h, ph.dx, ~wall, p_old, u_a,
                                                         kind_a == WALL, normal_a, depth_a, beta_a)
    gc_norm = op.row_norms(gc)
    gc_h = gc_norm * h
    # div r alone misses surface particles beside a wall that rises above the fluid
    # (the wall fills their support); a lopsided support (|grad C| h large) finds them
    # (only where the support is short of neighbours: a particle pressed against a wall
    # has a lopsided support too, but a full one)
    # with a hysteresis: a particle that was on the free surface stays there until its
    # div r clears the threshold by the band, and one inside until it falls below by the
    # band (the |grad C| h test by band x FREE_SURFACE_GRADIENT). Without it about 1.4%
    # of a spread's particles switch every step (at 12 mm), each with a pressure jump of
    # about 50 Pa, which keeps the spread's particles jittering by millimetres a second
    band = np.where(ps["free_surface"] != 0, 1.0, -1.0) * ph.free_surface_hysteresis
    free = ((divr < ph.free_surface_threshold + band)
            | ((gc_h > FREE_SURFACE_GRADIENT * (1.0 - band)) & (divr < FULL_SUPPORT + band))) & ~wall
    tm.lap("surface")

    # 2.-3. rheology and the implicit viscous predictor, as a fixed point: the apparent
    # viscosity from the velocity at the start of the step, then (picard_iterations > 1)
    # from the predicted velocity, until the prediction moves by less than
    # PICARD_TOLERANCE of the largest speed
    # incremental projection (van Kan 1986): the predictor feels the last step's pressure
    # gradient besides the body force. At rest the two balance and the viscous solve sees
    # no load; without it every step loads the predictor with a step of free fall
    # (69 mm/s at dt = 7 ms), which a plug's regularised viscosity carries as a
    # compression, so that the pressure carries only about a quarter of a resting
    # spread's weight and the remainder keeps it shearing at 0.15 to 0.35/s, far above
    # 1/m: a Bingham spread then creeps instead of coming to rest
    accel = np.broadcast_to(np.asarray(ph.gravity, dtype=np.float64), (n, 3)).copy()
    if ph.incremental_projection:
        accel -= gp_old / ps["rho"][:, None]
    else:
        gp_old = None
    # the viscous solve starts from the last step's prediction where it is kept: nearer
    # the new one than u^n, which carries the last projection's correction. From Mix 1's
    # 20 s state (41 steps, 2 ranks) 12.0 viscous iterations a step against 14.8, the
    # velocities the same to 2e-9 m/s (the solve's tolerance; docs/performance-log.md)
    v_star, vis_iters = (ps[PREDICTED] if ph.rheology_from_prediction else ps["v"]), 0
    for sweep in range(ph.picard_iterations):
        grad = grad_u if sweep == 0 else op.velocity_gradient(off, idx, r_ij, xa, u_a, vol_a, corr, h,
                                                              kind_a == WALL, normal_a, depth_a, ph.dx, beta_a)
        gdot = op.shear_rate(grad)
        # a wall has no rheology: its viscosity enters no weight (op.viscous_weights)
        eta = np.where(wall, 0.0, apparent_viscosity(gdot, ph.eta, ph.tau0, ph.m_reg, ph.eta_cap))
        eta_a = np.concatenate([eta, dist.refresh(eta)])
        previous = v_star
        v_star, vis = _viscous_predictor(ps, dist, ph, dt, off, idx, r_ij, xa, vol_a, kind_a, v_a, eta_a,
                                         normal_a, depth_a, beta_a, accel, previous, tm)
        vis_iters += vis.iterations
        if sweep + 1 < ph.picard_iterations:
            change = dist.max(np.abs(v_star - previous), empty=0.0)
            scale = dist.max(np.abs(v_star), empty=0.0)
            if sweep > 0 and change <= PICARD_TOLERANCE * max(scale, 1e-300):
                break
            u_a = np.concatenate([v_star, dist.refresh(v_star)])
    ps["gdot"], ps["eta"] = gdot, eta
    if ph.rheology_from_prediction:
        ps[PREDICTED] = v_star
    if gp_old is not None:
        # the prediction without the last pressure gradient: the projection below then
        # solves for the whole new pressure with its boundary conditions as they stand,
        # u^{n+1} = u* - dt grad(p^{n+1} - p^n) / rho
        v_star = v_star + dt * gp_old / ps["rho"][:, None]

    # 4. pressure Poisson equation
    vs_a = np.concatenate([v_star, dist.refresh(v_star)])
    # walls enter the pressure equation through their own rows (see _pressure), not
    # through the fluid's divergence
    # the pressure equation's pair sums in one pass: its weights and their row sums, and
    # the divergence of the fluid's rows, the Neumann source of the walls' (see _pressure)
    c_p, coupling, div, source = op.pressure_sums(off, idx, r_ij, xa, vs_a, vol_a, rho_a, 1.0 / rho_a, h,
                                                  kind_a == WALL, dt)
    if ph.density_relaxation > 0:
        # density-invariant term (Asai et al. 2012): the compression the approximate
        # projection leaves behind is pushed back out over the following steps. The
        # compression is that of the particles' volumes, sum_j V_j W_ij against the
        # resting lattice's: the mass sum would take a heavier neighbour (a fibre end,
        # an aggregate) for compression
        rho_k = vsum / ph.lattice_density
        full = ~wall & ~free & (divr > FULL_SUPPORT)
        div = div + np.where(full, ph.density_relaxation * (1.0 - rho_k) / dt, 0.0)
    p, pre = _pressure(ps, dist, ph, dt, off, idx, r_ij, xa, vol_a, kind_a, c_p, coupling, source, div, free,
                       gc, gc_norm, tm)
    ps["p"] = p
    ps["free_surface"] = free.astype(np.int8)

    # 5. corrector
    p_a = np.concatenate([p, dist.refresh(p)])
    moving = ~wall
    gp = op.gradient(off, idx, r_ij, xa, p_a, vol_a, corr, h, moving)
    v_new = ps["v"].copy()
    v_new[moving] = v_star[moving] - dt * gp[moving] / ps["rho"][moving, None]

    # 6. advection and shifting
    x_new = ps["x"] + dt * v_new
    if ph.shifting > 0:
        shifted = moving & (ps["kind"] != FIBRE_END)
        reach = shift_reach(ph.shifting, h, dt, op.row_norms(v_new), shifted, free, ph.shifting_speed, dist)
        x_new -= reach[:, None] * shift_direction(ps, dist, off, idx, r_ij, vol_a, gc, gc_h, free, shifted, h,
                                                  kind_a != WALL)
    # the walls at the start of the step, against which both the mix and the fibre ends
    # are kept out of them
    walls_now = (kind_a == WALL, xa, v_a, normal_a, depth_a)
    if ph.keep_mix_out:
        # the walls' pressure alone lets the mix in: at rest, 7.7% of Mix 1's slump at the
        # paper's spacing lies below the plate's surface, 192 particles below its top
        # layer's centres; in the L-box at 10 mm two particles of a skin ended a spacing
        # deep in the leg's wall, a pocket the pressure solve cannot converge on
        rows = np.flatnonzero(moving & (ps["kind"] != FIBRE_END))
        xm, vm = x_new[rows], v_new[rows]
        keep_off_walls(xm, vm, rows, off, idx, r_ij, ph.dx, dt, *walls_now)
        x_new[rows], v_new[rows] = xm, vm
    stretch = hold_off_walls(x_new, v_new, np.flatnonzero(ps["kind"] == FIBRE_END), ps.groups, ps.ids,
                             ph.fibre_length, dist.box, (off, idx, r_ij), ph.dx, dt, walls_now)
    ps["x"], ps["v"] = x_new, v_new

    report = StepReport(dt, pre.iterations, vis_iters, pre.residual, vis.residual,
                        dist.count(int(free.sum())),
                        dist.max(op.row_norms(v_new), empty=0.0),
                        dist.max(np.array([stretch]), empty=0.0))
    return ps, report


def shift_reach(a, h, dt, speed, shifted, free, mode, dist):
    r"""The coefficient D_i = A h U_i dt (m^2) of the shift dr_i = -D_i s_i
    (:func:`shift_direction`); zero on the rows that are not ``shifted``. With ``mode``
    "own", U_i = |u_i| (Lind et al. 2012). With "largest" (experimental), U_i is the
    largest |u| of the shifted rows on all ranks for the particles inside, and |u_i| on
    the free surface: the disorder that the shift undoes grows with the velocity
    differences across a support, not with a particle's own speed, and on a no-slip
    wall the slow layers under the sheared mix pair up where |u_i| shifts them too
    little (the slump of Mix 1 at 0.6 s: 79% of the particles one
    to two spacings above the plate have a neighbour nearer than 0.8 dx, against 15%
    farther up). One speed for the whole mix is what the delta-plus SPH takes (Sun et
    al. 2017, D = CFL Ma (2h)^2 = 4 h U_max dt). The free surface keeps its own: there
    the shift runs along the surface, and a thin spread's surface shifted at the
    largest speed creeps outward on the shift alone (Roussel & Coussot at 200 Pa: still
    spreading at 6 s, +3.2% against -0.2% with its own). Not the default: it leaves a
    spread's upper layers dilute (docs/slump-notes.md, "The shift's speed"). Collective
    with "largest"."""
    u = np.where(shifted, speed, 0.0)
    if mode == "largest":
        u = np.where(shifted & ~free, dist.max(u, empty=0.0), u)
    # not capped: on a disordered periodic lattice shifted alone D = 0.4 h^2 orders the
    # particles and 0.6 h^2 pairs them (scripts/shift_stability.py), and the defaults
    # (A CFL = 0.4) may pass 0.4 where u^(n+1) outruns the step's CFL speed, but a cap
    # there moved Roussel & Coussot's resting core from 1.00 to 0.96 particles a dx^3
    return a * h * dt * u


def shift_direction(ps, dist, off, idx, r_ij, vol_a, gc, gc_h, free, movable, h, fluid_a):
    r"""The direction s_i of the particle shift dr_i = -D_i s_i (Lind et al. 2012; D_i
    of :func:`shift_reach`). Inside the fluid (no free surface, |grad C| h below half
    the detection threshold) s = grad C. On a free-surface particle grad C is mostly the surface
    itself, and shifting along it would push particles out through the surface or pack
    them against it: there s = (I - n n) grad C, only its part along the surface, with
    the surface normal n from the kernel average of grad C over the neighbours in the
    mix (``fluid_a`` over owned + ghost rows; the average keeps the surface's direction
    and drops the particle-scale disorder that the tangential part carries). Without
    it a layer one or two particles thick (all of it surface: a late slump spread) is
    never reordered and clumps."""
    s = np.zeros_like(gc)
    interior = movable & ~free & (gc_h < 0.5 * FREE_SURFACE_GRADIENT)
    s[interior] = gc[interior]
    # only the free-surface particles: shifted along a wall (the band where |grad C| is
    # large beside the plates of a sheared channel), the flow next to the wall is
    # disturbed enough to turn a fibre 4% off Jeffery's orbit (shear-fibre at 5 mm)
    near = movable & free
    if dist.count(int(near.sum())) == 0:
        return s
    gc_a = np.concatenate([gc, dist.refresh(gc)])
    # the fluid's surface: a wall's grad C, from its fluid neighbours alone, is not it
    normal = op.kernel_average(off, idx, r_ij, vol_a, gc_a, h, fluid_a, near)
    length = op.row_norms(normal)
    # a particle with no clear surface direction (a droplet) is left where it is
    near &= length * h > 0.1 * FREE_SURFACE_GRADIENT
    nh = normal[near] / length[near, None]
    g = gc[near]
    s[near] = g - (g * nh).sum(axis=1)[:, None] * nh
    return s


def _viscous_predictor(ps, dist, ph, dt, off, idx, r_ij, xa, vol_a, kind_a, v_a, eta_a, normal_a, depth_a,
                       beta_a, accel, x0, tm):
    """The implicit viscous step (module docstring, phase 3) under the acceleration
    ``accel`` (n x 3, m/s^2) of the unknown rows."""
    n = len(ps)
    unknown_a = kind_a != WALL
    mass = ps["m"]
    # the system (the solve holds the unknowns alone; a known row keeps its velocity),
    # its diagonal and the known walls' part of the right-hand side in one pass over the
    # pairs; no-slip walls by Morris's extrapolation, a slip wall (beta = -1) drops out
    system, diag, known = op.viscous_system(off, idx, r_ij, xa, vol_a, eta_a, ph.h, ph.laplacian_factor,
                                            ~unknown_a, normal_a, depth_a, ph.dx, beta_a, dt, mass, v_a,
                                            csr.numbering(unknown_a, n))
    unknown = unknown_a[:n]
    rhs = mass[:, None] * ps["v"]
    rhs[unknown] += dt * mass[unknown, None] * accel[unknown]
    rhs += known
    rows = np.flatnonzero(unknown)
    diag_u = diag[rows]
    out = np.empty((len(rows), 3))

    def matvec(u_all):
        csr.matvec3(*system, diag_u, u_all, out)
        return out.copy()

    precond = preconditioner(ph.preconditioner, dist, system, diag, unknown_a, ps["x"], ph.dx, 2.0 * ph.h,
                             k=3)
    tm.lap("viscous_assembly")
    res = dist.cg(matvec, rhs[rows], subset=unknown_a, precond=precond, x0=x0[rows],
                  rtol=ph.viscous_rtol, maxiter=ph.cg_maxiter)
    tm.lap("viscous_solve")
    tm.add_cg("viscous", res)
    if not res.converged:
        raise CGFailure("viscous", res.iterations, res.residual)
    v = ps["v"].copy()
    v[rows] = res.x
    return v, res


def surface_rows(free, w, gc_h, coupling, floor):
    r"""(w', robin): the weight w'_i of each free-surface row's p = 0 beyond the particle
    (added to its diagonal; op.surface_weights gives w) and which free-surface particles
    are unknowns with that row. The others, with w' = 0, are known, p = 0.

    With ``floor`` = 0: w' = w where w > 0 and the outward normal is clear (|grad C| h
    above half the detection threshold), else p = 0. With ``floor`` > 0 no particle
    with couplings (``coupling``, \sum_j c_ij) is set to p = 0:
    :math:`w'_i = \max(a_i \max(w_i, 0), f \sum_j c_{ij})`, with the normal's clarity
    a_i rising from 0 to 1 as |grad C| h goes from a quarter to half the detection
    threshold. w' is then continuous in the particles' positions while a particle stays
    on the free surface, and where a particle's surface direction is lost its row is
    :math:`(1 + f) p_i = \langle p_j \rangle_c`: it follows its neighbours."""
    if floor <= 0:
        robin = free & (w > 0) & (gc_h > 0.5 * FREE_SURFACE_GRADIENT)
        return np.where(robin, w, 0.0), robin
    clear = np.clip(gc_h / (0.25 * FREE_SURFACE_GRADIENT) - 1.0, 0.0, 1.0)
    w = np.where(free, np.maximum(clear * np.maximum(w, 0.0), floor * coupling), 0.0)
    return w, free & (w > 0)


def _pressure(ps, dist, ph, dt, off, idx, r_ij, xa, vol_a, kind_a, c, coupling, source, div, free, gc, gc_norm,
              tm):
    """The pressure Poisson equation (module docstring, phase 4) and its solve, from the
    weights ``c``, their row sums ``coupling`` and the walls' Neumann ``source`` of
    :func:`parsph.operators.pressure_sums`, the divergence ``div`` of the predicted
    velocity (with the density-invariant term) and |grad C| (``gc_norm``)."""
    n = len(ps)
    # Walls are not a conductor: with wall-wall couplings the pressure flux of the fluid
    # would leak through the wall and exit at the free surface beside it (the base
    # pressure then falls by the share of wall in the cross-section). A wall row couples
    # to the fluid only (the neighbour lists hold no pair of two walls) and carries the
    # Neumann condition of the projection (op.wall_pressure_source); the matrix stays
    # symmetric. A wall without fluid couplings has no row.
    wall_a = kind_a == WALL
    wall = wall_a[:n]
    lonely = wall & (coupling == 0.0)
    # a free-surface particle with a clear outward normal gets p = 0 at the surface half a
    # spacing beyond it (op.surface_weights); one without follows its neighbours
    # (surface_rows), and one without neighbours (a lone droplet) gets p = 0
    outward = -gc / np.where(gc_norm > 0, gc_norm, 1.0)[:, None]
    w_surf = np.zeros(n)
    if SURFACE_OFFSET > 0:
        # a free-surface particle below the top layer has its surface further up than
        # half a spacing: with p = 0 there, a spread two or three particles thick carries
        # only 0.7 of its weight by its free-surface particles' pressure (Mix 1's J-ring,
        # the ring from 220 to 300 mm, 17.5 s), and the rest by the plug's viscosity
        depth = np.full(n, SURFACE_OFFSET)
        if ph.surface_table:
            fill = op.surface_kernel_sum(off, idx, r_ij, xa, vol_a, ph.h, wall_a, outward, free)
            depth = surface_depth(fill / ph.lattice_density, ph.surface_table)
        w_surf = op.surface_weights(off, idx, xa, c, free, outward, depth * ph.dx)
    # not p = 0 where w falls to 0 or the normal blurs: in a late slump's thin layer that
    # jump swings a particle's pressure by 150 to 450 Pa in one step and drops the
    # particles above it in free fall for that step (the fastest particle of 51 of 66
    # steps from Mix 1's 20 s state sat beside such a swing; docs/performance-log.md)
    w_surf, robin = surface_rows(free, w_surf, gc_norm * ph.h, coupling, ph.surface_weight_floor)
    closed = dist.count(int(free.sum())) == 0

    def solve(unknown, x0):
        unknown_a = np.concatenate([unknown, dist.refresh(unknown.astype(np.int8)).astype(bool)])
        # (surface_rows leaves w_surf 0 off the surface rows)
        diag = op.assemble_diagonal(off, c, 1.0, np.where(unknown, w_surf, 1.0), unknown)
        # a surface row carries the boundary condition only: its divergence, over a
        # truncated support, is mostly the truncation (as with p = 0 on the particle)
        rhs = np.where(unknown & ~wall & ~robin, -ps["vol"] * div / dt, 0.0)
        rhs += np.where(unknown & wall, source, 0.0)
        if closed:
            # no Dirichlet row anywhere: the Laplacian's null space is the constant, so
            # make the right-hand side orthogonal to it (Neumann problem)
            rhs = np.where(unknown, rhs - dist.sum(rhs[unknown].sum()) / dist.count(int(unknown.sum())), 0.0)

        # the solve holds the unknowns alone; a known row has p = 0
        rows = np.flatnonzero(unknown)
        system = csr.compact(off, idx, c, 1.0, csr.numbering(unknown_a, n))
        diag_u = diag[rows]
        out = np.empty(len(rows))

        def matvec(p_all):
            csr.matvec(*system, diag_u, p_all, out)
            return out.copy()

        # a closed domain's E is singular (the constant): Jacobi
        precond = preconditioner("jacobi" if closed else ph.preconditioner, dist, system, diag, unknown_a,
                                 ps["x"], ph.dx, 2.0 * ph.h)
        tm.lap("pressure_assembly")
        res = dist.cg(matvec, rhs[rows], subset=unknown_a, precond=precond, x0=x0[rows],
                      rtol=ph.pressure_rtol, maxiter=ph.cg_maxiter)
        tm.lap("pressure_solve")
        tm.add_cg("pressure", res)
        if not res.converged:
            # a part of the system with no free surface is singular: name it (collective,
            # as the verdict is the same on every rank)
            pockets = "" if closed else describe_pockets(
                ungrounded(off, idx, unknown_a, robin, dist), ps["x"], ps["kind"], dist)
            raise CGFailure("pressure", res.iterations, res.residual, pockets)
        p = np.zeros(n)
        p[rows] = res.x
        if closed:
            p = np.where(unknown, p - dist.sum(p[unknown].sum()) / dist.count(int(unknown.sum())), 0.0)
        return p, res

    # A moving wall pushes but cannot pull: where the solve gives it suction, the mix
    # may leave it, so that wall gets p = 0 and the solve is repeated (a few passes of
    # this complementarity condition). Without it the lifted slump cone carries a skin
    # of the mix up with it. Fixed walls keep their rows: released, a base plate lets
    # the particles of a thin resting layer sink through it. A closed box (no free
    # surface) keeps its Neumann problem.
    unknown = (~free | robin) & ~lonely
    p, res = solve(unknown, ps["p"])
    iterations = res.iterations
    moving = wall & np.any(ps["v"] != 0.0, axis=1)
    for _ in range(0 if closed else DETACH_PASSES):
        pulling = unknown & moving & (p < 0.0)
        if dist.count(int(pulling.sum())) == 0:
            break
        unknown = unknown & ~pulling
        p, res = solve(unknown, p)
        iterations += res.iterations
    return p, dataclasses.replace(res, iterations=iterations)

r"""Short steel fibres as pairs of end particles held at the fibre length.

A fibre (Kulasegaram & Karihaloo 2013; Deeb et al. 2014) is two SPH particles of kind
``FIBRE_END`` that share a ``group`` id (the fibre id). They are moved by the flow like
the particles around them; after each step the constraint of :func:`hold_length`
restores their distance to L0 and removes their relative velocity along the fibre, so
that a fibre turns with the flow as a rigid rod of xi = 1 (Jeffery 1922 with an infinite
aspect ratio): in simple shear, cot(phi) = cot(phi0) + gdot t (REFERENCES.md).

An end particle takes the place of one matrix particle: it keeps that particle's volume
dx^3 and carries the matrix mass of it plus half the fibre's excess mass,

    m_end = rho_matrix dx^3 + (rho_steel - rho_matrix) V_f / 2,   V_f = pi d_f^2 L0 / 4,

so the two ends together carry the fibre's mass and the mixture's mass is conserved:
the design's rule, for a fluid whose density leaves the fibres' steel out. With
``fibres.end_mass = "matrix"`` an end keeps the mass of the particle it replaces: the
concrete cases' setting, whose particles all carry the mix density with its fibres'
steel (:mod:`parsph.mixes`), where the fibre is a rod moved by a homogeneous mix. The
design's ends are heavier than the matrix (Mix 2: 2,335 against 2,250 kg/m^3) and,
with the creeping spread yielded throughout, they sink at a rate set by the particle
spacing, where the matrix of a real mix would hold them (tau0 / (delta rho g d) is 1.8
for such an end in Mix 2 and 0.31 for a steel fibre of 0.55 mm, above the 0.048 at which
a yield-stress fluid holds a sphere, Beris et al. 1985); near the no-slip plate they then
fall behind, and the outer ring of the spread is short of fibres (docs/slump-notes.md,
"The mix settles").

The two ends of a fibre always live on one rank (the decomposition migrates a group by
its midpoint), so the constraint is local and a fibre split across a slab face behaves
exactly as on one rank.
"""
from __future__ import annotations

import numpy as np

from decomposition import Box
from decomposition.groups import group_members
from numba import njit

from . import operators as op
from .kinds import FIBRE_END, FLUID, WALL
from .neighbours import build_neighbours
from .compiled import use_compiled

#: an end is clear of the walls when no wall particle is nearer than this many spacings
WALL_CLEARANCE = 1.0
#: an end is inside the fluid when the fluid's kernel sum there, sum_j W(r_j, h = dx) dx^3
#: (1 in the bulk, 1/2 on a flat surface), is at least this: about 0.6 dx below a free
#: surface (a smooth measure; a count of neighbours jumps with the lattice offset)
INSIDE_FILL = 0.9
#: draws (of a midpoint and a direction) per fibre before the placement gives up (a
#: region too small for the fibres)
MAX_DRAWS_PER_FIBRE = 200
#: draws of a midpoint and a direction at one fluid particle before it is given up
DRAWS_PER_SITE = 64


class FibrePlacementError(ValueError):
    """The fibres asked for do not fit inside the fluid."""


def fibre_count(cfg, n_fluid: int) -> int:
    """The number of fibres: ``fibres.count`` when given, else round(Vf x n_fluid), the
    seed's rule (Deeb et al. 2014: 118 and 590 fibres for Vf = 0.5% and 2.5% of 23,581
    particles)."""
    if cfg.fibres.count > 0:
        return int(cfg.fibres.count)
    return int(np.floor(cfg.fibres.volume_fraction * n_fluid + 0.5))


def fibre_volume(cfg) -> float:
    """pi d_f^2 L0 / 4, m^3."""
    return np.pi * cfg.fibres.diameter_m ** 2 * cfg.fibres.length_m / 4.0


def simulated_volume_fraction(cfg, n_fibres: int, mix_volume_m3: float) -> float:
    """The share of the mix's volume that the simulated fibres make up,
    n_f pi d_f^2 L0 / 4 over the mix's volume (0 for no mix). The seed's count rule (or
    fibres.count) gives other counts than the mix's Vf: it is this share that a section's
    fibre count must be set against."""
    return n_fibres * fibre_volume(cfg) / mix_volume_m3 if mix_volume_m3 > 0 else 0.0


def end_mass(cfg, matrix_mass: np.ndarray, matrix_density: np.ndarray) -> np.ndarray:
    """The mass of an end particle that replaces a matrix particle (module docstring):
    with ``fibres.end_mass = "matrix"`` the matrix particle's own."""
    if cfg.fibres.end_mass == "matrix":
        return matrix_mass
    return matrix_mass + 0.5 * (cfg.fibres.density_kg_m3 - matrix_density) * fibre_volume(cfg)


def random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """n unit vectors uniform on the sphere (normalised Gaussian triples: isotropic,
    not biased to the lattice axes)."""
    p = rng.standard_normal((n, 3))
    return p / np.linalg.norm(p, axis=1)[:, None]


def _periodic_images(x: np.ndarray, box: Box | None, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """``x`` with the images of the particles within ``reach`` of a periodic face, and
    the index of the particle each row is (an image of)."""
    index = np.arange(len(x))
    if box is None:
        return x, index
    for axis, periodic in enumerate(box.periodic):
        if not periodic:
            continue
        span = box.hi[axis] - box.lo[axis]
        lo = x[:, axis] < box.lo[axis] + reach
        hi = x[:, axis] > box.hi[axis] - reach
        up, down = x[lo].copy(), x[hi].copy()
        up[:, axis] += span
        down[:, axis] -= span
        x = np.concatenate([x, up, down])
        index = np.concatenate([index, index[lo], index[hi]])
    return x, index


def _end_search(ends: np.ndarray, x: np.ndarray, fluid: np.ndarray, wall: np.ndarray,
                dx: float, box: Box | None):
    """The particles of ``x`` (and their periodic images across the faces of ``box``)
    within 2 dx of each candidate end, one neighbour search for all: for every pair its
    end (row), particle (index into ``x``) and distance, and for each end whether it may
    hold a fibre end: inside the fluid (its kernel sum at least ``INSIDE_FILL``) and no
    wall particle within ``WALL_CLEARANCE`` dx."""
    xi, image_of = _periodic_images(x, box, 2.0 * dx)
    pts = np.ascontiguousarray(np.concatenate([ends, xi]))
    off, idx, r = build_neighbours(pts, 2.0 * dx, len(ends))
    # the fluid's kernel sum at each end: the ends themselves weigh nothing
    weight = np.concatenate([np.zeros(len(ends)), np.where(fluid[image_of], dx ** 3, 0.0)])
    fill = op.kernel_density(off, idx, r, weight, dx)
    row = np.repeat(np.arange(len(ends)), np.diff(off))
    # each row in ascending index (the search gives cell order): ties in distance
    # among the nearest particles (a lattice has many) are then broken by index, not
    # by the search's grid
    order = np.lexsort((idx, row))
    row, idx, r = row[order], idx[order], r[order]
    keep = idx >= len(ends)
    row, j, d = row[keep], image_of[idx[keep] - len(ends)], r[keep]
    blocked = np.bincount(row, weights=wall[j] & (d < WALL_CLEARANCE * dx), minlength=len(ends)) > 0
    return row, j, d, (fill >= INSIDE_FILL) & ~blocked


def _end_sites(ends: np.ndarray, x: np.ndarray, fluid: np.ndarray, wall: np.ndarray,
               dx: float, box: Box | None) -> tuple[np.ndarray, list]:
    """For each candidate end: whether it may hold a fibre end (:func:`_end_search`),
    and its fluid particles within one spacing, nearest first."""
    row, j, d, ok = _end_search(ends, x, fluid, wall, dx, box)
    close = fluid[j] & (d < dx)
    row, j, d = row[close], j[close], d[close]
    order = np.lexsort((d, row))
    row, j = row[order], j[order]
    bounds = np.searchsorted(row, np.arange(len(ends) + 1))
    return ok, [j[bounds[i]:bounds[i + 1]] for i in range(len(ends))]


def _fitting_fibres(base: np.ndarray, rng: np.random.Generator, x: np.ndarray, fluid: np.ndarray,
                    wall: np.ndarray, dx: float, length: float, box: Box | None):
    """For each fluid particle position of ``base``, a fibre that fits there: a midpoint
    uniform in the particle's cell (dx wide, about it) and a direction uniform on the
    sphere, such that both ends at mid -+ L0/2 p may hold a fibre end
    (:func:`_end_search`). Both are drawn again for every particle still without a
    fibre, up to ``DRAWS_PER_SITE`` rounds; one where none fitted gets NaN.
    Redrawing at the same particle rather than at another keeps the fibres'
    concentration uniform up to a wall or the free surface, where they lie along it (the
    wall effect); redrawing elsewhere left a cone's outer third without fibres.
    Returns (midpoints, directions, the number of draws made)."""
    mid = np.full((len(base), 3), np.nan)
    p = np.full((len(base), 3), np.nan)
    todo = np.arange(len(base))
    draws = 0
    for _ in range(DRAWS_PER_SITE):
        if len(todo) == 0:
            break
        m = base[todo] + (rng.random((len(todo), 3)) - 0.5) * dx
        q = random_directions(rng, len(todo))
        draws += len(todo)
        ends = np.concatenate([m - 0.5 * length * q, m + 0.5 * length * q])
        ok = _end_search(ends, x, fluid, wall, dx, box)[3]
        fit = ok[:len(todo)] & ok[len(todo):]
        mid[todo[fit]], p[todo[fit]] = m[fit], q[fit]
        todo = todo[~fit]
    return mid, p, draws


def _check_wrap(length: float, box: Box | None, directions: np.ndarray | None) -> None:
    """A fibre must span less than half of every periodic extent: its ends are found
    from each other by the minimum image. Random directions can point anywhere; given
    ones need it along their own extent only."""
    if box is None:
        return
    for axis, periodic in enumerate(box.periodic):
        span = box.hi[axis] - box.lo[axis]
        if directions is None:
            reach = length
        else:
            p = directions / np.linalg.norm(directions, axis=1)[:, None]
            reach = float(np.abs(length * p[:, axis]).max(initial=0.0))
        if periodic and not reach < 0.5 * span:
            raise FibrePlacementError(
                f"fibres.length_m = {length} m: a fibre {'in any direction ' if directions is None else ''}"
                f"spans {reach:.4g} m along {'xyz'[axis]}, not less than half the periodic extent "
                f"{span:.4g} m there (its two ends would be ambiguous across the wrap); make the "
                f"domain longer along {'xyz'[axis]} or the fibres shorter")


def place_fibres(fields: dict, cfg, count: int, rng: np.random.Generator, box: Box | None = None,
                 midpoints: np.ndarray | None = None,
                 directions: np.ndarray | None = None) -> dict:
    """Turn pairs of fluid particles of a case's global ``fields`` into fibres.

    Each fibre gets a midpoint (uniform over the fluid: a random fluid particle's cell,
    jittered uniformly within it) and a direction (uniform on the sphere), both drawn
    again at the same particle until they fit (:func:`_fitting_fibres`), unless the
    caller gives them; its ends at midpoint -+ L0/2 p must each lie inside the fluid (the
    fluid's kernel sum there at least ``INSIDE_FILL``) and have no wall particle within
    ``WALL_CLEARANCE`` spacings, and no end placed before may lie within half a spacing.
    The nearest free fluid particle to each end becomes the
    end particle, moved exactly onto the end. Random draws are repeated (up to
    ``MAX_DRAWS_PER_FIBRE`` per fibre) until every fibre fits; given midpoints and
    directions must fit as they are. The draws come in batches, in order, so the result
    depends on the seed alone.

    ``box`` gives the periodic axes (the fluid continues across them).

    Returns new fields with ``group`` (fibre id 0..count-1, -1 elsewhere), ``kind``
    ``FIBRE_END`` on the ends, and the end masses of :func:`end_mass`. Fields that hold
    fibres already keep them: the new fibres take the next ids, keep clear of the old
    ends by half a spacing too, and only the new ends get the end mass.
    """
    x = fields["x"].copy()
    kind = fields["kind"].copy()
    m = fields["m"].copy()
    group = fields.get("group", np.full(len(x), -1, np.int64)).copy()
    if count == 0:
        return {**fields, "group": group}
    dx, L0 = cfg.spacing_m, cfg.fibres.length_m
    fluid = kind == FLUID
    wall = kind == WALL
    fluid_idx = np.flatnonzero(fluid)
    if len(fluid_idx) < 2 * count:
        raise FibrePlacementError(f"{count} fibres need {2 * count} fluid particles as ends; "
                                  f"the case has {len(fluid_idx)}")
    given = midpoints is not None
    _check_wrap(L0, box, None if not given else np.asarray(directions, float).reshape(count, 3))
    existing = kind == FIBRE_END
    first = int(group.max()) + 1 if np.any(group >= 0) else 0
    taken = existing.copy()
    placed, draws = 0, 0
    while placed < count:
        if given:
            mid = np.asarray(midpoints, float).reshape(count, 3)
            p = np.asarray(directions, float).reshape(count, 3)
            p = p / np.linalg.norm(p, axis=1)[:, None]
        else:
            if draws >= MAX_DRAWS_PER_FIBRE * count:
                raise FibrePlacementError(
                    f"could place only {placed} of {count} fibres of length {L0} m inside the fluid "
                    f"clear of the walls after {draws} random draws: the fluid region is too "
                    f"small or too thin for fibres.length_m = {L0} m")
            batch = max(2 * (count - placed), 16)
            mid, p, n_draws = _fitting_fibres(x[rng.choice(fluid_idx, batch)], rng, x, fluid, wall,
                                              dx, L0, box)
            draws += n_draws
            fits = ~np.isnan(p[:, 0])
            if not fits.any():
                continue
            mid, p = mid[fits], p[fits]
        ends = np.concatenate([mid - 0.5 * L0 * p, mid + 0.5 * L0 * p])
        ok, near = _end_sites(ends, x, fluid, wall, dx, box)
        k = len(mid)
        for f in range(k):
            if placed == count:
                break
            site = []
            for e in (f, f + k):
                free = near[e][~taken[near[e]]] if ok[e] else near[e][:0]
                site.append(free[0] if len(free) else -1)
            if min(site) >= 0 and taken.any():
                # not on top of an end placed before (the sites are lattice particles,
                # but the ends moved onto exact positions)
                sep = ends[[f, f + k], None, :] - x[taken][None]
                if box is not None:
                    sep = box.minimum_image(sep.reshape(-1, 3))
                gap = np.sqrt((sep ** 2).sum(-1)).min()
                if gap < 0.5 * dx:
                    site = [-1, -1]
            if min(site) < 0 or site[0] == site[1]:
                if given:
                    raise FibrePlacementError(
                        f"fibre {f} at midpoint {mid[f].tolist()} m along {p[f].tolist()} does not "
                        f"fit inside the fluid clear of the walls")
                continue
            x[site] = ends[[f, f + k]]
            taken[site] = True
            kind[site] = FIBRE_END
            group[site] = first + placed
            placed += 1
    ends = np.flatnonzero(taken & ~existing)
    m[ends] = end_mass(cfg, m[ends], fields["rho"][ends])
    rho = fields["rho"].copy()
    rho[ends] = m[ends] / fields["vol"][ends]
    return {**fields, "x": x, "kind": kind, "m": m, "rho": rho, "group": group}


def fibre_pairs(groups: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The local fibres: ``(fibre ids, end A, end B)`` with A and B local indices, A the
    end with the lower particle id (so a fibre's direction does not depend on the order
    of the particles on a rank)."""
    labels, offsets, members = group_members(groups)
    if np.any(np.diff(offsets) != 2):
        bad = labels[np.diff(offsets) != 2][:5]
        raise RuntimeError(f"fibres {bad.tolist()} do not have exactly two ends on this rank")
    a, b = members[offsets[:-1]], members[offsets[:-1] + 1]
    swap = ids[a] > ids[b]
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    return labels, a, b


def hold_length(x: np.ndarray, v: np.ndarray, groups: np.ndarray, ids: np.ndarray,
                length: float, box: Box, pinned: np.ndarray | None = None) -> float:
    r"""Restore every local fibre to the length L0, in place; returns the largest
    |L - L0| / L0 before the correction (0 with no fibres).

    With p = (x_B - x_A) / |x_B - x_A| (minimum image on periodic axes), the shortfall
    delta = L0 - L and the relative velocity along the fibre w = (v_B - v_A) . p,

        x_A <- x_A - w_A delta p,   x_B <- x_B + w_B delta p,
        v_A <- v_A + w_A w p,       v_B <- v_B - w_B w p,     w_A + w_B = 1,

    which leaves the ends no relative velocity along the fibre. Unpinned, w_A = w_B = 1/2:
    the midpoint is kept and the fibre's momentum conserved (equal end masses). An end in
    ``pinned`` (per particle; an end resting on a wall, :func:`hold_off_walls`) takes no
    share when its partner is free (w = 0): the wall, not the end, takes the correction,
    as a rod pressed against a plate turns about its point of contact. Split equally
    would push a pinned end into the wall by half of every correction: on Mix 2's slump
    one end sank 40 mm through the 18 mm plate in 15 s of a fibre turning by the flow.
    """
    _, a, b = fibre_pairs(groups, ids)
    if len(a) == 0:
        return 0.0
    d = box.minimum_image(x[b] - x[a])
    L = np.linalg.norm(d, axis=1)
    p = d / L[:, None]
    w_a = np.full(len(a), 0.5)
    if pinned is not None:
        pa, pb = pinned[a], pinned[b]
        w_a[pa & ~pb] = 0.0
        w_a[pb & ~pa] = 1.0
    w_b = 1.0 - w_a
    short = (length - L)[:, None] * p
    x[a] -= w_a[:, None] * short
    x[b] += w_b[:, None] * short
    dv = ((v[b] - v[a]) * p).sum(axis=1)[:, None] * p
    v[a] += w_a[:, None] * dv
    v[b] -= w_b[:, None] * dv
    return float(np.abs(L / length - 1.0).max())


def keep_off_walls(x: np.ndarray, v: np.ndarray, rows: np.ndarray, offsets: np.ndarray,
                   indices: np.ndarray, distances: np.ndarray, dx: float, dt: float,
                   is_wall: np.ndarray, wall_x: np.ndarray, wall_v: np.ndarray,
                   wall_normal: np.ndarray, wall_depth: np.ndarray) -> np.ndarray:
    r"""Keep fibre ends out of the walls, in place; returns a bool per end: those that
    were inside a wall and now rest on it.

    ``x``, ``v`` are the ends' positions and velocities and ``rows`` their rows in the
    neighbour lists (``offsets``, ``indices``, ``distances``), whose neighbours index
    ``is_wall`` and the walls' ``wall_x`` (their positions at the start of the step, so
    at ``wall_x + dt wall_v`` at its end), ``wall_v``, ``wall_normal`` (into the fluid)
    and ``wall_depth`` (below the surface).
    An end is inside a wall when it lies in the cube of edge ``dx`` about one of its wall
    neighbours (the wall's lattice cell: the cells of a lattice-built wall fill its
    body). It is then put on the surface of its nearest wall neighbour j, the plane
    through x_j + d_j n_j with j's normal n_j into the fluid, when it is below it
    (gap s = (x_i - x_j) . n_j - d_j < 0), and loses its velocity into the wall
    relative to the wall's:

        x_i <- x_i - s n_j,   v_i <- v_i - min((v_i - v_j) . n_j, 0) n_j.

    A fibre end is a point of the rod, so a steel fibre touching a plate has it on the
    surface. The wall's pressure keeps the matrix particles out but does not hold an end
    against the length constraint, which pushes it into the wall whenever the rod turns
    against it (:func:`hold_length`). The cell test keeps the plane test to the wall's
    body: an end that has flowed out under the rim of the rising slump cone is behind
    the plane of the rim's particles (their normals point to the axis) but below their
    cells, and stays where it is. The nearest particle's plane is exact on a flat wall
    and the tangent plane at the nearest point of a curved one (a J-ring bar); at an
    inside corner of a box it may be a corner particle's, which lies outside the box and
    lets an end nearer the corner.
    """
    pinned = np.zeros(len(rows), bool)
    _keep_off_walls(x, v, rows, offsets, indices, distances, 0.5 * dx, dt, is_wall, wall_x, wall_v,
                    wall_normal, wall_depth, pinned)
    return pinned


@njit(cache=True)
def _keep_off_walls(x, v, rows, offsets, indices, distances, half_cell, dt, is_wall, wall_x, wall_v,
                    wall_normal, wall_depth, pinned):
    for e in range(len(rows)):
        i = rows[e]
        j = -1
        nearest = np.inf
        inside = False
        for k in range(offsets[i], offsets[i + 1]):
            w = indices[k]
            if not is_wall[w]:
                continue
            if distances[k] < nearest:
                nearest = distances[k]
                j = w
            if (abs(x[e, 0] - wall_x[w, 0] - dt * wall_v[w, 0]) <= half_cell
                    and abs(x[e, 1] - wall_x[w, 1] - dt * wall_v[w, 1]) <= half_cell
                    and abs(x[e, 2] - wall_x[w, 2] - dt * wall_v[w, 2]) <= half_cell):
                inside = True
        if not inside:
            continue
        gap = -wall_depth[j]
        into = 0.0
        for c in range(3):
            gap += (x[e, c] - wall_x[j, c] - dt * wall_v[j, c]) * wall_normal[j, c]
            into += (v[e, c] - wall_v[j, c]) * wall_normal[j, c]
        if gap < 0.0:
            into = min(into, 0.0)
            for c in range(3):
                x[e, c] -= gap * wall_normal[j, c]
                v[e, c] -= into * wall_normal[j, c]
            pinned[e] = True


def hold_off_walls(x: np.ndarray, v: np.ndarray, ends: np.ndarray, groups: np.ndarray,
                   ids: np.ndarray, length: float, box: Box, neighbours: tuple, dx: float,
                   dt: float, walls: tuple) -> float:
    """Restore the fibres of the ends ``ends`` (rows of ``x``, ``v``) to their length with
    no end left in a wall, in place; returns the largest |L - L0| / L0 before the
    correction.

    The ends that the step took into a wall are put back on it (:func:`keep_off_walls`
    with ``neighbours`` = (offsets, indices, distances), the walls' lattice spacing ``dx``,
    the step ``dt`` and ``walls`` = (is_wall, wall_x, wall_v, wall_normal, wall_depth),
    the walls' positions those at the start of the step); so are those
    that the symmetric correction would push in, found on a trial copy. Both kinds are
    pinned in the correction (:func:`hold_length`): a rod standing on a plate turns
    about its point of contact.
    """
    if len(ends) == 0:
        return 0.0
    xe, ve, ge, ie = x[ends], v[ends], groups[ends], ids[ends]
    pinned = keep_off_walls(xe, ve, ends, *neighbours, dx, dt, *walls)
    xt, vt = xe.copy(), ve.copy()
    stretch = hold_length(xt, vt, ge, ie, length, box, pinned)
    pushed = keep_off_walls(xt, vt, ends, *neighbours, dx, dt, *walls)
    if pushed.any():
        # the trial stands where nothing was pushed in; else again from the step's state
        hold_length(xe, ve, ge, ie, length, box, pinned | pushed)
        xt, vt = xe, ve
    x[ends], v[ends] = xt, vt
    return stretch


def length_errors(x: np.ndarray, groups: np.ndarray, ids: np.ndarray, length: float,
                  box: Box) -> tuple[np.ndarray, np.ndarray]:
    """The local fibres' ids and their |L - L0| / L0 (minimum image on periodic axes)."""
    labels, a, b = fibre_pairs(groups, ids)
    L = np.linalg.norm(box.minimum_image(x[b] - x[a]), axis=1)
    return labels, np.abs(L / length - 1.0)


def length_error(x: np.ndarray, groups: np.ndarray, ids: np.ndarray, length: float, box: Box) -> float:
    """The largest |L - L0| / L0 over the local fibres (0 with none)."""
    _, err = length_errors(x, groups, ids, length, box)
    return float(err.max()) if len(err) else 0.0


def directions(x: np.ndarray, groups: np.ndarray, ids: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """The local fibres' ids and unit directions p = (x_B - x_A)/|x_B - x_A| (A the end
    with the lower particle id)."""
    labels, a, b = fibre_pairs(groups, ids)
    d = box.minimum_image(x[b] - x[a])
    return labels, d / np.linalg.norm(d, axis=1)[:, None]


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())

"""The cost model of docs/scaling.md: fitted to the slump benchmark's figures
(bench-results/slump.json of ``scripts/bench slump``), checked against its runs on more
ranks than cores, and projected to clusters.

usage: python scripts/scaling_model.py [bench-results/slump.json]
       (docs/slump-bench-2026-12-15.json holds the runs docs/scaling.md quotes)

Per step, for N particles on P ranks, n = N/P owned by each:

    T = T_work + T_halo + T_reduce + T_coarse

- T_work = k * n * (a(n) + I_p(N) b_p(n) + I_v(N) b_v(n)) * (1 + kappa g/n): the
  per-particle cost of everything but the CG iterations, a, and of one pressure and one
  viscous iteration, b_p and b_v, each measured at three sizes n and interpolated in
  log n (they grow with n: the particles are in creation order, so a larger set misses
  the cache more); I_p and I_v, the CG iterations per step, fitted as c N^e; g ghosts per
  rank, which join the neighbour search and the assembly at kappa of an owned
  particle's cost; k = max(1, P / cores) when ranks share cores (this machine).
- T_halo = m (alpha + ...) + g B_g / beta: m messages per step (two neighbours per
  exchange for slabs, 26 for boxes; one exchange for the ghost fields, one per CG
  iteration, HALO_OTHER more), B_g bytes per ghost per step.
- T_reduce = (2 (I_p + I_v) + REDUCE_OTHER) alpha_r ceil(log2 P): two fused
  reductions per CG iteration.
- T_coarse = SOLVES (t_lu(nc) + nc 27 8 B / beta + alpha_r log2 P): E summed over the
  ranks and factored on every rank, once per solve (replicated work: it does not shrink
  with P).
- More ranks than cores (this machine only): every synchronisation (a reduction or a
  halo exchange) waits for a descheduled rank, t_wait each; t_wait is fitted to the
  3-rank run and checked on the 4-rank run.

Ghosts: slabs along x of a cube of N particles hold g = 2 L N^(2/3) (L = 2h/dx = 2.6
layers each side), and stop serving once a slab is thinner than its halo (N^(1/3)/P < L);
cubic boxes hold g = (n^(1/3) + 2L)^3 - n.
"""
from __future__ import annotations

import functools
import json
import math
import sys

import numpy as np

#: halo layers each side: the kernel support 2h over the spacing (h = 1.3 dx)
LAYERS = 2.6
#: bytes per ghost: the ghost fields of a step (x, v, vol, rho, m, kind, eta,
#: wall_normal, wall_depth, wall_slip) and the step's other refreshes (grad C, eta, v*,
#: p, unknown flags), besides 8 B per pressure and 24 B per viscous iteration
GHOST_FIELDS_B = 129
OTHER_REFRESH_B = 72
HALO_OTHER = 6
#: reductions per step besides the CG iterations (counts, maxima, health Allgather, ...)
REDUCE_OTHER = 20
#: CG solves per step (pressure and viscous), each with a coarse space of nc unknowns
SOLVES = 2
COARSE_MAX = 3000
#: the ghosts' share of an owned particle's cost (neighbour search and pair sums)
KAPPA = 0.5
#: the size the iteration counts are fitted about
N_REF = 1e5

#: networks: alpha (s per message), beta (bytes/s), alpha_r (s per reduction stage)
NETWORKS = {
    "this machine (shared memory, MPICH)": (1.0e-6, 3.0e9, 1.0e-6),
    "cluster (InfiniBand HDR class)": (2.0e-6, 1.0e10, 3.0e-6),
}


def t_lu(nc: float) -> float:
    """The sparse LU of the coarse matrix E, s: 10 ms at nc = 1581, 108 ms at 4848
    (parsph/preconditioner.py), ~ nc^2."""
    return 0.010 * (nc / 1581.0) ** 2


@functools.lru_cache(maxsize=None)
def _slump_active(spacing_m: float) -> tuple[np.ndarray, float]:
    """The x of the slump's particles that take part in its first step (the mix, and
    the walls within a kernel support of it), and the support, m (built once a spacing)."""
    from parsph.cases import BUILDERS
    from parsph.config import load_config
    from parsph.kinds import WALL

    cfg = load_config("slump-mix1", [f"spacing_m={spacing_m}"])
    _, fields = BUILDERS["slump-mix1"].setup(cfg)
    x, kind = fields["x"], fields["kind"]
    support = 2.0 * cfg.h_over_dx * spacing_m
    mix = x[kind != WALL]
    lo, hi = mix.min(axis=0) - support, mix.max(axis=0) + support
    return x[np.all((x >= lo) & (x <= hi), axis=1), 0], support


def slump_ghosts(spacing_m: float, P: int) -> float:
    """Ghosts per rank of the slump's first step on P slabs along x: the particles that
    take part in the step cut into P slabs of equal count, each rank's ghosts those
    within the support beyond its faces. (The slump's cut faces are much smaller than a
    cube's of the same count.)"""
    active, support = _slump_active(spacing_m)
    cuts = np.quantile(active, np.arange(1, P) / P)
    ghosts = sum(((active > c - support) & (active < c + support)).sum() for c in cuts)
    return float(ghosts) / P


def load(path: str) -> list[dict]:
    return [json.loads(line) for line in open(path) if line.strip()]


def best_runs(rows: list[dict]) -> dict:
    """The fastest run of each (label, ranks): a shared machine only slows a run down."""
    best: dict = {}
    for r in rows:
        if r.get("label") in ("compile-cold", "compile-warm") or "phase_s_per_step" not in r:
            continue
        key = (r["label"], r["ranks"])
        if key not in best or r["wall_per_step_s"] < best[key]["wall_per_step_s"]:
            best[key] = r
    return best


class Model:
    def __init__(self, rows: list[dict]):
        best = best_runs(rows)
        # the per-particle costs from the 1-rank runs (no halo, no reductions), and from
        # the largest case, which only runs on 2 ranks (its halo is 1% of the step); the
        # other 2-rank runs are left to check the model
        largest = max(r["particles"] for r in best.values())
        pts = []
        for (label, ranks), r in best.items():
            if not (ranks == 1 or (ranks == 2 and r["particles"] == largest)):
                continue
            n = r["particles"] / ranks
            ph, cg = r["phase_s_per_step"], r["cg"]
            solve_p, solve_v = ph["pressure_solve"], ph["viscous_solve"]
            it_p = cg["pressure"]["iterations_per_step_mean"]
            it_v = cg["viscous"]["iterations_per_step_mean"]
            rest = r["wall_per_step_s"] - solve_p - solve_v
            pts.append((n, rest / n, solve_p / (n * it_p), solve_v / (n * it_v),
                        r["particles"], it_p, it_v, label, ranks))
        pts.sort()
        self.points = pts
        self.log_n = np.log([p[0] for p in pts])
        self.a = np.array([p[1] for p in pts])
        self.bp = np.array([p[2] for p in pts])
        self.bv = np.array([p[3] for p in pts])
        # iterations per step against the total size
        sizes = {}
        for (label, ranks), r in best.items():
            sizes[r["particles"]] = (r["cg"]["pressure"]["iterations_per_step_mean"],
                                     r["cg"]["viscous"]["iterations_per_step_mean"])
        N = np.array(sorted(sizes))
        ip = np.array([sizes[k][0] for k in N])
        iv = np.array([sizes[k][1] for k in N])
        # in log(N / N_REF), which keeps the fit well conditioned
        self.ip_fit = np.polyfit(np.log(N / N_REF), np.log(ip), 1)
        self.iv_fit = np.polyfit(np.log(N / N_REF), np.log(iv), 1)
        self.t_wait = 0.0

    def per_particle(self, n: float) -> tuple[float, float, float]:
        x = math.log(n)
        return tuple(float(np.interp(x, self.log_n, c)) for c in (self.a, self.bp, self.bv))

    def iterations(self, N: float) -> tuple[float, float]:
        return (math.exp(np.polyval(self.ip_fit, math.log(N / N_REF))),
                math.exp(np.polyval(self.iv_fit, math.log(N / N_REF))))

    @staticmethod
    def power_law(fit) -> str:
        """c N^e of a fit in log(N / N_REF)."""
        e, b = fit
        return f"{math.exp(b) / N_REF ** e:.3g} N^{e:.3f}"

    def step(self, N: float, P: int, net, cores: int | None = None, boxes: bool = False,
             ghosts: float | None = None) -> dict:
        """Seconds per step by part, for N particles on P ranks (``cores`` shared by the
        ranks, default one each); slabs, or cubic boxes with ``boxes``; ``ghosts`` per
        rank when known (else those of a cube)."""
        alpha, beta, alpha_r = net
        n = N / P
        ip, iv = self.iterations(N)
        a, bp, bv = self.per_particle(n)
        side = N ** (1 / 3)
        if P == 1:
            g, neighbours, thin = 0.0, 0, False
        elif boxes:
            g = (n ** (1 / 3) + 2 * LAYERS) ** 3 - n
            neighbours, thin = 26, n ** (1 / 3) < LAYERS
        else:
            g = 2 * LAYERS * side ** 2
            neighbours, thin = 2, side / P < LAYERS
        if ghosts is not None:
            g = ghosts
        k = max(1.0, P / cores) if cores else 1.0
        oversubscribed = bool(cores) and P > cores
        work = k * n * (a + ip * bp + iv * bv) * (1 + KAPPA * g / n)
        messages = neighbours * (1 + ip + iv + HALO_OTHER)
        halo = messages * alpha + g * (GHOST_FIELDS_B + OTHER_REFRESH_B + 8 * ip + 24 * iv) / beta
        stages = math.ceil(math.log2(P)) if P > 1 else 0
        reduce = (2 * (ip + iv) + REDUCE_OTHER) * alpha_r * stages
        nc = min(COARSE_MAX, N / 27.0)
        coarse = SOLVES * (t_lu(nc) + (nc * 27 * 8 / beta + alpha_r * stages if P > 1 else 0.0))
        syncs = (2 * (ip + iv) + REDUCE_OTHER) + (1 + ip + iv + HALO_OTHER)
        wait = syncs * self.t_wait if oversubscribed else 0.0
        total = work + halo + reduce + coarse + wait
        return {"total": total, "work": work, "halo": halo, "reduce": reduce, "coarse": coarse,
                "wait": wait, "syncs": syncs, "ghost_share": g / n, "thin": thin, "ip": ip, "iv": iv}

    def fit_wait(self, rows: list[dict], cores: int, net) -> None:
        """t_wait from the best run on cores + 1 ranks (the first oversubscribed count)."""
        self.t_wait = 0.0
        runs = [r for (label, ranks), r in best_runs(rows).items() if ranks == cores + 1]
        if not runs:
            return
        r = min(runs, key=lambda r: r["particles"])
        g = slump_ghosts(r["spacing_m"], r["ranks"])
        d = self.step(r["particles"], r["ranks"], net, cores=cores, ghosts=g)
        self.t_wait = max(r["wall_per_step_s"] - d["total"], 0.0) / d["syncs"]


def main() -> None:
    path = sys.argv[1] if len(sys.argv) > 1 else "bench-results/slump.json"
    rows = load(path)
    m = Model(rows)
    print("# fitted per-particle costs (s per particle-step; per iteration for b_p, b_v)")
    print("| local particles n | from | a | b_p | b_v |")
    print("|---|---|---|---|---|")
    for p in m.points:
        print(f"| {p[0]:.3g} | {p[7]} on {p[8]} | {p[1]:.3g} | {p[2]:.3g} | {p[3]:.3g} |")
    print(f"\nCG iterations per step: pressure {m.power_law(m.ip_fit)}, "
          f"viscous {m.power_law(m.iv_fit)}")

    here = NETWORKS["this machine (shared memory, MPICH)"]
    m.fit_wait(rows, 2, here)
    print(f"\nwaiting per synchronisation with more ranks than cores: {1e3 * m.t_wait:.1f} ms "
          f"(fitted to the 3-rank run)")
    print("\n# check: every run of the benchmark, measured against the model (2 cores)")
    print("| case | particles | ranks | ghosts per rank | measured s/step (best of runs) | model s/step | model / measured |")
    print("|---|---|---|---|---|---|---|")
    for (label, ranks), r in sorted(best_runs(rows).items(), key=lambda kv: (kv[1]["particles"], kv[0][1])):
        g = slump_ghosts(r["spacing_m"], ranks) if ranks > 1 and r["particles"] < 5e5 else None
        t = m.step(r["particles"], ranks, here, cores=2, ghosts=g)["total"]
        gs = "0" if ranks == 1 else (f"{g:.0f}" if g is not None else "(a cube's)")
        print(f"| {label} | {r['particles']} | {ranks} | {gs} | {r['wall_per_step_s']:.3f} | {t:.3f} | "
              f"{t / r['wall_per_step_s']:.2f} |")

    for name, net in NETWORKS.items():
        if name.startswith("this"):
            continue
        print(f"\n# projection, {name}: s per step; ghosts per owned particle; the shares of "
              f"the step in the halo, the reductions and the coarse solve; the owned "
              f"particles' work as a share of the step (the parallel efficiency at this "
              f"local size). Slabs | cubic boxes; * = a subdomain thinner than its halo")
        print("| particles | ranks | slabs s/step | ghosts/owned | halo | reduce | coarse | work share | boxes s/step | ghosts/owned | work share |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for N in (1e6, 1e7, 1e8):
            for P in (8, 64, 1024):
                s, b = m.step(N, P, net), m.step(N, P, net, boxes=True)

                def share(d, key):
                    return f"{100 * d[key] / d['total']:.0f}%"

                def own(d):
                    return 100 * (d["work"] / (1 + KAPPA * d["ghost_share"])) / d["total"]
                print(f"| {N:.0e} | {P} | {s['total']:.3g}{'*' if s['thin'] else ''} | "
                      f"{s['ghost_share']:.2f} | {share(s, 'halo')} | {share(s, 'reduce')} | "
                      f"{share(s, 'coarse')} | {own(s):.0f}% | {b['total']:.3g}{'*' if b['thin'] else ''} | "
                      f"{b['ghost_share']:.2f} | {own(b):.0f}% |")


if __name__ == "__main__":
    main()

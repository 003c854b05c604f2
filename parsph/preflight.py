"""Checks before a run starts, on what the configuration alone cannot judge: the rank
count, the memory and the disk the run will need, fibres the fluid can hold, the run
directory, and the files a restart reads.

Every check runs on rank 0 and its verdict is broadcast, so that all ranks stop
together with the same message (:func:`agree`); each raises a :class:`ConfigError`
whose one-line message names the key or option, its value and what is allowed. The
sizes come from the case's :func:`estimate` (its particle counts, without building the
particles) and from figures measured on real runs (the constants below).

- **Ranks.** The decomposition itself takes any rank count (an empty slab, or a slab
  thinner than the halo, is an ordinary case), but a rank with less than one particle
  layer of the fluid along the cut axis, or fewer than :data:`MIN_FLUID_PER_RANK` fluid
  particles, does no useful work: its halo outweighs what it owns.
- **Memory.** About :data:`MEMORY_BYTES_PER_PARTICLE` per particle on one rank, and
  every other rank builds the whole initial particle set once
  (:data:`BUILD_BYTES_PER_PARTICLE` each): a run that needs more than the machine's
  physical memory is refused (a spacing in mm given as m, a geometry in mm).
- **Disk.** The planned snapshots (:func:`planned_snapshots`) of
  :data:`SNAPSHOT_BYTES_PER_PARTICLE` each, the checkpoint and the one being written
  beside it, the final state and the XDMF series (:func:`planned_output_bytes`),
  against the free space of the run directory's file system.
- **Run directory.** One that holds an earlier run (:data:`RUN_MARKERS`) is not
  overwritten unless asked (``--overwrite``, which removes the earlier run's outputs,
  :data:`RUN_OUTPUTS`, and nothing else); an empty one, or one holding other files, is
  used as it is. The directory (or the nearest existing parent) must be writable.
- **Restart.** The checkpoint, and the snapshots the restart keeps, are checked by
  :mod:`parsph.h5check` before any rank opens them.
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .checkpoint import CHECKPOINT_NAME
from .config import CASES, ConfigError
from .h5check import H5FileError, check_checkpoint, check_snapshot
from .progress import LOG_NAME
from .snapshots import SNAPSHOT_DIR, XDMF_NAME, snapshot_files

#: bytes per particle of a snapshot, a checkpoint and final_state.h5, measured (the dam
#: break at 1 cm on 2 ranks, 16,112 particles: 91, 149 and 107 B; 90 to 92 B for a
#: snapshot of 6,512 to 53,216 particles)
SNAPSHOT_BYTES_PER_PARTICLE = 92
CHECKPOINT_BYTES_PER_PARTICLE = 150
#: what the checkpoint holds more with ``solver.rheology_from_prediction``: the
#: viscous prediction ``v_pred``, three float64 a particle
PREDICTION_BYTES_PER_PARTICLE = 24
FINAL_STATE_BYTES_PER_PARTICLE = 108
#: the XDMF series grows by this much per snapshot (122,841 B for 26 snapshots)
XDMF_BYTES_PER_SNAPSHOT = 4800
#: summary.json, config.toml and run.log together, at most (13 kB, 3 kB, 5 kB measured)
SMALL_FILES_BYTES = 1_000_000
#: peak memory per particle of a run on one rank (max RSS 477 MB for 155,004 particles
#: of the dam break at 3 mm, 2 steps, of which about 250 MB is Python, numba and MPI)
MEMORY_BYTES_PER_PARTICLE = 1500
#: the global initial particle set every rank builds before it keeps its share
BUILD_BYTES_PER_PARTICLE = 160
#: fewest fluid particles per rank that make a rank worth its halo
MIN_FLUID_PER_RANK = 100
#: test hook: the free bytes of the run directory's file system, instead of asking it
FREE_BYTES_ENV = "PARSPH_TEST_FREE_BYTES"
#: what an earlier run leaves in its directory (any one of them marks a run directory)
RUN_MARKERS = ("summary.json", "config.toml", CHECKPOINT_NAME, SNAPSHOT_DIR, XDMF_NAME,
               "final_state.h5", LOG_NAME)
#: what ``--overwrite`` removes: the outputs of a run and of the analysis commands
RUN_OUTPUTS = RUN_MARKERS + (CHECKPOINT_NAME + ".tmp", "checkpoint-stalled", "vtk", "pictures",
                             "orientation_pdf.png", "orientation_theta.png", "section_traces.png")


def agree(comm, work: Callable[[], Any]) -> Any:
    """Run ``work()`` on rank 0 alone and return its result on every rank; a
    ConfigError it raises is raised on every rank. Collective.

    Any other exception on rank 0 is re-raised there (a bug: its traceback shows) and
    stops the other ranks with a RuntimeError, so that no rank waits for ever."""
    result, error, crash = None, None, None
    if comm.Get_rank() == 0:
        try:
            result = work()
        except ConfigError as e:
            error = (e.message, e.key)
        except Exception as e:  # noqa: BLE001 - told to every rank, then re-raised
            crash = e
    result, error, crashed = comm.bcast((result, error, crash is not None), root=0)
    if crash is not None:
        raise crash
    if crashed:
        raise RuntimeError("rank 0 failed while checking the run before it started")
    if error is not None:
        raise ConfigError(*error)
    return result


# ---------------------------------------------------------------------------
# sizes
# ---------------------------------------------------------------------------


def _size(n_bytes: float) -> str:
    """Bytes for people: ``"12.3 MB"``."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.3g} {unit}"
    return f"{int(n_bytes)} B"


def estimate(cfg):
    """The case's particle counts and fluid extent (:class:`parsph.cases.common.Estimate`)."""
    from .cases import BUILDERS

    return BUILDERS[cfg.case].estimate(cfg)


def planned_snapshots(cfg, t_start_s: float = 0.0, steps_done: int = 0) -> int:
    """The most snapshots a run from ``t_start_s`` to ``end_time_s`` writes: one at each
    multiple k of ``output.interval_s`` it reaches (k = 0 included for a new run), and
    one at the end; no more than one a step when ``solver.max_steps`` limits the steps."""
    interval, end = cfg.output.interval_s, cfg.end_time_s
    new = t_start_s <= 0 and steps_done == 0
    due = math.floor(min(end / interval * (1 + 1e-12), 1e18))
    done = -1 if new else math.floor(min(t_start_s / interval * (1 + 1e-12), 1e18))
    n = max(due - done, 0) + 1
    if cfg.solver.max_steps:
        n = min(n, max(cfg.solver.max_steps - steps_done, 0) + (1 if new else 0))
    return int(n)


def planned_output_bytes(cfg, particles: int, t_start_s: float = 0.0, steps_done: int = 0) -> float:
    """The disk a run will fill, bytes: the planned snapshots with their XDMF entries,
    the checkpoint and the one being written beside it, the final state and the small
    files (the constants of this module)."""
    snaps = planned_snapshots(cfg, t_start_s, steps_done)
    checkpoint = CHECKPOINT_BYTES_PER_PARTICLE + (
        PREDICTION_BYTES_PER_PARTICLE
        if cfg.solver.rheology_from_prediction or cfg.solver.body_force_dt_after_lift > 0 else 0)
    return (snaps * (SNAPSHOT_BYTES_PER_PARTICLE * particles + XDMF_BYTES_PER_SNAPSHOT)
            + 2 * checkpoint * particles
            + FINAL_STATE_BYTES_PER_PARTICLE * particles + SMALL_FILES_BYTES)


def memory_bytes(particles: int, ranks: int) -> float:
    """The memory a run of ``particles`` on ``ranks`` ranks needs, bytes (all ranks)."""
    return particles * (MEMORY_BYTES_PER_PARTICLE + BUILD_BYTES_PER_PARTICLE * (ranks - 1))


def physical_memory_bytes() -> int | None:
    """The machine's physical memory, bytes (None where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def free_bytes(path: Path) -> int:
    """The free bytes of the file system that holds ``path`` (or would: its nearest
    existing parent); ``$PARSPH_TEST_FREE_BYTES`` when set."""
    if os.environ.get(FREE_BYTES_ENV):
        return int(os.environ[FREE_BYTES_ENV])
    return shutil.disk_usage(_existing(path)).free


def _existing(path: Path) -> Path:
    """``path`` or its nearest existing parent (relative if ``path`` is)."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


# ---------------------------------------------------------------------------
# the plan: ranks, memory, fibres
# ---------------------------------------------------------------------------


def check_plan(cfg, ranks: int, est=None) -> None:
    """Raise ConfigError when the run cannot work out on ``ranks`` ranks: more memory
    than the machine has, fibres that the fluid cannot hold, or more ranks than the
    fluid gives work to (module notes)."""
    est = est if est is not None else estimate(cfg)
    dx = cfg.spacing_m
    need, have = memory_bytes(est.particles, ranks), physical_memory_bytes()
    if have and need > have:
        raise ConfigError(
            f"spacing_m = {dx!r}: the case would have about {est.particles:.3g} particles "
            f"({est.fluid:.3g} fluid, {est.wall:.3g} wall), about {_size(need)} of memory on "
            f"{ranks} rank(s), more than this machine's {_size(have)}; a coarser spacing_m "
            f"or a smaller geometry", "spacing_m")
    _check_fibres(cfg, est.fluid)
    axis = cfg.parallel.axis
    layers = int(min(est.fluid_extent_m[axis] / dx + 1e-9, 1e30))
    allowed = max(1, min(layers, est.fluid // MIN_FLUID_PER_RANK))
    if ranks > allowed:
        raise ConfigError(
            f"ranks = {ranks} (mpiexec -n {ranks}): too many for case {cfg.case!r} at spacing_m "
            f"= {dx!r}: its {est.fluid} fluid particles lie in {layers} particle layers along "
            f"parallel.axis = {axis}; at most {allowed} rank(s), each with at least one layer "
            f"and {MIN_FLUID_PER_RANK} fluid particles (fewer ranks, a finer spacing_m, or "
            f"another parallel.axis)", "ranks")


def _check_fibres(cfg, n_fluid: int) -> None:
    """Random fibres (``fibres.count``, or ``fibres.volume_fraction`` x the fluid
    particles) need two fluid particles each, and a volume fraction that asks for fibres
    must give at least one."""
    from .fibres import fibre_count

    f = cfg.fibres
    if CASES[cfg.case].fibre_room is None or not (f.count or f.volume_fraction):
        return
    n = fibre_count(cfg, n_fluid)
    key, value = ("fibres.count", f.count) if f.count else ("fibres.volume_fraction", f.volume_fraction)
    if n == 0:
        raise ConfigError(
            f"fibres.volume_fraction = {f.volume_fraction!r}: gives no fibre at all for the "
            f"{n_fluid} fluid particles of case {cfg.case!r} at spacing_m = {cfg.spacing_m!r} "
            f"(the count is round(Vf x fluid particles)); must be at least "
            f"{0.5 / max(n_fluid, 1):.3g}, or 0 for no fibres", key)
    if 2 * n > n_fluid:
        raise ConfigError(
            f"{key} = {value!r}: asks for {n} fibres, whose ends would take {2 * n} of the "
            f"{n_fluid} fluid particles of case {cfg.case!r} at spacing_m = {cfg.spacing_m!r}; "
            f"at most {n_fluid // 2} fibres", key)


# ---------------------------------------------------------------------------
# the run directory
# ---------------------------------------------------------------------------


def earlier_run(out: Path) -> list[Path]:
    """What an earlier run left in ``out`` (the :data:`RUN_MARKERS` present)."""
    return [out / name for name in RUN_MARKERS if (out / name).exists()]


def _check_writable(out: Path, option: str) -> None:
    where = out if out.exists() else _existing(out)
    if not where.is_dir():
        raise ConfigError(f"{option} {out}: cannot be created, {where} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=where):
            pass
    except OSError as e:
        raise ConfigError(f"{option} {out}: cannot write into {where} "
                          f"({e.strerror or type(e).__name__})") from None


def _remove(paths: list[Path]) -> None:
    for p in paths:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink(missing_ok=True)


def _check_disk(cfg, out: Path, particles: int, option: str, t_start_s: float = 0.0,
                steps_done: int = 0, freed: int = 0) -> None:
    need = planned_output_bytes(cfg, particles, t_start_s, steps_done)
    have = free_bytes(out) + freed
    if need > have:
        snaps = planned_snapshots(cfg, t_start_s, steps_done)
        raise ConfigError(
            f"{option} {out}: too little disk: the run plans {snaps} snapshots of {particles} "
            f"particles (end_time_s = {cfg.end_time_s!r}, output.interval_s = "
            f"{cfg.output.interval_s!r}), about {_size(need)} with the checkpoints, and "
            f"{_size(have)} is free there; a larger output.interval_s, a shorter end_time_s, "
            f"or more free space", "output.interval_s")


def _tree_bytes(paths: list[Path]) -> int:
    total = 0
    for p in paths:
        files = [p] if p.is_file() else [q for q in p.rglob("*") if q.is_file()] if p.is_dir() else []
        total += sum(q.stat().st_size for q in files)
    return total


def new_run(cfg, out: Path, comm, overwrite: bool = False) -> None:
    """The checks before a new run into ``out`` on ``comm.size`` ranks (rank 0 checks,
    every rank raises the same ConfigError); with ``overwrite``, the outputs of an
    earlier run in ``out`` are then removed. Collective."""
    ranks = comm.Get_size()

    def work() -> None:
        est = estimate(cfg)
        check_plan(cfg, ranks, est)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a directory")
        found = earlier_run(out) if out.is_dir() else []
        if found and not overwrite:
            names = ", ".join(p.name for p in found)
            raise ConfigError(f"--out {out}: holds an earlier run ({names}); add --overwrite to "
                              f"replace it, or use --restart {out} to continue it")
        _check_writable(out, "--out")
        old = [out / name for name in RUN_OUTPUTS if (out / name).exists()] if found else []
        _check_disk(cfg, out, est.particles, "--out", freed=_tree_bytes(old))
        _remove(old)

    agree(comm, work)


def restart_files(run_dir: Path, comm) -> dict:
    """The checks of a restart's files, before its configuration is read: the
    directory, its checkpoint (:func:`parsph.h5check.check_checkpoint`) and the
    snapshots the restart keeps (those the checkpoint had seen). Returns the
    checkpoint's summary on every rank. Collective."""
    def work() -> dict:
        if not run_dir.is_dir():
            raise ConfigError(f"--restart {run_dir}: no such directory")
        path = run_dir / CHECKPOINT_NAME
        if not path.exists():
            raise ConfigError(f"--restart {run_dir}: no {CHECKPOINT_NAME} in it (a run writes one "
                              f"every output.checkpoint_interval_s and at its end)")
        try:
            info = check_checkpoint(path)
        except H5FileError as e:
            raise ConfigError(f"{e}; cannot restart from it") from None
        keep = int(info["schedule"].get("snapshot_index", 0))
        for p in (q for q in snapshot_files(run_dir) if int(q.stem.rsplit("_", 1)[1]) < keep):
            try:
                check_snapshot(p)
            except H5FileError as e:
                raise ConfigError(f"{e}; the restart keeps this snapshot in the series: remove "
                                  f"it (or replace it) to restart") from None
        _check_writable(run_dir, "--restart")
        return info

    return agree(comm, work)


def restart_plan(cfg, run_dir: Path, comm, info: dict) -> None:
    """The checks of a restart's plan once its configuration is known: ranks, memory
    and fibres as for a new run, and the disk for the rest of the run. Collective."""
    ranks = comm.Get_size()

    def work() -> None:
        check_plan(cfg, ranks)
        _check_disk(cfg, run_dir, info["particles"], "--restart", info["time_s"], info["step"])

    agree(comm, work)

"""The parsph command line.

::

    parsph cases                                  the built-in cases, one a line
    parsph config CASE [--set key=value ...]      the resolved configuration as TOML
    parsph run CASE [--set key=value ...] [--spacing M] [--end-time S] [--out DIR [--overwrite]]
               [--quiet]
    parsph run --restart DIR [--set key=value ...] [--end-time S]   continue a run
    parsph export-vtk DIR                         VTK files and a .pvd series of the snapshots
    parsph render DIR                             PNG pictures, an animation and plots
    parsph orientation DIR --normal nx,ny,nz --point x,y,z [--reference radial|x|y|z|ax,ay,az]
                       [--centre x,y,z] [--rings R0,R1,...] [--json]
    parsph section-image IMAGE --pixel-size MM --fibre-diameter MM [--volume-fraction VF]
                       [--whole-section] [--overlay PATH] [--json]

CASE is a built-in case name or a TOML file (see :mod:`parsph.config`). The same command
works alone (one rank), under ``mpiexec -n N python -m mpi4py -m parsph.cli ...`` and as
the ``parsph`` console script. Every rank parses and validates the same input, so a bad
value fails on all of them at once: rank 0 prints one line ``parsph: error: <message>``
to stderr, every rank exits with status 2, and MPI is finalised normally (no MPI_Abort).
What the configuration alone cannot judge (the rank count, memory and disk, the run
directory, a restart's checkpoint) is checked on rank 0 before the run and told to every
rank (:mod:`parsph.preflight`), with the same message and status.

A run that goes wrong (:mod:`parsph.health`: NaN, a runaway speed, a CG that does not
converge, a particle through a wall, a fibre off its length, particles lost) stops on
every rank after the same step, keeps the state before that step in DIR/checkpoint.h5
and exits with status 3; a SIGTERM makes it finish the step, write the checkpoint and
exit with status 4; either way rank 0 prints one message. An unexpected exception on
some rank is printed by that rank, and MPI_Abort stops all of them (status 1).

The analysis commands (``orientation``, ``section-image``) run on rank 0 alone (the
other ranks wait for its exit status): they print the orientation factors by name, or
with ``--json`` one JSON object with the same names (:mod:`parsph.orientation_report`).
A vector whose first number is negative is written ``--normal=-1,0,0``.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import sys
import time
from pathlib import Path

from . import __version__
from .config import CASES, ConfigError, load_config, parse_value

#: Exit status for a bad command line or configuration (as argparse uses).
EXIT_USAGE = 2
#: Exit status for a run that stopped because it went wrong (parsph.health); the last
#: good state is in DIR/checkpoint.h5.
EXIT_RUN_FAILED = 3
#: Exit status for a run stopped by SIGTERM after writing its checkpoint (parsph.interrupt).
EXIT_INTERRUPTED = 4
#: Exit status for an unexpected error (a bug, or a failing disk) on some rank: that rank
#: prints it and MPI_Abort stops every rank (the last checkpoint written is kept).
EXIT_INTERNAL_ERROR = 1


class _SerialComm:
    """Stands in for MPI.COMM_WORLD when mpi4py is not importable."""

    def Get_rank(self) -> int:  # noqa: N802 - the mpi4py spelling
        return 0

    def Get_size(self) -> int:  # noqa: N802
        return 1

    def bcast(self, obj, root=0):
        return obj


def _world():
    """MPI.COMM_WORLD (initialising MPI on first use), or a serial stand-in."""
    try:
        from mpi4py import MPI
    except ImportError:  # pragma: no cover - mpi4py is a dependency
        return _SerialComm()
    return MPI.COMM_WORLD


def _error(comm, message: str) -> int:
    if comm.Get_rank() == 0:
        print(f"parsph: error: {message}", file=sys.stderr, flush=True)
    return EXIT_USAGE


def _add_config_args(p: argparse.ArgumentParser, case_optional: bool = False) -> None:
    p.add_argument("case", metavar="CASE", nargs="?" if case_optional else None,
                   help="a built-in case name (parsph cases) or a TOML file")
    p.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="extend", nargs="+",
                   default=[], help="override a configuration key, e.g. fluid.yield_stress_pa=16 "
                                    "(repeatable)")
    p.add_argument("--spacing", metavar="M", help="particle spacing spacing_m in m")
    p.add_argument("--end-time", metavar="S", help="simulated time end_time_s in s")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``parsph`` and its subcommands."""
    p = argparse.ArgumentParser(
        prog="parsph",
        description="Parallel 3D incompressible SPH for self-compacting concrete with steel fibres.",
    )
    p.add_argument("--version", action="version", version=f"parsph {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    sub.add_parser("cases", help="list the built-in cases", description="List the built-in cases.")

    c = sub.add_parser("config", help="print the resolved configuration as TOML",
                       description="Print the fully resolved configuration of a case as TOML "
                                   "(a file that 'parsph run' reads back).")
    _add_config_args(c)

    r = sub.add_parser("run", help="run a case",
                       description="Run a case, alone or under mpiexec -n N. Before any step, "
                                   "every key is validated (type, range, geometry that fits, "
                                   "fibres that fit), and so are the rank count, the memory and "
                                   "the disk the run needs, the run directory and, for a "
                                   "restart, its checkpoint; a problem ends the run with one "
                                   "message and exit status 2 on every rank.")
    _add_config_args(r, case_optional=True)
    r.add_argument("--out", metavar="DIR", help="run directory (default runs/<case>-<YYYYmmdd-HHMMSS>); "
                                                "one holding an earlier run is refused unless "
                                                "--overwrite")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the earlier run in --out DIR (its snapshots, checkpoint, "
                        "summary, log, pictures and VTK files; other files are kept)")
    r.add_argument("--restart", metavar="DIR",
                   help="continue the run in DIR from its checkpoint, on any number of ranks "
                        "(CASE may be left out; --set and --end-time change the stored "
                        "configuration, except the keys that built the particles)")
    r.add_argument("--quiet", action="store_true", help="log warnings only (output.quiet = true)")
    r.set_defaults(parser=r)

    e = sub.add_parser("export-vtk", help="write VTK files of the snapshots and a .pvd series",
                       description="Write one VTK file (.vtu, particles as vertices, fibres as "
                                   "lines) per snapshot of a run into DIR/vtk, and DIR/vtk/"
                                   "snapshots.pvd, a time series ParaView and pyvista open.")
    e.add_argument("dir", metavar="DIR", help="a run directory")

    d = sub.add_parser("render", help="draw pictures of a run off-screen",
                       description="Draw PNG pictures of a run's last snapshot (top and side "
                                   "views, the fibres coloured by their angle to the flow), an "
                                   "animation of the snapshots (GIF) and plots of the case's "
                                   "metrics against their references, into DIR/pictures.")
    d.add_argument("dir", metavar="DIR", help="a run directory")
    d.add_argument("--flow-direction", metavar="X,Y,Z|radial", default=None,
                   help="the flow direction the fibre angles are measured from (default: the "
                        "case's, x for the built-in cases; 'radial' from the centre of the "
                        "fluid in the x-y plane)")
    d.add_argument("--no-animation", action="store_true", help="skip the animation")

    o = sub.add_parser("orientation", help="fibre orientation of a run for a cut section",
                       description="Fibre orientation of a finished run (DIR/final_state.h5): the "
                                   "orientation factors of a cut section, the orientation tensor and "
                                   "the PDF psi(theta, phi); figures are written into DIR.")
    o.add_argument("run_dir", metavar="DIR", help="run directory holding final_state.h5")
    o.add_argument("--normal", required=True, metavar="nx,ny,nz", help="normal of the section")
    o.add_argument("--point", required=True, metavar="x,y,z", help="a point of the section (m)")
    o.add_argument("--reference", metavar="radial|x|y|z|ax,ay,az",
                   help="reference direction of the angles theta, phi (default the normal); radial: "
                        "the horizontal radial direction from the vertical through --centre")
    o.add_argument("--centre", metavar="x,y,z",
                   help="centre of the radial reference and rings (m; default the horizontal "
                        "centroid of the concrete)")
    o.add_argument("--rings", metavar="R0,R1,...", help="ring edges about the centre (m), for "
                                                        "per-ring orientation")
    o.add_argument("--json", action="store_true", help="print one JSON object")

    si = sub.add_parser("section-image", help="analyse an image of a cut section",
                        description="Segment the fibre traces of a section image (a photo or a "
                                    "rendered section), fit ellipses and print the orientation "
                                    "factors; writes an overlay of the fitted ellipses.")
    si.add_argument("image", metavar="IMAGE", help="greyscale or colour image file (PNG, JPEG, TIFF)")
    si.add_argument("--pixel-size", required=True, metavar="MM", help="pixel size in mm")
    si.add_argument("--fibre-diameter", required=True, metavar="MM", help="fibre diameter in mm")
    si.add_argument("--volume-fraction", metavar="VF", help="fibre volume fraction (for the section "
                                                            "count factor)")
    si.add_argument("--whole-section", action="store_true",
                    help="the image is the whole section (no trace extends past its frame): every "
                         "trace counts, no edge correction")
    si.add_argument("--overlay", metavar="PATH", help="overlay PNG (default IMAGE_overlay.png)")
    si.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def _load(args) -> object:
    """The validated Config of a ``config`` or ``run`` command line."""
    overrides = list(args.overrides)
    if getattr(args, "quiet", False):
        overrides.append("output.quiet=true")
    spacing = parse_value(args.spacing) if args.spacing is not None else None
    end_time = parse_value(args.end_time) if args.end_time is not None else None
    return load_config(args.case, overrides, spacing=spacing, end_time=end_time)


def _cmd_cases(args, comm) -> int:
    if comm.Get_rank() == 0:
        width = max(map(len, CASES), default=0)
        for name, info in CASES.items():
            print(f"{name:<{width}}  {info.description}")
    return 0


def _cmd_config(args, comm) -> int:
    try:
        cfg = _load(args)
    except ConfigError as e:
        return _error(comm, e.message)
    if comm.Get_rank() == 0:
        sys.stdout.write(cfg.to_toml())
        sys.stdout.flush()
    return 0


def _default_out_dir(case: str, comm) -> Path:
    # One name for all ranks: rank 0's clock.
    stamp = time.strftime("%Y%m%d-%H%M%S") if comm.Get_rank() == 0 else None
    stamp = comm.bcast(stamp, root=0)
    return Path("runs") / f"{case}-{stamp}"


def _cmd_run(args, comm) -> int:
    if args.restart:
        return _cmd_restart(args, comm)
    try:
        cfg = _load(args)
    except ConfigError as e:
        return _error(comm, e.message)
    out_dir = Path(args.out) if args.out else _default_out_dir(cfg.case, comm)
    from . import preflight

    try:
        preflight.new_run(cfg, out_dir, comm, overwrite=args.overwrite)
    except ConfigError as e:
        return _error(comm, e.message)
    return _simulate(cfg, out_dir, comm)


def _simulate(cfg, out_dir: Path, comm, restart: bool = False) -> int:
    """Run (or continue) the simulation; a failure that every rank meets at once ends
    with one message from rank 0 and a non-zero status on all ranks."""
    simulation = importlib.import_module("parsph.simulation")
    from .fibres import FibrePlacementError
    from .health import RunFailure, RunInterrupted

    try:
        simulation.run(cfg, out_dir, comm, restart=restart)
    except FibrePlacementError as e:
        # raised while building the case, the same on every rank (same seed, same input)
        return _error(comm, str(e))
    except RunFailure as e:
        # raised on every rank at the same step (its test is on global numbers)
        if comm.Get_rank() == 0:
            print(f"parsph: run failed: {e}", file=sys.stderr, flush=True)
        return EXIT_RUN_FAILED
    except RunInterrupted as e:
        # every rank stops after the same step (the stop flags are combined)
        if comm.Get_rank() == 0:
            print(f"parsph: {e}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    return 0


def _cmd_restart(args, comm) -> int:
    from . import checkpoint, preflight

    run_dir = Path(args.restart)
    if args.out is not None and Path(args.out).resolve() != run_dir.resolve():
        return _error(comm, f"--out {args.out}: a restart continues in its own directory "
                            f"({run_dir}); copy the directory first to branch off a run")
    if args.overwrite:
        return _error(comm, f"--overwrite: a restart continues the run in {run_dir} from its "
                            f"checkpoint; to start it afresh, run the case with --out {run_dir} "
                            f"--overwrite")
    overrides = list(args.overrides)
    if args.quiet:
        overrides.append("output.quiet=true")
    if args.spacing is not None:
        overrides.append(f"spacing_m={args.spacing}")
    try:
        info = preflight.restart_files(run_dir, comm)
        text = checkpoint.read_config_text(run_dir, comm)
        end_time = parse_value(args.end_time) if args.end_time is not None else None
        cfg = checkpoint.restart_config(text, overrides, end_time,
                                        source=str(run_dir / checkpoint.CHECKPOINT_NAME))
        if args.case is not None and args.case in CASES and args.case != cfg.case:
            raise ConfigError(f"case {args.case!r}: the checkpoint in {run_dir} is of case "
                              f"{cfg.case!r}")
        preflight.restart_plan(cfg, run_dir, comm, info)
    except ConfigError as e:
        return _error(comm, e.message)
    return _simulate(cfg, run_dir, comm, restart=True)


def _on_root(comm, work) -> int:
    """Run ``work()`` (returning an exit status) on rank 0 alone; every rank returns its
    status. A missing or unreadable input (no snapshots in DIR, a truncated or foreign
    HDF5 file: :mod:`parsph.h5check`) prints one line and gives status 2."""
    from .h5check import H5FileError

    status = 0
    if comm.Get_rank() == 0:
        try:
            status = work()
        except (FileNotFoundError, H5FileError) as e:
            print(f"parsph: error: {e}", file=sys.stderr, flush=True)
            status = EXIT_USAGE
    return comm.bcast(status, root=0)


def _cmd_export_vtk(args, comm) -> int:
    def work():
        from .vtk_export import export

        pvd = export(Path(args.dir))
        print(f"[parsph] wrote {pvd}", flush=True)
        return 0

    return _on_root(comm, work)


def _cmd_render(args, comm) -> int:
    from .render import parse_flow_direction, render_run

    try:
        flow = parse_flow_direction(args.flow_direction)
    except ValueError as e:
        return _error(comm, str(e))

    def work():
        for path in render_run(Path(args.dir), flow=flow, animation=not args.no_animation):
            print(f"[parsph] wrote {path}", flush=True)
        return 0

    return _on_root(comm, work)


class _UsageError(Exception):
    """A bad argument of an analysis command (one-line message)."""


def _vector(text: str, option: str, names: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(map(math.isfinite, v)):
        raise _UsageError(f"{option} {text!r}: expected three numbers {names}")
    return v


def _positive(text: str, option: str, unit: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise _UsageError(f"{option} {text!r}: expected a number ({unit})") from None
    if not (math.isfinite(v) and v > 0):
        raise _UsageError(f"{option} {text!r}: must be > 0 ({unit})")
    return v


def _print_result(result: dict, as_json: bool, text) -> None:
    if as_json:
        print(json.dumps(result, indent=2), flush=True)
    else:
        print(text(result), flush=True)


def _cmd_orientation(args, comm) -> int:
    def work() -> int:
        from .orientation_report import format_run_report, parse_reference, run_orientation
        from .run_reader import RunReadError

        try:
            normal = _vector(args.normal, "--normal", "nx,ny,nz")
            if not any(normal):
                raise _UsageError(f"--normal {args.normal!r}: must not be zero")
            point = _vector(args.point, "--point", "x,y,z (m)")
            centre = _vector(args.centre, "--centre", "x,y,z (m)") if args.centre else None
            rings = None
            if args.rings:
                try:
                    rings = [float(x) for x in args.rings.split(",")]
                except ValueError:
                    rings = []
                if len(rings) < 2 or any(b <= a for a, b in zip(rings, rings[1:])) or rings[0] < 0:
                    raise _UsageError(f"--rings {args.rings!r}: expected two or more increasing "
                                      f"radii >= 0 (m)")
            try:
                reference = parse_reference(args.reference)
            except ValueError as e:
                raise _UsageError(str(e)) from None
            result = run_orientation(args.run_dir, normal, point, reference, centre, rings)
        except (_UsageError, RunReadError) as e:
            return _error(comm, str(e))
        except OSError as e:
            return _error(comm, f"cannot write the figures into {args.run_dir}: {e}")
        _print_result(result, args.json, format_run_report)
        return 0
    return _on_root(comm, work)


def _cmd_section_image(args, comm) -> int:
    def work() -> int:
        from .orientation_report import format_image_report, image_orientation

        try:
            px_m = _positive(args.pixel_size, "--pixel-size", "mm") * 1e-3
            d_m = _positive(args.fibre_diameter, "--fibre-diameter", "mm") * 1e-3
            vf = None
            if args.volume_fraction is not None:
                vf = _positive(args.volume_fraction, "--volume-fraction", "fibre volume fraction")
                if vf >= 1:
                    raise _UsageError(f"--volume-fraction {args.volume_fraction!r}: must be < 1")
            if not Path(args.image).is_file():
                raise _UsageError(f"{args.image}: no such image file")
            overlay = Path(args.overlay) if args.overlay else \
                Path(args.image).with_name(Path(args.image).stem + "_overlay.png")
            result = image_orientation(args.image, px_m, d_m, vf, args.whole_section, overlay)
        except _UsageError as e:
            return _error(comm, str(e))
        except (OSError, ValueError) as e:
            return _error(comm, str(e).splitlines()[0] if str(e) else type(e).__name__)
        _print_result(result, args.json, format_image_report)
        return 0
    return _on_root(comm, work)


_COMMANDS = {"cases": _cmd_cases, "config": _cmd_config, "run": _cmd_run,
             "export-vtk": _cmd_export_vtk, "render": _cmd_render,
             "orientation": _cmd_orientation, "section-image": _cmd_section_image}


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status (0, or 2 for a bad command line or
    configuration).

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default ``sys.argv[1:]``).
    """
    comm = _world()
    parser = build_parser()
    # Only rank 0 speaks for argparse (usage errors, --help, --version).
    quiet = comm.Get_rank() != 0
    with open(os.devnull, "w") as devnull, \
            contextlib.redirect_stdout(devnull if quiet else sys.stdout), \
            contextlib.redirect_stderr(devnull if quiet else sys.stderr):
        try:
            args = parser.parse_args(argv)
            if args.command == "run" and args.case is None and args.restart is None:
                args.parser.error("give a CASE (a built-in case name or a TOML file), or "
                                  "--restart DIR to continue a run")
        except SystemExit as e:
            return e.code if isinstance(e.code, int) else EXIT_USAGE
    if args.command is None:
        if not quiet:
            parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return _COMMANDS[args.command](args, comm)
    except (Exception, KeyboardInterrupt) as e:
        if comm.Get_size() == 1:
            raise
        _abort(comm, e)


def _abort(comm, error: BaseException) -> None:
    """An error met by some ranks only (the others may be waiting in a collective for
    ever): this rank prints it with its traceback, then MPI_Abort stops every rank."""
    import traceback

    rank, size = comm.Get_rank(), comm.Get_size()
    trace = "".join(traceback.format_exception(type(error), error, error.__traceback__))
    print(f"{trace}parsph: internal error on rank {rank} of {size}: {type(error).__name__}: "
          f"{error}; stopping every rank (MPI_Abort); the last checkpoint written is kept",
          file=sys.stderr, flush=True)
    sys.stdout.flush()
    comm.Abort(EXIT_INTERNAL_ERROR)


def _finalize_mpi() -> None:
    """Finalise MPI if this process initialised it. Under ``python -m mpi4py`` a
    SystemExit with a non-zero status otherwise turns into MPI_Abort at exit (and a noisy
    abort message from every rank); every non-zero status of :func:`main` is one all ranks
    reach together, so a collective finalise is safe."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None and mpi.Is_initialized() and not mpi.Is_finalized():
        mpi.Finalize()


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    _finalize_mpi()
    sys.exit(status)

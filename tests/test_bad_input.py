"""Bad input through the real command line: one message, exit status 2, on 1 and 2 ranks.

:data:`BAD_RUNS` is the list of distinct bad ``parsph run`` command lines (bad keys,
types, ranges, geometry, fibres, sizes, run directories, restart files). Each is run as
its own ``python -m parsph.cli`` process on one rank; on two ranks all of them go
through ``parsph.cli.main`` in one ``mpiexec -n 2`` launch (tests/mpi/bad_inputs.py),
and a handful as separate ``mpiexec -n 2`` launches. Every one must end with status 2
on every rank, nothing on stdout, and one line ``parsph: error: ...`` on stderr from
rank 0 alone, naming the key (or option) and what is allowed, the same line on 1 and 2
ranks, and must leave no new run directory behind.

Also here: the run directory (refused, ``--overwrite``, an empty one), the disk and
particle estimates of :mod:`parsph.preflight`, and damaged HDF5 files given to
``--restart`` and to the analysis commands (:mod:`parsph.h5check`).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import types
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np
import pytest

from parsph import cli, preflight
from parsph.cases import BUILDERS
from parsph.config import ConfigError, load_config
from parsph.h5check import H5FileError, check_checkpoint, open_h5
from parsph.kinds import WALL
from parsph.run_reader import RunReadError, load_fibres
from parsph.snapshots import read_snapshot

import mpirun
from mpirun import MPI_SCRIPTS, mpiexec, run_command

PYTHON = sys.executable
#: a slump cone so small (108 fluid particles) that it gives work to one rank only
TINY_CONE = ["spacing_m=0.02", "geometry.cone_top_diameter_m=0.1", "geometry.cone_base_diameter_m=0.11",
             "geometry.cone_height_m=0.1", "geometry.plate_diameter_m=0.4"]


def _new(name: str, *args: str) -> list[str]:
    """A new run into its own (never created) directory."""
    return ["run", *args, "--out", f"new_{name}"]


#: (name, command line, substrings the message must hold, environment); a name that
#: starts with "ranks:" is a 2-rank input only, "mem:" has a rank-dependent message
BAD_RUNS = [
    # keys and cases
    ("misspelt key", _new("k1", "hydrostatic", "--set", "fluid.viscosty_pa_s=1"),
     ["unknown key 'fluid.viscosty_pa_s'", "did you mean 'fluid.viscosity_pa_s'?"], {}),
    ("key without unit", _new("k2", "dam-break", "--set", "spacing=0.01"),
     ["unknown key 'spacing'", "did you mean 'spacing_m'?"], {}),
    ("misspelt section", _new("k3", "hydrostatic", "--set", "flud.viscosity_pa_s=1"),
     ["unknown section 'flud'", "did you mean 'fluid.viscosity_pa_s'?"], {}),
    ("other case's geometry", _new("k4", "hydrostatic", "--set", "geometry.tank_length_m=1"),
     ["unknown key 'geometry.tank_length_m' for case 'hydrostatic'", "column_height_m, box_width_m"], {}),
    ("misspelt case", _new("k5", "hydrostatc"), ["unknown case 'hydrostatc'", "did you mean 'hydrostatic'?"], {}),
    ("case by override", _new("k6", "hydrostatic", "--set", "case=dam-break"),
     ["case = 'dam-break'", "chosen by the CASE argument"], {}),
    ("override without =", _new("k7", "hydrostatic", "--set", "fluid.viscosity_pa_s"),
     ["override 'fluid.viscosity_pa_s': expected key=value"], {}),
    # types and units
    ("not a number", _new("t1", "hydrostatic", "--set", "spacing_m=abc"), ["spacing_m = 'abc'", "expected a number (m)"], {}),
    ("number with a unit", _new("t2", "hydrostatic", "--set", "spacing_m=5mm"),
     ["spacing_m = '5mm'", "expected a plain number, the unit is in the key's name (m)"], {}),
    ("int for a bool", _new("t3", "hydrostatic", "--set", "walls.slip=1"), ["walls.slip = 1", "expected true or false"], {}),
    ("float for an int", _new("t4", "hydrostatic", "--set", "solver.cg_maxiter=10.5"),
     ["solver.cg_maxiter = 10.5", "expected an integer"], {}),
    ("short vector", _new("t5", "hydrostatic", "--set", "gravity_m_s2=0,-9.81"),
     ["gravity_m_s2 = [0, -9.81]", "expected 3 numbers (m/s^2)"], {}),
    ("infinite", _new("t6", "hydrostatic", "--set", "end_time_s=inf"), ["end_time_s = inf", "must be a finite number (s)"], {}),
    # ranges
    ("negative viscosity", _new("r1", "hydrostatic", "--set", "fluid.viscosity_pa_s=-1"),
     ["fluid.viscosity_pa_s = -1.0", "must be >= 0"], {}),
    ("CFL above 1", _new("r2", "hydrostatic", "--set", "solver.cfl=1.5"), ["solver.cfl = 1.5", "must be in (0, 1]"], {}),
    ("h over dx", _new("r3", "hydrostatic", "--set", "h_over_dx=2.5"), ["h_over_dx = 2.5", "must be in [1, 2]"], {}),
    ("slab axis", _new("r4", "hydrostatic", "--set", "parallel.axis=3"), ["parallel.axis = 3", "must be one of 0, 1, 2"], {}),
    ("volume fraction 20%", _new("r5", "dam-break", "--set", "fibres.volume_fraction=0.2"),
     ["fibres.volume_fraction = 0.2", "must be in [0, 0.1)"], {}),
    ("negative volume fraction", _new("r6", "dam-break", "--set", "fibres.volume_fraction=-0.01"),
     ["fibres.volume_fraction = -0.01", "must be in [0, 0.1)"], {}),
    ("negative --spacing", _new("r7", "hydrostatic", "--spacing", "-0.01"), ["spacing_m = -0.01", "must be > 0"], {}),
    ("zero --end-time", _new("r8", "hydrostatic", "--end-time", "0"), ["end_time_s = 0.0", "must be > 0"], {}),
    ("viscosity cap", _new("r9", "hydrostatic", "--set", "fluid.viscosity_cap_pa_s=0.5"),
     ["fluid.viscosity_cap_pa_s = 0.5", "must be 0 (no cap) or >= 1.0"], {}),
    # geometry against the domain and the spacing
    ("spacing too coarse", _new("g1", "dam-break", "--spacing", "0.02"),
     ["spacing_m = 0.02", "too coarse", "must be at most 0.005 m"], {}),
    ("spacing beyond the domain", _new("g2", "hydrostatic", "--set", "spacing_m=0.5"),
     ["spacing_m = 0.5", "larger than the domain", "must be at most 0.01 m"], {}),
    ("column wider than the tank", _new("g3", "dam-break", "--set", "geometry.column_width_m=0.7"),
     ["geometry.column_width_m = 0.7", "must be smaller than geometry.tank_length_m = 0.6"], {}),
    ("periodic depth", _new("g4", "poiseuille-bingham", "--set", "geometry.depth_m=0.01"),
     ["geometry.depth_m = 0.01", "at least two kernel supports, 4 h = 0.0104 m"], {}),
    ("cone upside down", _new("g5", "slump-mix1", "--set", "geometry.cone_top_diameter_m=0.25"),
     ["geometry.cone_top_diameter_m = 0.25", "must be smaller than geometry.cone_base_diameter_m = 0.2"], {}),
    ("plate under the cone", _new("g6", "slump-mix1", "--set", "geometry.plate_diameter_m=0.21"),
     ["geometry.plate_diameter_m = 0.21", "must exceed the cone's base"], {}),
    ("flat cone", _new("g7", "slump-mix2", "--set", "geometry.cone_height_m=0.02"),
     ["spacing_m = 0.00615", "too coarse", "must be at most 0.004 m"], {}),
    # fibres
    ("fibre longer than the box", _new("f1", "hydrostatic", "--set", "fibres.count=5", "fibres.length_m=0.3"),
     ["fibres.length_m = 0.3", "must be shorter than 0.1 m (geometry.box_width_m = 0.1"], {}),
    ("fibre longer than half the period", _new("f2", "poiseuille-bingham", "--set", "fibres.count=3"),
     ["fibres.length_m = 0.03", "must be shorter than 0.006 m (half the periodic length"], {}),
    ("fibre shorter than the spacing", _new("f3", "dam-break", "--set", "fibres.count=4", "fibres.length_m=0.002"),
     ["fibres.length_m = 0.002", "shorter than the particle spacing spacing_m = 0.005"], {}),
    ("fibre fatter than long", _new("f4", "dam-break", "--set", "fibres.volume_fraction=0.01",
                                    "fibres.diameter_m=0.05"),
     ["fibres.diameter_m = 0.05", "must be smaller than the fibre length fibres.length_m = 0.03"], {}),
    ("volume fraction without a fibre", _new("f5", "hydrostatic", "--set", "fibres.volume_fraction=1e-6"),
     ["fibres.volume_fraction = 1e-06", "gives no fibre at all for the 2000 fluid particles",
      "must be at least 0.00025"], {}),
    ("more fibres than particles", _new("f6", "hydrostatic", "--set", "fibres.count=5000"),
     ["fibres.count = 5000", "at most 1000 fibres"], {}),
    ("fibres in the shear case", _new("f7", "shear-fibre", "--set", "fibres.volume_fraction=0.01"),
     ["fibres.volume_fraction = 0.01", "places its own five fibres; leave it at 0"], {}),
    # sizes
    ("mem: spacing in mm", _new("s1", "hydrostatic", "--spacing", "1e-5"),
     ["spacing_m = 1e-05", "about 2e+12 particles", "more than this machine's"], {}),
    ("too little disk", _new("s2", "hydrostatic"),
     ["--out new_s2: too little disk", "12 snapshots of 6512 particles", "1 kB is free"],
     {"PARSPH_TEST_FREE_BYTES": "1000"}),
    # files and directories
    ("earlier run in --out", ["run", "hydrostatic", "--out", "done"],
     ["--out done: holds an earlier run", "add --overwrite to replace it", "--restart done"], {}),
    ("--out inside a file", ["run", "hydrostatic", "--out", "afile/run"],
     ["--out afile/run: cannot be created, afile is not a directory"], {}),
    ("--out not writable", ["run", "hydrostatic", "--out", "locked/run"],
     ["--out locked/run: cannot write into locked"], {}),
    ("TOML syntax", _new("d2", "syntax.toml"), ["syntax.toml, line 2, column 13: invalid TOML"], {}),
    ("TOML misspelt key", _new("d3", "misspelt.toml"),
     ["misspelt.toml: unknown key 'fluid.yield_stres_pa'", "did you mean 'fluid.yield_stress_pa'?"], {}),
    ("TOML without a case", _new("d4", "nocase.toml"), ["nocase.toml: missing top-level key 'case'"], {}),
    ("restart: truncated checkpoint", ["run", "--restart", "trunc"],
     ["trunc/checkpoint.h5: truncated:", "bytes its HDF5 header records", "cannot restart from it"], {}),
    ("restart: random bytes", ["run", "--restart", "noise"],
     ["noise/checkpoint.h5: not an HDF5 file (no HDF5 signature"], {}),
    ("restart: missing dataset", ["run", "--restart", "nodata"],
     ["nodata/checkpoint.h5: no dataset 'particles/x'; not a complete parsph checkpoint"], {}),
    ("restart: format version", ["run", "--restart", "format"],
     ["format/checkpoint.h5: checkpoint format 99, this parsph reads format 1"], {}),
    ("restart: no checkpoint", ["run", "--restart", "nockpt"], ["--restart nockpt: no checkpoint.h5 in it"], {}),
    ("restart: no directory", ["run", "--restart", "nowhere"], ["--restart nowhere: no such directory"], {}),
    ("restart: truncated snapshot", ["run", "--restart", "badsnap"],
     ["badsnap/snapshots/snapshot_000000.h5: truncated:", "remove it (or replace it) to restart"], {}),
    ("restart with --overwrite", ["run", "--restart", "done", "--overwrite"],
     ["--overwrite: a restart continues the run in done"], {}),
    ("restart changing the spacing", ["run", "--restart", "done", "--spacing", "0.001"],
     ["spacing_m = 0.001: a restart continues the particles of the checkpoint", "cannot change"], {}),
    ("ranks: more ranks than work", _new("n1", "slump-mix1", "--set", *TINY_CONE),
     ["ranks = 2 (mpiexec -n 2): too many for case 'slump-mix1'", "108 fluid particles",
      "at most 1 rank(s)"], {}),
]
ONE_RANK = [b for b in BAD_RUNS if not b[0].startswith("ranks:")]
#: run also as their own mpiexec -n 2 launches
LAUNCHED = ("misspelt key", "fibre longer than the box", "earlier run in --out",
            "restart: truncated checkpoint", "restart: random bytes", "restart: missing dataset",
            "ranks: more ranks than work")


def _lock(path: Path) -> bool:
    """Make the directory ``path`` unwritable, even for root (``chattr +i``); False if
    this file system cannot."""
    if os.geteuid() != 0:
        path.chmod(0o500)
        return True
    return subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0


def _unlock(path: Path) -> None:
    if os.geteuid() != 0:
        path.chmod(0o700)
    else:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """One real step of the periodic channel (2,016 particles): a checkpoint, two
    snapshots and a final state to damage."""
    d = tmp_path_factory.mktemp("real") / "run"
    r = run_command([PYTHON, "-m", "parsph.cli", "run", "poiseuille-bingham", "--set", "solver.max_steps=1",
                     "--out", str(d), "--quiet"], timeout=300)
    assert r.returncode == 0, r.stderr
    return d


@pytest.fixture(scope="module")
def work(tmp_path_factory, real_run):
    """The directory the bad command lines run in, with the files they name."""
    w = tmp_path_factory.mktemp("bad")
    for name in ("done", "trunc", "noise", "nodata", "format", "nockpt", "badsnap"):
        shutil.copytree(real_run, w / name)
    ck = "checkpoint.h5"
    os.truncate(w / "trunc" / ck, os.path.getsize(w / "trunc" / ck) // 2)
    (w / "noise" / ck).write_bytes(np.random.default_rng(7).bytes(50_000))
    with h5py.File(w / "nodata" / ck, "a") as f:
        del f["particles/x"]
    with h5py.File(w / "format" / ck, "a") as f:
        f.attrs["format"] = 99
    (w / "nockpt" / ck).unlink()
    snap = w / "badsnap" / "snapshots" / "snapshot_000000.h5"
    os.truncate(snap, 3000)
    (w / "afile").write_text("a file, not a directory\n")
    (w / "syntax.toml").write_text('case = "hydrostatic"\nspacing_m = = 1\n')
    (w / "misspelt.toml").write_text('case = "dam-break"\n[fluid]\nyield_stres_pa = 3\n')
    (w / "nocase.toml").write_text("[fluid]\nviscosity_pa_s = 1.0\n")
    (w / "locked").mkdir()
    locked = _lock(w / "locked")
    yield w, locked
    _unlock(w / "locked")


def _listing(w: Path) -> set[str]:
    return {str(p.relative_to(w)) for p in w.rglob("*")}


def _check(name: str, status, stdout, stderr, want: list[str]) -> str:
    """The checks of one bad input's outcome; returns the message."""
    assert status == 2, (name, status, stderr)
    assert stdout == "", (name, stdout)
    assert "Traceback" not in stderr, (name, stderr)
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("parsph: error: "), (name, stderr)
    for s in want:
        assert s in lines[0], (name, s, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def one_rank(work):
    """Every bad command line as its own one-rank process (two at a time); the work
    directory is unchanged after all of them."""
    w, _ = work
    before = _listing(w)

    def launch(item):
        name, args, _, env = item
        e = mpirun.test_env()
        e.update(env)
        proc = subprocess.run([PYTHON, "-m", "parsph.cli", *args], cwd=w, env=e, capture_output=True,
                              text=True, timeout=120)
        return name, proc

    todo = [b for b in ONE_RANK if work[1] or b[0] != "--out not writable"]
    with ThreadPoolExecutor(2) as pool:
        results = dict(pool.map(launch, todo))
    assert _listing(w) == before  # nothing created, nothing removed
    return results


@pytest.mark.parametrize("name,args,want,env", ONE_RANK, ids=[b[0] for b in ONE_RANK])
def test_bad_run_one_rank(work, one_rank, name, args, want, env):
    if name == "--out not writable" and not work[1]:
        pytest.skip("cannot make a directory unwritable on this file system")
    r = one_rank[name]
    print(f"\n  {' '.join(args)}\n  -> {r.stderr.strip()} (exit {r.returncode})")
    _check(name, r.returncode, r.stdout, r.stderr, want)


@pytest.fixture(scope="module")
def two_ranks(work, tmp_path_factory):
    """Every bad command line through parsph.cli.main on two ranks, in one launch."""
    w, _ = work
    d = tmp_path_factory.mktemp("two")
    todo = [b for b in BAD_RUNS if work[1] or b[0] != "--out not writable"]
    (d / "in.json").write_text(json.dumps([{"name": n, "args": a, "env": e} for n, a, _, e in todo]))
    before = _listing(w)
    r = run_command([mpiexec(), "-n", "2", PYTHON, "-m", "mpi4py", str(MPI_SCRIPTS / "bad_inputs.py"),
                     str(d / "in.json"), str(d / "out.json")], timeout=300, cwd=w)
    assert r.returncode == 0, r.stderr
    assert _listing(w) == before
    return {x["name"]: x for x in json.loads((d / "out.json").read_text())}


@pytest.mark.mpi
@pytest.mark.parametrize("name,args,want,env", BAD_RUNS, ids=[b[0] for b in BAD_RUNS])
def test_bad_run_two_ranks(work, one_rank, two_ranks, name, args, want, env):
    """Status 2 on both ranks, the message from rank 0 alone, and the same message as
    on one rank (but for the rank count and the memory of the ranks)."""
    if name == "--out not writable" and not work[1]:
        pytest.skip("cannot make a directory unwritable on this file system")
    r = two_ranks[name]
    print(f"\n  2 ranks: {' '.join(args)}\n  -> {r['stderr'][0].strip()} (exit {r['status']})")
    assert r["status"] == [2, 2], (name, r)
    assert r["stderr"][1] == "" and r["stdout"] == ["", ""], (name, r)
    line = _check(name, 2, r["stdout"][0], r["stderr"][0], want)
    if name in one_rank and not name.startswith("mem:"):
        assert line == one_rank[name].stderr.strip()


@pytest.mark.mpi
@pytest.mark.parametrize("name", LAUNCHED)
def test_bad_run_own_mpiexec_launch(work, name):
    """A few bad inputs as real ``mpiexec -n 2`` launches: every rank exits with status
    2 (mpiexec passes it on), within the timeout (no rank left waiting), and the
    message is printed once."""
    w, _ = work
    _, args, want, env = next(b for b in BAD_RUNS if b[0] == name)
    r = run_command([mpiexec(), "-n", "2", PYTHON, "-m", "mpi4py", "-m", "parsph.cli", *args],
                    timeout=120, cwd=w)
    _check(name, r.returncode, r.stdout, r.stderr, want)


def test_at_least_thirty_distinct_bad_inputs():
    assert len({b[0] for b in BAD_RUNS}) == len(BAD_RUNS)
    assert len({tuple(b[1]) for b in BAD_RUNS}) == len(BAD_RUNS)
    assert len(ONE_RANK) >= 30


# ---------------------------------------------------------------------------
# the run directory
# ---------------------------------------------------------------------------


@pytest.fixture
def fake_simulation(monkeypatch):
    calls = []
    fake = types.ModuleType("parsph.simulation")
    fake.run = lambda cfg, out, comm, restart=False: calls.append((cfg, Path(out)))
    monkeypatch.setitem(sys.modules, "parsph.simulation", fake)
    return calls


def test_overwrite_replaces_the_earlier_run_only(tmp_path, real_run, fake_simulation, capsys):
    out = tmp_path / "run"
    shutil.copytree(real_run, out)
    (out / "vtk").mkdir()
    (out / "vtk" / "snapshot_000000.vtu").write_text("old")
    (out / "notes.txt").write_text("mine")
    before = sorted(p.name for p in out.iterdir())
    assert cli.main(["run", "poiseuille-bingham", "--out", str(out)]) == 2
    assert "holds an earlier run" in capsys.readouterr().err and not fake_simulation
    assert sorted(p.name for p in out.iterdir()) == before
    assert cli.main(["run", "poiseuille-bingham", "--out", str(out), "--overwrite"]) == 0
    assert fake_simulation == [(load_config("poiseuille-bingham"), out)]
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_empty_or_new_run_directory_is_used(tmp_path, fake_simulation):
    (tmp_path / "empty").mkdir()
    assert cli.main(["run", "hydrostatic", "--out", str(tmp_path / "empty")]) == 0
    assert cli.main(["run", "hydrostatic", "--out", str(tmp_path / "a" / "b")]) == 0
    assert len(fake_simulation) == 2 and not (tmp_path / "a").exists()  # the run creates it


# ---------------------------------------------------------------------------
# the estimates
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("case,sets", [
    ("hydrostatic", []), ("hydrostatic", ["spacing_m=0.0073", "geometry.box_width_m=0.13"]),
    ("poiseuille-bingham", []), ("poiseuille-bingham", ["spacing_m=0.0031", "geometry.length_m=0.0173", "geometry.depth_m=0.02"]),
    ("dam-break", []), ("dam-break", ["spacing_m=0.0037", "geometry.tank_length_m=0.53"]),
    ("shear-fibre", []), ("slump-mix1", []), ("slump-mix2", ["spacing_m=0.0185"]),
    ("slump-mix1", ["geometry.lift_time_s=0"]), ("jring-mix1", []), ("jring-mix2", ["spacing_m=0.015"]),
    ("lbox-mix1", []), ("lbox-mix2", ["spacing_m=0.0185"]),
    ("lbox-mix1", ["geometry.gate_lift_time_s=0", "geometry.bars=2", "spacing_m=0.01"]),
])
def test_estimate_matches_the_builder(case, sets):
    """The particle counts a case estimates without building them against the counts
    its builder gives: exact for the lattice boxes, within 1% (fluid) and 6% (walls)
    for the slump's curved cone and plate; the L-box's mix exactly, its walls within 10%."""
    cfg = load_config(case, sets)
    est = BUILDERS[case].estimate(cfg)
    _, fields = BUILDERS[case].setup(cfg)
    wall = int((fields["kind"] == WALL).sum())
    fluid = len(fields["kind"]) - wall
    if case.startswith(("slump", "jring")):
        assert abs(est.fluid / fluid - 1) < 0.01 and abs(est.wall / wall - 1) < 0.06, (est, fluid, wall)
    elif case.startswith("lbox"):
        assert est.fluid == fluid and abs(est.wall / wall - 1) < 0.1, (est, fluid, wall)
    else:
        assert (est.fluid, est.wall) == (fluid, wall)
    x = fields["x"][fields["kind"] != WALL]
    extent = x.max(axis=0) - x.min(axis=0) + cfg.spacing_m
    np.testing.assert_allclose(est.fluid_extent_m, extent, rtol=0.1)


@pytest.mark.parametrize("case", sorted(BUILDERS))
def test_estimate_of_a_spacing_far_too_fine_is_capped_without_a_warning(case):
    """A spacing of 1e-160 m: every count overflows a double; the estimate caps it (the
    preflight then refuses the run) and prints no RuntimeWarning on the way."""
    cfg = load_config(case, spacing=1e-160)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = BUILDERS[case].estimate(cfg)
    assert est.fluid >= 1e29 and 0 <= est.wall <= 1e31


def test_planned_snapshots_and_bytes_against_a_real_run(real_run):
    """One step of the channel writes two snapshots (t = 0 and the end); the planned
    bytes cover what the run directory holds."""
    cfg = load_config("poiseuille-bingham", ["solver.max_steps=1"])
    snaps = sorted((real_run / "snapshots").glob("*.h5"))
    assert preflight.planned_snapshots(cfg) == len(snaps) == 2
    used = sum(p.stat().st_size for p in real_run.rglob("*") if p.is_file())
    need = preflight.planned_output_bytes(cfg, 2016)
    assert used <= need
    # the per-particle figures are those of this run to within 10% (its checkpoint
    # holds every field; a snapshot fewer)
    assert snaps[0].stat().st_size / 2016 == pytest.approx(preflight.SNAPSHOT_BYTES_PER_PARTICLE, rel=0.1)
    ck = (real_run / "checkpoint.h5").stat().st_size / 2016
    assert ck <= preflight.CHECKPOINT_BYTES_PER_PARTICLE * 1.1


def test_planned_snapshots_count():
    cfg = load_config("hydrostatic", ["end_time_s=1.0", "output.interval_s=0.1"])
    assert preflight.planned_snapshots(cfg) == 12              # k = 0..10 and the end
    assert preflight.planned_snapshots(cfg, 0.45, 30) == 7     # k = 5..10 and the end
    assert preflight.planned_snapshots(cfg.updated({"solver.max_steps": 4})) == 5
    assert preflight.planned_snapshots(cfg.updated({"solver.max_steps": 4}), 0.2, 3) == 1
    n = 10_000
    assert preflight.planned_output_bytes(cfg, n) == (
        12 * (preflight.SNAPSHOT_BYTES_PER_PARTICLE * n + preflight.XDMF_BYTES_PER_SNAPSHOT)
        + (2 * preflight.CHECKPOINT_BYTES_PER_PARTICLE + preflight.FINAL_STATE_BYTES_PER_PARTICLE) * n
        + preflight.SMALL_FILES_BYTES)
    # the checkpoint holds the viscous prediction too with the option
    with_prediction = cfg.updated({"solver.rheology_from_prediction": True})
    assert preflight.planned_output_bytes(with_prediction, n) - preflight.planned_output_bytes(cfg, n) == (
        2 * preflight.PREDICTION_BYTES_PER_PARTICLE * n)


def test_disk_check_against_the_file_system(tmp_path, monkeypatch):
    """The free space comes from shutil.disk_usage of the nearest existing directory;
    a run is refused when its planned bytes exceed it."""
    from mpi4py import MPI

    cfg = load_config("hydrostatic")
    need = preflight.planned_output_bytes(cfg, 6512)
    usage = types.SimpleNamespace(total=10 ** 12, used=0, free=int(need) - 1)
    seen = []
    monkeypatch.setattr(preflight.shutil, "disk_usage", lambda p: seen.append(Path(p)) or usage)
    with pytest.raises(ConfigError, match=r"too little disk: the run plans 12 snapshots of 6512 "
                                          r"particles .* about 10\.9 MB with the checkpoints, and "
                                          r"10\.9 MB is free there"):
        preflight.new_run(cfg, tmp_path / "x" / "y", MPI.COMM_SELF)
    assert seen == [tmp_path]
    usage.free = int(need) + 1
    preflight.new_run(cfg, tmp_path / "x" / "y", MPI.COMM_SELF)


def test_rank_count_check():
    cfg = load_config("slump-mix1", TINY_CONE)
    preflight.check_plan(cfg, 1)
    with pytest.raises(ConfigError, match=r"^ranks = 2 \(mpiexec -n 2\): too many"):
        preflight.check_plan(cfg, 2)
    # the channel of the 4-rank test of tests/test_isph_mpi.py: 6 layers along x
    chan = load_config("poiseuille-bingham")
    preflight.check_plan(chan, 6)
    with pytest.raises(ConfigError, match=r"6 particle layers along parallel.axis = 0; at most 6"):
        preflight.check_plan(chan, 7)
    preflight.check_plan(chan.updated({"parallel.axis": 1}), 18)  # 50 layers, 1800 particles


# ---------------------------------------------------------------------------
# damaged HDF5 files
# ---------------------------------------------------------------------------


def test_checkpoint_checks(real_run, tmp_path):
    info = check_checkpoint(real_run / "checkpoint.h5")
    assert info["particles"] == 2016 and info["step"] == 1 and info["ranks"] == 1
    src = (real_run / "checkpoint.h5").read_bytes()
    cases = {
        "truncated.h5": (src[: len(src) // 3], r"truncated: \d+ of the \d+ bytes its HDF5 header records"),
        "noise.h5": (np.random.default_rng(1).bytes(4096), r"not an HDF5 file \(no HDF5 signature in its 4096 bytes\)"),
        "empty.h5": (b"", r"empty \(0 bytes\), not an HDF5 file"),
    }
    for name, (data, msg) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(H5FileError, match=f"^{tmp_path / name}: {msg}"):
            check_checkpoint(tmp_path / name)
    with pytest.raises(H5FileError, match=r": no such file$"):
        check_checkpoint(tmp_path / "missing.h5")
    for edit, msg in ((lambda f: f["particles"].__delitem__("v"), "no dataset 'particles/v'"),
                      (lambda f: f["run"].__delitem__("history_json"), "no dataset 'run/history_json'"),
                      (lambda f: f.attrs.__delitem__("rng"), "no attribute 'rng'"),
                      (lambda f: f.attrs.__setitem__("schedule", "{oops"), "attribute 'schedule' is not valid JSON"),
                      (lambda f: f.attrs.__setitem__("particles", 2017),
                       r"has shape \(2016,( 3)?\), expected \(2017,( 3)?\) \(one row per particle\)"),
                      (lambda f: f.attrs.__setitem__("format", 2), "checkpoint format 2, this parsph reads format 1")):
        p = tmp_path / "edited.h5"
        shutil.copy(real_run / "checkpoint.h5", p)
        with h5py.File(p, "a") as f:
            edit(f)
        with pytest.raises(H5FileError, match=msg):
            check_checkpoint(p)
    p = tmp_path / "ids.h5"
    shutil.copy(real_run / "checkpoint.h5", p)
    with h5py.File(p, "a") as f:
        f["particles/id"][0] = 5
    with pytest.raises(H5FileError, match=r"the particle ids are not exactly 0\.\.2015"):
        check_checkpoint(p)


def test_snapshot_readers_name_the_file(real_run, tmp_path):
    snap = real_run / "snapshots" / "snapshot_000000.h5"
    assert read_snapshot(snap)["x"].shape == (2016, 3)
    bad = tmp_path / "snap.h5"
    bad.write_bytes(snap.read_bytes()[:5000])
    with pytest.raises(H5FileError, match=f"^{bad}: truncated"):
        read_snapshot(bad)
    with h5py.File(tmp_path / "nox.h5", "w") as f:
        f.attrs.update(time_s=0.0, step=0, particles=3)
        f["x"] = np.zeros((3, 3))
        f["v"] = np.zeros((3, 3))
    with pytest.raises(H5FileError, match="no dataset 'kind'; not a complete parsph snapshot"):
        read_snapshot(tmp_path / "nox.h5")
    with pytest.raises(H5FileError, match="no dataset 'x'"):
        read_snapshot(real_run / "checkpoint.h5")  # a checkpoint is not a snapshot
    with pytest.raises(RunReadError, match=f"^{bad}: truncated"):
        load_fibres(bad)
    with open_h5(snap) as f:
        assert f.attrs["particles"] == 2016


@pytest.mark.parametrize("command", [["export-vtk"], ["render", "--no-animation"],
                                     ["orientation", "--normal", "1,0,0", "--point", "0,0,0"]])
def test_analysis_commands_on_damaged_files(real_run, tmp_path, command):
    """The analysis commands on a run whose last snapshot and final state are damaged:
    exit 2 and one line naming the file and what is wrong."""
    d = tmp_path / "run"
    shutil.copytree(real_run, d)
    last = sorted((d / "snapshots").glob("*.h5"))[-1]
    os.truncate(last, 2000)
    (d / "final_state.h5").write_bytes(b"\x00" * 1000)
    r = run_command([PYTHON, "-m", "parsph.cli", command[0], str(d), *command[1:]], timeout=300)
    broken = d / "final_state.h5" if command[0] == "orientation" else last
    what = "not an HDF5 file" if command[0] == "orientation" else "truncated: 2000 of the"
    line = _check(command[0], r.returncode, r.stdout, r.stderr, [f"{broken}: {what}"])
    print(f"\n  parsph {command[0]} -> {line}")


def test_agree_tells_every_rank():
    """The verdict of rank 0 (here the only rank): its result, its ConfigError, or its
    crash, re-raised as it was."""
    from mpi4py import MPI

    assert preflight.agree(MPI.COMM_SELF, lambda: {"particles": 3}) == {"particles": 3}

    def refuse():
        raise ConfigError("x = 1: must be 2", "x")

    with pytest.raises(ConfigError, match=r"^x = 1: must be 2$") as e:
        preflight.agree(MPI.COMM_SELF, refuse)
    assert e.value.key == "x"
    with pytest.raises(ZeroDivisionError):
        preflight.agree(MPI.COMM_SELF, lambda: 1 / 0)

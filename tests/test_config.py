"""The configuration system (parsph.config) and the command line (parsph.cli).

Every bad input must give exactly one expected message; the CLI must turn it into
``parsph: error: <message>`` on stderr and exit status 2, on one rank and on two.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pickle
import re
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from parsph import cli, preflight
from parsph.config import (
    CASES,
    SCHEMA,
    Config,
    ConfigError,
    Param,
    Vector,
    case_params,
    config_from_dict,
    dumps_toml,
    load_config,
    parse_value,
    register_case,
)

from mpirun import mpiexec, run_command

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


def _run(cmd: list[str], cwd: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return run_command(cmd, timeout, cwd=cwd)


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return _run([PYTHON, "-m", "parsph.cli", *args], cwd=cwd)


def _error(case_or_path, overrides=(), **kw) -> str:
    with pytest.raises(ConfigError) as exc:
        load_config(case_or_path, overrides, **kw)
    return exc.value.message


# ---------------------------------------------------------------------------
# defaults
# ---------------------------------------------------------------------------


CASE_DEFAULTS = {
    "hydrostatic": {
        "spacing_m": 0.01, "end_time_s": 1.0, "fluid.density_kg_m3": 1000.0,
        "fluid.viscosity_pa_s": 1.0, "fluid.yield_stress_pa": 0.0,
        "gravity_m_s2": (0.0, 0.0, -9.81),
        "geometry.column_height_m": 0.2, "geometry.box_width_m": 0.1,
    },
    "poiseuille-bingham": {
        "spacing_m": 0.002, "end_time_s": 0.6, "fluid.density_kg_m3": 1000.0,
        "fluid.viscosity_pa_s": 10.0, "fluid.yield_stress_pa": 0.0,
        "gravity_m_s2": (0.0, 0.0, 0.0),
        "geometry.half_width_m": 0.05, "geometry.length_m": 0.012, "geometry.depth_m": 0.012,
        "geometry.body_force_m_s2": 1.0,
    },
    "dam-break": {
        "spacing_m": 0.005, "end_time_s": 0.25, "fluid.density_kg_m3": 1000.0,
        "fluid.viscosity_pa_s": 1e-3, "fluid.yield_stress_pa": 0.0,
        "gravity_m_s2": (0.0, 0.0, -9.81),
        "geometry.column_width_m": 0.1, "geometry.column_height_m": 0.2,
        "geometry.tank_length_m": 0.6, "geometry.tank_depth_m": 0.05,
    },
}

SCHEMA_DEFAULTS = {
    "h_over_dx": 1.3, "seed": 1, "fluid.regularisation_s": 1e5, "fluid.viscosity_cap_pa_s": 0.0,
    "solver.cfl": 0.2, "solver.dt_max_s": 1e-2, "solver.pressure_rtol": 1e-8,
    "solver.viscous_rtol": 1e-8, "solver.cg_maxiter": 5000, "solver.free_surface_threshold": 2.2,
    "solver.shifting": 2.0, "solver.shifting_speed": "own", "solver.density_relaxation": 0.01, "solver.picard_iterations": 1, "solver.max_steps": 0,
    "solver.preconditioner": "two-level", "solver.incremental_projection": True,
    "solver.rheology_from_prediction": False, "solver.surface_offset": "kernel-sum",
    "solver.free_surface_hysteresis": 0.15, "solver.surface_weight_floor": 0.05,
    "solver.neighbour_skin": 0.0, "walls.slip": False,
    "output.interval_s": 0.1, "output.checkpoint_interval_s": 1.0, "output.quiet": False,
    "parallel.axis": 0,
    "parallel.rebalance_threshold": 1.1,
}


def test_registered_cases():
    assert list(CASES) == ["hydrostatic", "poiseuille-bingham", "dam-break", "shear-fibre", "slump-mix1", "slump-mix2", "slump-bingham", "jring-mix1", "jring-mix2", "lbox-mix1", "lbox-mix2"]
    for info in CASES.values():
        assert info.description and "\n" not in info.description


@pytest.mark.parametrize("case", list(CASE_DEFAULTS))
def test_defaults_per_case(case):
    cfg = load_config(case)
    assert cfg.case == case
    for key, want in {**SCHEMA_DEFAULTS, **CASE_DEFAULTS[case]}.items():
        got = cfg.get(key)
        assert got == want and type(got) is type(want), (key, got, want)
    geometry = {k.split(".", 1)[1] for k in CASE_DEFAULTS[case] if k.startswith("geometry.")}
    assert set(cfg.to_dict()["geometry"]) == geometry


def test_attribute_access_and_get_agree():
    cfg = load_config("dam-break")
    assert cfg.fluid.yield_stress_pa == cfg.get("fluid.yield_stress_pa") == 0.0
    assert cfg.geometry.column_width_m == cfg.get("geometry.column_width_m") == 0.1
    assert cfg.spacing_m == cfg.get("spacing_m") == 0.005
    assert cfg.solver.cg_maxiter == 5000 and isinstance(cfg.solver.cg_maxiter, int)
    with pytest.raises(ConfigError, match=r"unknown key 'fluid\.yield'; did you mean 'fluid\.yield_stress_pa'\?"):
        cfg.get("fluid.yield")


def test_every_schema_key_documented():
    for p in SCHEMA:
        assert p.doc and "\n" not in p.doc, p.key
        # the unit is in the key name for dimensional quantities
        suffix = {"m": "_m", "s": "_s", "Pa": "_pa", "Pa s": "_pa_s", "kg/m^3": "_kg_m3",
                  "m/s^2": "_m_s2"}.get(p.unit)
        if suffix:
            assert p.key.endswith(suffix), p.key


# ---------------------------------------------------------------------------
# the Config object
# ---------------------------------------------------------------------------


def test_config_is_frozen_hashable_keyword_only():
    a = load_config("hydrostatic")
    b = load_config("hydrostatic")
    assert a == b and hash(a) == hash(b)
    assert len({a, b, load_config("hydrostatic", ["seed=2"])}) == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.spacing_m = 0.1
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.fluid.viscosity_pa_s = 3.0
    with pytest.raises(TypeError):
        Config(*[getattr(a, f.name) for f in dataclasses.fields(a)])
    # keyword construction validates like everything else
    kw = {f.name: getattr(a, f.name) for f in dataclasses.fields(a)}
    assert Config(**kw) == a
    with pytest.raises(ConfigError, match=r"^h_over_dx = 3\.0: must be in \[1, 2\]"):
        dataclasses.replace(a, h_over_dx=3.0)
    with pytest.raises(ConfigError, match=r"^fluid\.viscosity_pa_s = -1\.0: must be >= 0"):
        dataclasses.replace(a.fluid, viscosity_pa_s=-1)


def test_to_dict_is_plain_and_json():
    cfg = load_config("poiseuille-bingham", ["fluid.yield_stress_pa=0.5"])
    d = cfg.to_dict()
    assert d["fluid"]["yield_stress_pa"] == 0.5
    assert d["gravity_m_s2"] == [0.0, 0.0, 0.0]
    assert json.loads(json.dumps(d)) == d
    assert config_from_dict(d) == cfg
    assert list(d)[:6] == ["case", "spacing_m", "end_time_s", "h_over_dx", "gravity_m_s2", "seed"]


def test_pickle_round_trip():
    cfg = load_config("dam-break", ["walls.slip=true"])
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert pickle.loads(pickle.dumps(cfg.geometry)) == cfg.geometry


def test_updated_validates():
    cfg = load_config("dam-break")
    new = cfg.updated({"fluid.yield_stress_pa": 16})
    assert new.fluid.yield_stress_pa == 16.0 and cfg.fluid.yield_stress_pa == 0.0
    with pytest.raises(ConfigError, match=r"^solver\.cfl = 2\.0: must be in \(0, 1\]"):
        cfg.updated({"solver.cfl": 2.0})


# ---------------------------------------------------------------------------
# precedence
# ---------------------------------------------------------------------------


def test_precedence(tmp_path):
    f = tmp_path / "mix.toml"
    f.write_text('case = "dam-break"\nspacing_m = 0.004\nend_time_s = 0.5\nseed = 7\n'
                 '[fluid]\nviscosity_pa_s = 2.0\nyield_stress_pa = 3.0\n')
    # schema default < case default
    assert load_config("dam-break").fluid.viscosity_pa_s == 1e-3
    assert load_config("dam-break").solver.cfl == 0.2
    # case default < TOML file
    cfg = load_config(str(f))
    assert (cfg.fluid.viscosity_pa_s, cfg.spacing_m, cfg.end_time_s, cfg.seed) == (2.0, 0.004, 0.5, 7)
    assert cfg.fluid.density_kg_m3 == 1000.0  # not in the file: the case's
    # TOML file < --set (the last --set of a key wins)
    cfg = load_config(str(f), ["fluid.viscosity_pa_s=5", "spacing_m=0.003", "fluid.viscosity_pa_s=6"])
    assert (cfg.fluid.viscosity_pa_s, cfg.fluid.yield_stress_pa, cfg.spacing_m) == (6.0, 3.0, 0.003)
    # --set < --spacing / --end-time
    cfg = load_config(str(f), ["spacing_m=0.003", "end_time_s=0.1"], spacing=0.002, end_time=0.2)
    assert (cfg.spacing_m, cfg.end_time_s) == (0.002, 0.2)
    # a bad value in the file that a later source replaces is not an error
    f.write_text('case = "dam-break"\n[fluid]\nviscosity_pa_s = -2.0\n')
    assert load_config(str(f), ["fluid.viscosity_pa_s=1"]).fluid.viscosity_pa_s == 1.0


def test_override_value_parsing():
    cfg = load_config("hydrostatic", ["gravity_m_s2=0,0,-1", "walls.slip=true", "seed=12",
                                      "solver.cfl=0.3", "output.quiet = false"])
    assert cfg.gravity_m_s2 == (0.0, 0.0, -1.0)
    assert cfg.walls.slip is True and cfg.output.quiet is False
    assert cfg.seed == 12 and cfg.solver.cfl == 0.3
    assert load_config("hydrostatic", ["gravity_m_s2=[1, 2, 3]"]).gravity_m_s2 == (1.0, 2.0, 3.0)
    assert load_config("hydrostatic", ["gravity_m_s2=[1, 2, 3,]"]).gravity_m_s2 == (1.0, 2.0, 3.0)
    assert load_config("hydrostatic", ["case=hydrostatic"]).case == "hydrostatic"
    assert parse_value("1e-3") == 0.001
    assert parse_value("abc") == "abc"
    assert parse_value("a,b") == ["a", "b"]
    assert parse_value("[a, 1]") == ["a", 1]
    assert parse_value("'quoted'") == "quoted"
    assert parse_value("1\nfoo = 2") == "1\nfoo = 2"  # one value, not a TOML document


# ---------------------------------------------------------------------------
# bad inputs: exactly the expected message
# ---------------------------------------------------------------------------

BAD_OVERRIDES = [
    # unknown keys, with and without a suggestion
    ("hydrostatic", ["fluid.viscosty_pa_s=1"],
     "unknown key 'fluid.viscosty_pa_s'; did you mean 'fluid.viscosity_pa_s'?"),
    ("hydrostatic", ["spacing=0.01"], "unknown key 'spacing'; did you mean 'spacing_m'?"),
    ("hydrostatic", ["solver.cg_max_iter=10"],
     "unknown key 'solver.cg_max_iter'; did you mean 'solver.cg_maxiter'?"),
    ("hydrostatic", ["walls.friction=1"], "unknown key 'walls.friction'; keys in [walls]: slip, keep_mix_out"),
    # unknown sections
    ("hydrostatic", ["flud.viscosity_pa_s=1"],
     "unknown section 'flud' in key 'flud.viscosity_pa_s'; did you mean 'fluid.viscosity_pa_s'?"),
    ("hydrostatic", ["numerics.order=2"],
     "unknown section 'numerics' in key 'numerics.order'; "
     "tables are: fluid, solver, walls, fibres, output, parallel, geometry"),
    ("hydrostatic", ["walls=true"], "'walls' is a table, not a key; its keys: slip, keep_mix_out"),
    # a geometry key of another case
    ("hydrostatic", ["geometry.tank_length_m=1"],
     "unknown key 'geometry.tank_length_m' for case 'hydrostatic'; "
     "its geometry keys: column_height_m, box_width_m"),
    # wrong types
    ("hydrostatic", ["spacing_m=abc"], "spacing_m = 'abc': expected a number (m)"),
    ("hydrostatic", ["spacing_m=true"], "spacing_m = true: expected a number (m)"),
    ("hydrostatic", ["end_time_s=inf"], "end_time_s = inf: must be a finite number (s)"),
    ("hydrostatic", ["walls.slip=1"], "walls.slip = 1: expected true or false"),
    ("hydrostatic", ["output.quiet=yes"], "output.quiet = 'yes': expected true or false"),
    ("hydrostatic", ["solver.cg_maxiter=100.5"], "solver.cg_maxiter = 100.5: expected an integer"),
    ("hydrostatic", ["solver.cg_maxiter=100.0"], "solver.cg_maxiter = 100.0: expected an integer"),
    ("hydrostatic", ["seed=one"], "seed = 'one': expected an integer"),
    ("hydrostatic", ["gravity_m_s2=0,-9.81"], "gravity_m_s2 = [0, -9.81]: expected 3 numbers (m/s^2)"),
    ("hydrostatic", ["gravity_m_s2=-9.81"], "gravity_m_s2 = -9.81: expected 3 numbers (m/s^2)"),
    ("hydrostatic", ["gravity_m_s2=0,0,down"],
     "gravity_m_s2 = [0, 0, 'down']: expected 3 numbers (m/s^2)"),
    # out of range
    ("hydrostatic", ["fluid.viscosity_pa_s=-3"],
     "fluid.viscosity_pa_s = -3.0: must be >= 0 (plastic viscosity, Pa s)"),
    ("hydrostatic", ["fluid.density_kg_m3=0"], "fluid.density_kg_m3 = 0.0: must be > 0 (density, kg/m^3)"),
    ("hydrostatic", ["solver.cfl=0"], "solver.cfl = 0.0: must be in (0, 1] (CFL number)"),
    ("hydrostatic", ["solver.cfl=1.5"], "solver.cfl = 1.5: must be in (0, 1] (CFL number)"),
    ("hydrostatic", ["h_over_dx=0.9"],
     "h_over_dx = 0.9: must be in [1, 2] (smoothing length over particle spacing)"),
    ("hydrostatic", ["h_over_dx=2.5"],
     "h_over_dx = 2.5: must be in [1, 2] (smoothing length over particle spacing)"),
    ("hydrostatic", ["solver.pressure_rtol=1"],
     "solver.pressure_rtol = 1.0: must be in (0, 1) (relative residual of the pressure CG)"),
    ("hydrostatic", ["solver.cg_maxiter=0"],
     "solver.cg_maxiter = 0: must be >= 1 (most CG iterations per solve)"),
    ("hydrostatic", ["parallel.axis=3"],
     "parallel.axis = 3: must be one of 0, 1, 2 (axis of the slab decomposition)"),
    ("hydrostatic", ["parallel.rebalance_threshold=0.9"],
     "parallel.rebalance_threshold = 0.9: must be >= 1 "
     "(max/mean particles per rank above which the slabs are recut)"),
    ("hydrostatic", ["geometry.box_width_m=-0.1"],
     "geometry.box_width_m = -0.1: must be > 0 (width of the square box, m)"),
    # cross-key checks
    ("hydrostatic", ["spacing_m=0.5", "geometry.box_width_m=0.3"],
     "spacing_m = 0.5: larger than the domain (smallest geometry length 0.2 m); must be at most 0.02 m"),
    ("hydrostatic", ["spacing_m=0.03", "geometry.box_width_m=0.3"],
     "spacing_m = 0.03: too coarse for the domain (smallest geometry length 0.2 m, "
     "at least 10 particles across); must be at most 0.02 m"),
    ("dam-break", ["geometry.column_width_m=0.7"],
     "geometry.column_width_m = 0.7: must be smaller than geometry.tank_length_m = 0.6 "
     "(the column stands in the tank)"),
    ("poiseuille-bingham", ["geometry.depth_m=0.01"],
     "geometry.depth_m = 0.01: a periodic length must be at least two kernel supports, "
     "4 h = 0.0104 m at spacing_m = 0.002, h_over_dx = 1.3"),
    ("hydrostatic", ["fluid.viscosity_cap_pa_s=0.5"],
     "fluid.viscosity_cap_pa_s = 0.5: below the plastic viscosity fluid.viscosity_pa_s = 1.0; "
     "must be 0 (no cap) or >= 1.0 (Pa s)"),
    # malformed overrides and the case
    ("hydrostatic", ["fluid.viscosity_pa_s"],
     "override 'fluid.viscosity_pa_s': expected key=value, e.g. fluid.yield_stress_pa=16"),
    ("hydrostatic", ["=3"], "override '=3': expected key=value, e.g. fluid.yield_stress_pa=16"),
    ("hydrostatic", ["case=dam-break"],
     "case = 'dam-break': the case is chosen by the CASE argument (or the 'case' key of a TOML "
     "file), not by an override"),
]


@pytest.mark.parametrize("case,overrides,message", BAD_OVERRIDES,
                         ids=[" ".join(o) for _, o, _ in BAD_OVERRIDES])
def test_bad_override_message(case, overrides, message):
    assert _error(case, overrides) == message


def test_first_error_in_schema_order():
    # several bad values: the first in schema order is reported, whatever the --set order
    msg = _error("hydrostatic", ["solver.cfl=7", "fluid.viscosity_pa_s=-1", "spacing_m=-1"])
    assert msg == "spacing_m = -1.0: must be > 0 (particle spacing dx, m)"
    # an unknown key is reported before any bad value
    msg = _error("hydrostatic", ["spacing_m=-1", "fluid.viscosty_pa_s=1"])
    assert msg.startswith("unknown key 'fluid.viscosty_pa_s'")


def test_bad_spacing_and_end_time_arguments():
    assert _error("hydrostatic", spacing=-0.01) == "spacing_m = -0.01: must be > 0 (particle spacing dx, m)"
    assert _error("hydrostatic", end_time=0) == "end_time_s = 0.0: must be > 0 (simulated time, s)"
    assert _error("hydrostatic", spacing="abc") == "spacing_m = 'abc': expected a number (m)"
    # --spacing beats a good --set, and is checked against the domain
    assert _error("hydrostatic", ["spacing_m=0.005"], spacing=1.0) == (
        "spacing_m = 1.0: larger than the domain (smallest geometry length 0.1 m); must be at most 0.01 m")


@pytest.mark.parametrize("name,message", [
    ("hydrostatc", "unknown case 'hydrostatc'; did you mean 'hydrostatic'?"),
    ("dam_break", "unknown case 'dam_break'; did you mean 'dam-break'?"),
    ("ring", "unknown case 'ring'; built-in cases: dam-break, hydrostatic, jring-mix1, jring-mix2, lbox-mix1, lbox-mix2, poiseuille-bingham, shear-fibre, slump-bingham, slump-mix1, slump-mix2"),
])
def test_unknown_case(name, message):
    assert _error(name) == message


def test_toml_file_errors(tmp_path):
    def write(name, text):
        p = tmp_path / name
        p.write_text(text)
        return str(p)

    f = write("syntax.toml", 'case = "dam-break"\n[fluid]\nviscosity_pa_s = \n')
    assert _error(f) == f"{f}, line 3, column 18: invalid TOML: Invalid value"
    f = write("table.toml", 'case = "dam-break"\n[fluid\n')
    assert _error(f) == f"{f}, line 2, column 7: invalid TOML: Expected ']' at the end of a table declaration"
    f = write("geo.toml", 'case = "hydrostatic"\n[geometry]\ncolumn_height_m = 0.3\ncolumn_width_m = 0.1\n')
    assert _error(f) == (f"{f}: unknown key 'geometry.column_width_m' for case 'hydrostatic'; "
                         "did you mean 'geometry.box_width_m'?")
    f = write("nocase.toml", "[fluid]\nviscosity_pa_s = 1.0\n")
    assert _error(f) == (f"{f}: missing top-level key 'case' naming the built-in case it specialises "
                         "(one of: hydrostatic, poiseuille-bingham, dam-break, shear-fibre, slump-mix1, slump-mix2, slump-bingham, jring-mix1, jring-mix2, lbox-mix1, lbox-mix2)")
    f = write("badcase.toml", 'case = "dam_break"\n')
    assert _error(f) == f"{f}: case = 'dam_break': unknown case; did you mean 'dam-break'?"
    f = write("neg.toml", 'case = "dam-break"\n[fluid]\nviscosity_pa_s = -2\n')
    assert _error(f) == f"{f}: fluid.viscosity_pa_s = -2.0: must be >= 0 (plastic viscosity, Pa s)"
    f = write("section.toml", 'case = "dam-break"\n[flud]\nviscosity_pa_s = 3\n')
    assert _error(f) == (f"{f}: unknown section 'flud' in key 'flud.viscosity_pa_s'; "
                         "did you mean 'fluid.viscosity_pa_s'?")
    f = write("int.toml", 'case = "dam-break"\n[solver]\ncg_maxiter = 1e4\n')
    assert _error(f) == f"{f}: solver.cg_maxiter = 10000.0: expected an integer"
    f = write("bool.toml", 'case = "dam-break"\n[walls]\nslip = 0\n')
    assert _error(f) == f"{f}: walls.slip = 0: expected true or false"
    f = write("vec.toml", 'case = "dam-break"\ngravity_m_s2 = [0, 0, -9.81, 0]\n')
    assert _error(f) == f"{f}: gravity_m_s2 = [0, 0, -9.81, 0]: expected 3 numbers (m/s^2)"
    f = write("date.toml", 'case = "dam-break"\nend_time_s = 1979-05-27\n')
    assert _error(f) == f"{f}: end_time_s = 1979-05-27: expected a number (s)"
    # a check of several keys names the file too (found by the random files' test below);
    # the same values from --set name no file
    f = write("ring.toml", 'case = "jring-mix1"\n[geometry]\nbar_diameter_m = 1\n')
    ring = ("geometry.bars = 16: bars of geometry.bar_diameter_m = 1.0 overlap on the ring of "
            "geometry.ring_diameter_m = 0.3 (clear gap -0.941473 m)")
    assert _error(f) == f"{f}: {ring}"
    assert _error("jring-mix1", ["geometry.bar_diameter_m=1"]) == ring
    f = write("cap.toml", 'case = "dam-break"\n[fluid]\nviscosity_cap_pa_s = 1e-4\n')
    assert _error(f).startswith(f"{f}: fluid.viscosity_cap_pa_s = 0.0001: below the plastic viscosity")
    f = str(tmp_path / "missing.toml")
    assert _error(f) == f"cannot read config file {f!r}: No such file or directory"
    # the file's bad value is not reported when --set replaces it; a --set error has no file
    assert _error(write("ok.toml", 'case = "dam-break"\n'), ["solver.cfl=0"]) == (
        "solver.cfl = 0.0: must be in (0, 1] (CFL number)")


def test_register_case_rejects_bad_definitions():
    n = len(CASES)
    with pytest.raises(ValueError, match="already registered"):
        register_case("hydrostatic", "again", [], {})
    with pytest.raises(ValueError, match=r"bad defaults: fluid\.viscosity_pa_s = -1\.0: must be >= 0"):
        register_case("test-bad-defaults", "x", [], {"fluid.viscosity_pa_s": -1.0})
    with pytest.raises(ValueError, match=r"bad defaults: unknown key 'fluid\.viscosty_pa_s'"):
        register_case("test-bad-key", "x", [], {"fluid.viscosty_pa_s": 1.0})
    with pytest.raises(ValueError, match="bad default"):
        Param("geometry.x_m", float, -1.0, "m", "x", min=0.0)
    with pytest.raises(ValueError, match="bad default"):
        Param("gravity2_m_s2", Vector(3), (0.0, 1.0), "m/s^2", "g")
    assert len(CASES) == n and "test-bad-defaults" not in CASES


# ---------------------------------------------------------------------------
# TOML output and the round trip
# ---------------------------------------------------------------------------


def test_dumps_toml_reads_back():
    data = {"a": 1, "b": -2.5e-300, "c": 'quote " back \\ tab \t nl \n del \x7f é', "d": [1.0, 2.0],
            "e": True, "weird key": 0, "t": {"x": 1, "u": {"y": "z"}}, "f": 1e16}
    assert tomllib.loads(dumps_toml(data)) == data


@pytest.mark.parametrize("case,overrides", [
    ("hydrostatic", []),
    ("poiseuille-bingham", ["fluid.yield_stress_pa=0.4", "walls.slip=true", "seed=99"]),
    ("dam-break", ["gravity_m_s2=0.1,0,-9.7", "fluid.viscosity_pa_s=0.0123456789012345",
                   "solver.max_steps=17", "geometry.tank_length_m=0.7", "spacing_m=0.0041"]),
])
def test_round_trip_through_parsph_config(tmp_path, case, overrides):
    cfg = load_config(case, overrides)
    args = [a for o in overrides for a in ("--set", o)]
    r = _cli("config", case, *args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert tomllib.loads(r.stdout) == cfg.to_dict()
    f = tmp_path / "resolved.toml"
    f.write_text(r.stdout)
    again = load_config(str(f))
    assert again == cfg and hash(again) == hash(cfg)
    assert again.to_dict() == cfg.to_dict()


# ---------------------------------------------------------------------------
# the command line, in process
# ---------------------------------------------------------------------------


def test_cli_cases_in_process(capsys):
    assert cli.main(["cases"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == list(CASES)
    for ln, info in zip(lines, CASES.values()):
        assert ln.endswith(info.description)


def test_cli_config_in_process(capsys):
    assert cli.main(["config", "dam-break", "--set", "seed=5", "--spacing", "0.004"]) == 0
    cfg = config_from_dict(tomllib.loads(capsys.readouterr().out))
    assert cfg == load_config("dam-break", ["seed=5"], spacing=0.004)


def test_cli_run_calls_simulation(monkeypatch, tmp_path):
    calls = []
    fake = types.ModuleType("parsph.simulation")
    fake.run = lambda cfg, out_dir, comm, restart=False: calls.append((cfg, out_dir, comm))
    monkeypatch.setitem(sys.modules, "parsph.simulation", fake)
    out = tmp_path / "r"
    status = cli.main(["run", "hydrostatic", "--set", "fluid.yield_stress_pa=2", "seed=3",
                       "--end-time", "0.5", "--out", str(out), "--quiet"])
    assert status == 0 and len(calls) == 1
    cfg, out_dir, comm = calls[0]
    assert cfg == load_config("hydrostatic", ["fluid.yield_stress_pa=2", "seed=3", "output.quiet=true"],
                              end_time=0.5)
    assert Path(out_dir) == out and comm.Get_size() >= 1
    # the default run directory: runs/<case>-<YYYYmmdd-HHMMSS>
    assert cli.main(["run", "dam-break"]) == 0
    assert re.fullmatch(r"runs[/\\]dam-break-\d{8}-\d{6}", str(calls[1][1]))
    assert calls[1][0].output.quiet is False


def test_cli_bad_run_does_not_reach_simulation(monkeypatch, capsys):
    fake = types.ModuleType("parsph.simulation")
    fake.run = lambda *a: pytest.fail("simulation.run called with a bad config")
    monkeypatch.setitem(sys.modules, "parsph.simulation", fake)
    assert cli.main(["run", "hydrostatic", "--set", "solver.cfl=0"]) == 2
    assert capsys.readouterr().err == "parsph: error: solver.cfl = 0.0: must be in (0, 1] (CFL number)\n"


# ---------------------------------------------------------------------------
# the command line, as a process (one rank, then two under mpiexec)
# ---------------------------------------------------------------------------


def test_cli_cases_subprocess(tmp_path):
    r = _cli("cases", cwd=tmp_path)
    assert r.returncode == 0 and r.stderr == ""
    assert [ln.split()[0] for ln in r.stdout.splitlines()] == list(CASES)
    r = _cli("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip().startswith("parsph ")


@pytest.mark.parametrize("args,message", [
    (["run", "hydrostatic", "--set", "fluid.viscosity_pa_s=-1"],
     "fluid.viscosity_pa_s = -1.0: must be >= 0 (plastic viscosity, Pa s)"),
    (["run", "hydrostatc"], "unknown case 'hydrostatc'; did you mean 'hydrostatic'?"),
    (["run", "dam-break", "--spacing", "abc"], "spacing_m = 'abc': expected a number (m)"),
    (["run", "dam-break", "--end-time", "-1"], "end_time_s = -1.0: must be > 0 (simulated time, s)"),
    (["config", "dam-break", "--set", "fluid.viscosty_pa_s=1"],
     "unknown key 'fluid.viscosty_pa_s'; did you mean 'fluid.viscosity_pa_s'?"),
    (["config", "hydrostatic", "--set", "solver.cg_maxiter=10.5"],
     "solver.cg_maxiter = 10.5: expected an integer"),
])
def test_cli_bad_input_exit_2(tmp_path, args, message):
    r = _cli(*args, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr == f"parsph: error: {message}\n"
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "runs").exists()


def test_cli_usage_errors_exit_2(tmp_path):
    for args in (["run"], ["frobnicate"], ["run", "hydrostatic", "--bogus"], []):
        r = _cli(*args, cwd=tmp_path)
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr and "usage: parsph" in r.stderr


def test_cli_toml_syntax_error_subprocess(tmp_path):
    (tmp_path / "bad.toml").write_text('case = "hydrostatic"\nspacing_m = = 1\n')
    r = _cli("run", "bad.toml", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith("parsph: error: bad.toml, line 2, column 13: invalid TOML: ")
    assert len(r.stderr.splitlines()) == 1


@pytest.mark.mpi
def test_cli_bad_run_under_mpiexec_two_ranks(tmp_path):
    r = _run([mpiexec(), "-n", "2", PYTHON, "-m", "mpi4py", "-m", "parsph.cli", "run", "hydrostatic",
              "--set", "fluid.viscosity_pa_s=-1"], cwd=tmp_path, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.splitlines() == [
        "parsph: error: fluid.viscosity_pa_s = -1.0: must be >= 0 (plastic viscosity, Pa s)"]
    assert r.stdout == ""
    assert not (tmp_path / "runs").exists()


@pytest.mark.mpi
def test_cli_config_under_mpiexec_prints_once(tmp_path):
    r = _run([mpiexec(), "-n", "2", PYTHON, "-m", "mpi4py", "-m", "parsph.cli", "config", "dam-break"],
             cwd=tmp_path, timeout=60)
    assert r.returncode == 0, r.stderr
    assert config_from_dict(tomllib.loads(r.stdout)) == load_config("dam-break")


# ---------------------------------------------------------------------------
# property: any override either gives a Config or a one-line ConfigError
# ---------------------------------------------------------------------------

ALL_KEYS = sorted({k for c in CASES for k in case_params(c)} | set(
    ["fluid", "geometry", "flud.x", "solver.", ".", "geometry.", "case"]))

_numbers = st.one_of(st.integers(min_value=-10**30, max_value=10**30),
                     st.floats(allow_nan=True, allow_infinity=True))
_values = st.one_of(
    _numbers.map(repr),
    _numbers.map(str),
    st.integers(-3, 6000).map(str),
    st.floats(min_value=1e-6, max_value=2.0).map(repr),
    st.sampled_from(["true", "false", "True", "1", "0", "", "[]", "[1,2,3]", "nan", "-inf",
                     "'abc'", '"x"', "1979-05-27", "{a = 1}", "[[1]]", "[", "0x10", "1_000",
                     "hydrostatic", "dam-break", "#", "=", "1 # c", "1\nfoo = 2"]),
    st.lists(_numbers, max_size=5).map(lambda xs: ",".join(map(repr, xs))),
    st.lists(st.one_of(_numbers, st.booleans()), max_size=5).map(lambda xs: repr(list(xs))),
    st.text(max_size=12),
)
_override = st.one_of(
    st.tuples(st.one_of(st.sampled_from(ALL_KEYS), st.text(max_size=20)), _values)
      .map(lambda kv: f"{kv[0]}={kv[1]}"),
    st.text(max_size=30),
)


def _check_accepted(cfg, ranks: int = 1) -> None:
    """What every accepted configuration must also pass: the checks before a run
    (parsph.preflight: memory, fibres, ranks) raise nothing but a one-line ConfigError,
    and its planned output is a finite number of bytes."""
    assert isinstance(cfg, Config)
    assert all(math.isfinite(x) for x in cfg.gravity_m_s2)
    est = preflight.estimate(cfg)
    assert est.fluid >= 0 and est.wall >= 0
    assert 0 < preflight.planned_output_bytes(cfg, est.particles) < math.inf
    try:
        preflight.check_plan(cfg, ranks, est)
    except ConfigError as e:
        assert e.message and "\n" not in e.message and str(e) == e.message
        event(f"refused before the run: {(e.key or 'cross-key')}")
    else:
        event("accepted")


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(list(CASES)), overrides=st.lists(_override, max_size=4),
       spacing=st.one_of(st.none(), _numbers, st.text(max_size=5)),
       end_time=st.one_of(st.none(), _numbers), ranks=st.sampled_from([1, 2, 3, 7, 64]))
def test_random_overrides_only_raise_config_error(case, overrides, spacing, end_time, ranks):
    try:
        cfg = load_config(case, overrides, spacing=spacing, end_time=end_time)
    except ConfigError as e:
        assert e.message and "\n" not in e.message and str(e) == e.message
        return
    _check_accepted(cfg, ranks)
    # whatever was accepted writes out and reads back unchanged
    assert config_from_dict(tomllib.loads(cfg.to_toml())) == cfg


#: random values of random types for any key: what TOML can hold
_toml_values = st.recursive(
    st.one_of(_numbers, st.booleans(), st.text(max_size=6), st.sampled_from(list(CASES)),
              st.floats(min_value=1e-4, max_value=1.0), st.integers(0, 6),
              st.dates(), st.datetimes()),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=6)
#: the dotted keys of every case (and some that are not keys), to nest into documents
_DOC_KEYS = sorted({k for c in CASES for k in case_params(c)} | {"fluid.x", "flud.viscosity_pa_s", "x"})


def _nest(flat: dict) -> dict:
    doc: dict = {}
    for key, value in flat.items():
        *tables, name = key.split(".")
        d = doc
        for t in tables:
            d = d.setdefault(t, {})
            if not isinstance(d, dict):
                break
        else:
            d[name] = value
    return doc


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.one_of(st.sampled_from(list(CASES)), st.text(max_size=12)),
       flat=st.dictionaries(st.sampled_from(_DOC_KEYS), _toml_values, max_size=8),
       ranks=st.sampled_from([1, 2, 5]))
def test_random_schema_documents_only_raise_config_error(case, flat, ranks):
    """Documents of random schema keys (of every case) with random values of random
    types, under a random case name: a Config that passes the checks before a run,
    or one clean ConfigError."""
    doc = {"case": case, **_nest(flat)}
    try:
        cfg = config_from_dict(doc, source="doc.toml")
    except ConfigError as e:
        assert e.message.startswith("doc.toml: ") and "\n" not in e.message
        return
    _check_accepted(cfg, ranks)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=st.one_of(
    st.text(max_size=200),
    st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
    st.builds(lambda case, flat: dumps_toml({"case": case, **_nest(flat)}),
              st.one_of(st.sampled_from(list(CASES)), st.text(max_size=8)),
              st.dictionaries(st.sampled_from(_DOC_KEYS),
                              st.one_of(_numbers, st.booleans(), st.text(max_size=5),
                                        st.lists(st.floats(allow_nan=False), max_size=4)),
                              max_size=6))),
    raw=st.binary(max_size=64))
def test_random_toml_files_only_raise_config_error(text, raw):
    """Random files given as CASE (text, bytes that are not UTF-8, TOML of random
    schema keys): a Config or one clean ConfigError naming the file."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "random.toml"
        path.write_bytes(text.encode("utf-8", "surrogatepass") + raw)
        try:
            cfg = load_config(str(path))
        except ConfigError as e:
            assert "\n" not in e.message and str(path) in e.message
            return
    _check_accepted(cfg)


_log_m = st.floats(min_value=-6.0, max_value=1.0).map(lambda e: float(f"{10 ** e:.4g}"))


def _around(value: float, lo: float, hi: float):
    """value x 10^e, e uniform in [lo, hi], to four digits."""
    return st.floats(min_value=lo, max_value=hi).map(lambda e: float(f"{value * 10 ** e:.4g}"))


@st.composite
def _plausible(draw):
    """Overrides near the allowed ranges, where the cross-key checks and the checks
    before a run decide (geometry against spacing, fibres, sizes, ranks)."""
    case = draw(st.sampled_from(list(CASES)))
    base = load_config(case)
    sets = [f"spacing_m={draw(_around(base.spacing_m, -2.5, 0.5))!r}",
            f"parallel.axis={draw(st.integers(0, 2))}"]
    for p in CASES[case].geometry_params:
        if p.type is float and p.unit == "m" and draw(st.booleans()):
            sets.append(f"{p.key}={draw(_around(base.get(p.key), -1.0, 1.0))!r}")
    if draw(st.booleans()):
        sets.append(f"fibres.count={draw(st.integers(0, 10 ** 7))}")
    if draw(st.booleans()):
        sets.append(f"fibres.volume_fraction={draw(st.floats(0.0, 0.12)):.4g}")
    if draw(st.booleans()):
        sets.append(f"fibres.length_m={draw(_log_m)!r}")
    if draw(st.booleans()):
        sets.append(f"fibres.diameter_m={draw(_log_m)!r}")
    return case, sets, draw(st.integers(1, 1000))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plan=_plausible())
def test_plausible_configs_only_raise_config_error(plan):
    """Spacings, geometry lengths, fibres and rank counts drawn across and beyond their
    limits: every outcome is a Config that passes the checks before a run or one
    clean ConfigError naming a key (the events count which)."""
    case, sets, ranks = plan
    try:
        cfg = load_config(case, sets)
    except ConfigError as e:
        assert e.message and "\n" not in e.message
        event(f"config: {e.message.split(' ')[0]}")
        return
    _check_accepted(cfg, ranks)


@settings(max_examples=200, deadline=None)
@given(name=st.text(max_size=20))
def test_random_case_names_only_raise_config_error(name):
    try:
        cfg = load_config(name)
    except ConfigError as e:
        assert e.message and "\n" not in e.message
        return
    assert name in CASES and cfg.case == name


@settings(max_examples=200, deadline=None)
@given(doc=st.dictionaries(st.sampled_from(["case", "spacing_m", "fluid", "geometry", "x", "seed"]),
                           st.one_of(st.sampled_from(list(CASES)), _numbers, st.booleans(),
                                     st.text(max_size=5),
                                     st.dictionaries(st.sampled_from(ALL_KEYS + ["viscosity_pa_s",
                                                                                 "column_height_m"]),
                                                     st.one_of(_numbers, st.booleans(), st.text(max_size=3)),
                                                     max_size=3)),
                           max_size=5))
def test_random_documents_only_raise_config_error(doc):
    try:
        cfg = config_from_dict(doc, source="doc.toml")
    except ConfigError as e:
        assert e.message.startswith("doc.toml: ") and "\n" not in e.message
        return
    assert isinstance(cfg, Config)


# ---------------------------------------------------------------------------
# a user-defined mix: a [mix] table with the rows of data/seed_mixes.csv
# ---------------------------------------------------------------------------

def _mix_toml(path, case="slump-mix1", extra="", **changes):
    from parsph.mixes import _table

    rows = {**_table()["mix1"], **changes}
    body = "\n".join(f"{k} = {v!r}" for k, v in rows.items() if v is not None)
    path.write_text(f'case = "{case}"\n{extra}\n[mix]\nname = "mine"\n{body}\n')
    return str(path)


def test_user_mix_table_equal_to_mix1_gives_the_built_in_case(tmp_path):
    """Mix 1's own rows as a [mix] table give exactly the built-in slump-mix1."""
    mine = load_config(_mix_toml(tmp_path / "m.toml")).to_dict()
    assert mine == load_config("slump-mix1").to_dict()


def test_user_mix_sets_the_material(tmp_path):
    """A stiffer Mix 1 (SF 650 mm, t500 4.5 s, eta 60 Pa s, 1% fibres): tau0 from its spread
    by Roussel & Coussot at the density with the fibres, and the lab figures reported;
    a key of the document itself overrides the mix's."""
    from parsph.mixes import cone_volume, yield_stress_from_spread

    cfg = load_config(_mix_toml(tmp_path / "m.toml", flow_spread=650, t500=4.5,
                                plastic_viscosity=60, fibre_volume_fraction=1.0))
    rho = 2465.32 + 0.01 * 7850
    assert cfg.fluid.viscosity_pa_s == 60 and cfg.fibres.volume_fraction == 0.01
    assert cfg.fluid.density_kg_m3 == pytest.approx(rho, abs=0.005)
    assert cfg.fluid.yield_stress_pa == pytest.approx(yield_stress_from_spread(0.65, rho), abs=0.005)
    assert cfg.fluid.yield_stress_pa == pytest.approx(
        225 * rho * 9.81 * cone_volume() ** 2 / (128 * math.pi ** 2 * 0.325 ** 5), abs=0.005)
    assert (cfg.fluid.lab_slump_flow_m, cfg.fluid.lab_t500_s) == (0.65, 4.5)
    assert cfg.fluid.aggregate_volume_fraction == round(833 / 2700, 4)
    over = load_config(_mix_toml(tmp_path / "o.toml", extra="[fluid]\nyield_stress_pa = 20.0",
                                 flow_spread=650))
    assert over.fluid.yield_stress_pa == 20.0 and over.fluid.lab_slump_flow_m == 0.65


@pytest.mark.parametrize("case,changes,extra,message", [
    ("slump-mix1", {"cemnt": 500}, "", "mix.cemnt: not a quantity of a mix; did you mean 'cement'?"),
    ("slump-mix1", {"water": None}, "", "mix: missing water (the rows of data/seed_mixes.csv, in its units)"),
    ("slump-mix1", {"sand_lt_2mm": -5}, "", "mix.sand_lt_2mm = -5: must be at least 0 [kg]"),
    ("slump-mix1", {"flow_spread": "760 mm"}, "", "mix.flow_spread = '760 mm': must be a number [mm]"),
    ("slump-mix1", {"plastic_viscosity": 0}, "", "mix.plastic_viscosity = 0: must be above 0 [Pa s]"),
    ("dam-break", {}, "", "a [mix] table is for the concrete cases (slump-*, jring-*, lbox-*), not 'dam-break'"),
])
def test_user_mix_errors(tmp_path, case, changes, extra, message):
    path = _mix_toml(tmp_path / "bad.toml", case=case, extra=extra, **changes)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert e.value.message == f"{path}: {message}"


def test_user_mix_error_on_the_command_line(tmp_path):
    """The CLI turns a bad mix table into one line and exit status 2."""
    path = _mix_toml(tmp_path / "bad.toml", cemnt=1)
    r = subprocess.run([sys.executable, "-m", "parsph.cli", "config", path], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == f"parsph: error: {path}: mix.cemnt: not a quantity of a mix; did you mean 'cement'?"

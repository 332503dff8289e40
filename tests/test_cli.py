"""Command line: bad input ends with one line, exit 2, no traceback; help;
presets; diagnose.

Most cases call ``jaxgran.cli.main`` in-process (cheap); a few run the real
``python -m jaxgran.cli`` process to check the exit status and that nothing
else reaches stderr. No case may build or settle a system: ``build_batch``
is replaced by a function that fails the test.
"""

import re
import subprocess
import sys

import pytest

import jaxgran.cli as cli
import jaxgran.engine.system as S
from jaxgran.model import params as P
from cli_helpers import cli_status, one_line





def _flat(text):
    return " ".join(text.split())


# (argv, substrings the one error line must contain: the parameter and the range)
BAD = {
    "d zero": (["run", "--set", "d=0"], ["d must be > 0"]),
    "d negative": (["diagnose", "--set", "d=-0.02"], ["d must be > 0", "cm"]),
    "disk_mass zero": (["run", "--set", "disk_mass=0"], ["disk_mass must be > 0", "g"]),
    "disk_mass negative": (["run", "--set", "disk_mass=-1e-3"], ["disk_mass must be > 0"]),
    "L zero": (["run", "--set", "L=0"], ["L must be > 0", "cm"]),
    "L negative": (["diagnose", "--set", "L=-0.8"], ["L must be > 0"]),
    "N does not fill the cell": (["run", "--preset", "paper-720", "--set", "N=50"],
                                 ["N=50", "N must be >="]),
    "N too small": (["run", "--set", "N=1"], ["N must be", ">= 2"]),
    "N not an integer": (["run", "--set", "N=2.5"], ["N must be an integer"]),
    "dt above the stability limit": (["run", "--set", "dt=1e-3"], ["dt must be <", " s"]),
    "unknown preset": (["run", "--preset", "paper-999"],
                       ["unknown preset 'paper-999'", "allowed", "paper-720", "small"]),
    "unknown preset (diagnose)": (["diagnose", "--preset", "nope"], ["unknown preset 'nope'"]),
    "unknown parameter": (["run", "--set", "Young=3"],
                          ["unknown parameter 'Young'", "allowed", "Y", "gamma"]),
    "--set without =": (["run", "--set", "K"], ["malformed --set 'K'", "NAME=VALUE"]),
    "--set without name": (["run", "--set", "=3"], ["malformed --set '=3'", "NAME=VALUE"]),
    "--set non-numeric": (["run", "--set", "K=abc"], ["K must be a number", "'abc'"]),
    "bond_rupture out of range": (["run", "--set", "bond_rupture=1.5"], ["bond_rupture must be < 1"]),
    "negative velocity": (["run", "--velocity", "-8"], ["--velocity must be >= 0", "mm/s"]),
    "negative seed": (["run", "--seed", "-3"], ["--seed must be >= 0", "got -3"]),
    "disks beyond the memory": (["run", "--set", "N=1000000000000"],
                                ["N=1000000000000 needs at least", "GiB", "machine's memory"]),
    "velocity beyond one step's overlap": (["run", "--velocity", "1e30"],
                                           ["cover_velocity must be <=", "--velocity <=", "mm/s"]),
    "negative velocity (diagnose)": (["diagnose", "--velocity", "-1"], ["--velocity must be >= 0"]),
    "non-numeric velocity": (["run", "--velocity", "fast"], ["--velocity", "'fast'"]),
    "zero duration": (["run", "--duration", "0"], ["--duration must be > 0", " s"]),
    "negative duration": (["run", "--duration", "-1"], ["--duration must be > 0"]),
    "negative warmup": (["run", "--warmup", "-0.01"], ["--warmup must be >= 0", " s"]),
    "zero chunk steps": (["run", "--chunk-steps", "0"], ["--chunk-steps must be >= 1"]),
    "bad dtype": (["run", "--set", "dtype=float16"], ["dtype must be float32 or float64"]),
    "unknown command": (["simulate"], ["invalid choice", "run"]),
    "sweep: unknown preset": (["sweep", "--presets", "paper-720,nope", "--duration", "0.1",
                               "--out", "x.h5"], ["unknown preset 'nope'", "allowed"]),
    "sweep: --passages 0": (["sweep", "--passages", "0", "--duration", "0.1", "--out", "x.h5"],
                            ["passages must be a finite number > 0"]),
    "sweep: --max-duration alone": (["sweep", "--max-duration", "1", "--duration", "0.1",
                                     "--out", "x.h5"], ["max_duration applies with passages"]),
    "sweep: negative velocity": (["sweep", "--velocities", "8,-1", "--duration", "0.1",
                                  "--out", "x.h5"], ["--velocities must be >= 0", "mm/s"]),
    "sweep: non-numeric velocities": (["sweep", "--velocities", "8,fast", "--duration", "0.1",
                                       "--out", "x.h5"], ["--velocities", "'8,fast'"]),
    "sweep: zero duration": (["sweep", "--duration", "0", "--out", "x.h5"],
                             ["--duration must be > 0", " s"]),
    "sweep: bad --set": (["sweep", "--duration", "0.1", "--out", "x.h5", "--set", "K=-1"],
                         ["K must be >= 0"]),
    "sweep: repeated seeds": (["sweep", "--seeds", "0,1,0", "--duration", "0.1", "--out", "x.h5"],
                              ["seeds must differ", "[0, 1, 0]"]),
    "sweep: --seed and --seeds": (["sweep", "--seed", "0", "--seeds", "1,2", "--duration", "0.1",
                                   "--out", "x.h5"], ["give --seed or --seeds, not both"]),
    "sweep: non-integer seeds": (["sweep", "--seeds", "0,1.5", "--duration", "0.1",
                                  "--out", "x.h5"], ["--seeds", "'0,1.5'"]),
    "sweep: negative seeds": (["sweep", "--seeds", "0,-1", "--duration", "0.1", "--out", "x.h5"],
                              ["seeds must be >= 0"]),
    "sweep: cover lifted off": (["sweep", "--duration", "0.1", "--out", "x.h5", "--set",
                                 "cover_load=-1e4"], ["cover_load must be >= -cover_mass*gravity",
                                                      "lift off"]),
    "analyze: negative surrogates": (["analyze", __file__, "--surrogates", "-1"],
                                     ["--surrogates must be >= 0"]),
    "analyze: significance": (["analyze", "x.h5", "--significance", "1.5"],
                              ["--significance must be in (0, 1)"]),
    "analyze: missing file": (["analyze", "does-not-exist.h5"], ["does-not-exist.h5", "no such file"]),
    "calibrate: unknown parameter": (["calibrate", "--quick-signals", "--params", "K,foo"],
                                     ["--params: 'foo' is not one of", "gamma"]),
    "calibrate: negative init": (["calibrate", "--quick-signals", "--init", "gamma=-1"],
                                 ["--init: gamma must be > 0"]),
    "calibrate: init of another parameter": (["calibrate", "--quick-signals", "--init", "mu=0.3"],
                                             ["--init: 'mu' is not one of: K, gamma"]),
    "calibrate: malformed init": (["calibrate", "--quick-signals", "--init", "K"],
                                  ["--init: expected NAME=VALUE"]),
    "calibrate: zero steps": (["calibrate", "--quick-signals", "--steps", "0"], ["--steps must be >= 1"]),
    "calibrate: negative velocity": (["calibrate", "--quick-signals", "--velocities", "4,-1"],
                                     ["--velocities must be > 0 mm/s"]),
    "calibrate: no target": (["calibrate"], ["give --target FILE,", "--quick-signals"]),
    "calibrate: duplicate params": (["calibrate", "--quick-signals", "--params", "K,K"],
                                    ["--params must be distinct"]),
    "calibrate: zero true": (["calibrate", "--quick-signals", "--true", "K=0"], ["--true: K must be > 0"]),
    "calibrate: --set with --quick": (["calibrate", "--quick-signals", "--set", "K=1"],
                                      ["--preset and --set do not apply to --quick-signals"]),
    "calibrate: window flag with signals": (["calibrate", "--quick-signals", "--windows", "3"],
                                            ["--windows applies to oracle targets"]),
    "calibrate: oracle method with signals": (["calibrate", "--quick-signals", "--method", "adam"],
                                              ["--method adam applies to oracle targets only"]),
    "calibrate: --quick and --target": (["calibrate", "--quick-signals", "--target", "t.h5"],
                                        ["not allowed with argument"]),
    "calibrate: zero windows": (["calibrate", "--quick-oracle", "--windows", "0"],
                                ["--windows and --records must be >= 1"]),
    "calibrate: --preset with --quick": (["calibrate", "--quick-signals", "--preset", "paper-720"],
                                         ["--preset and --set do not apply to --quick-signals"]),
    "calibrate: --preset with --quick-oracle": (["calibrate", "--quick-oracle", "--preset",
                                                 "paper-720"],
                                                ["--preset applies to --make-target only"]),
    "calibrate: missing target": (["calibrate", "--target", "nope.h5"], ["nope.h5", "no such file"]),
    "calibrate: --out in /proc": (["calibrate", "--quick-signals", "--out", "/proc/jaxgran-nope/h.h5"],
                                  ["cannot create the folder", "choose another --out"]),
    "reproduce: --out in /proc": (["reproduce", "--quick", "--out", "/proc/jaxgran-nope"],
                                  ["cannot create this folder", "choose another --out"]),
    "reproduce: --out below a file": (["reproduce", "--quick", "--out", __file__ + "/sub"],
                                      ["cannot create this folder", "Not a directory"]),
    "reproduce: --out a file": (["reproduce", "--quick", "--out", __file__],
                                ["is a file, not a folder"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_one_line_exit_2(case, tmp_path, capsys, no_build):
    argv, needles = BAD[case]
    if argv[0] == "run":
        argv = argv + ["--out", str(tmp_path / "out.h5")]
    rc = cli_status(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    line = one_line(err)
    assert line.startswith("jaxgran: error: ")
    for s in needles:
        assert s in line, (s, line)
    assert not (tmp_path / "out.h5").exists()


def test_sweep_options_are_checked_before_building(no_build):
    """The checks the command line cannot reach (one dt per sweep: every
    preset shares it; --resume without an output): refused by
    sweep.run_specs before anything is settled."""
    from jaxgran.engine import sweep as SW
    from jaxgran.engine.options import sweep_options
    a = S.make_spec("small")
    b = S.make_spec("small", [("dt", 0.5 * a["dt"])])
    with pytest.raises(P.ParameterError, match="dt must be the same for every system"):
        SW.run_specs([a, b], [0, 0], sweep_options(duration=0.01, warmup=0.0))
    with pytest.raises(P.ParameterError, match="--resume needs --out"):
        SW.run_specs([a], [0], sweep_options(duration=0.01, warmup=0.0, resume=True))


@pytest.mark.parametrize("argv,needle", [
    (["run", "--set", "d=0"], "d must be > 0"),
    (["run", "--preset", "paper-720", "--set", "N=50"], "N must be >="),
    (["diagnose", "--set", "dt=1e-3"], "dt must be <"),
    (["run", "--velocity", "-1", "--duration", "0"], "--velocity must be >= 0"),
])
def test_bad_input_process(argv, needle, tmp_path):
    """The real process: exit status 2, one stderr line, nothing on stdout."""
    if argv[0] == "run":
        argv = argv + ["--out", str(tmp_path / "out.h5")]
    p = subprocess.run([sys.executable, "-m", "jaxgran.cli", *argv], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert needle in one_line(p.stderr)
    assert p.stdout == ""
    assert not (tmp_path / "out.h5").exists()


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["presets", "--help"],
                                  ["diagnose", "--help"]])
def test_help_exits_0(argv, capsys):
    assert cli_status(argv) == 0
    out, err = capsys.readouterr()
    assert out.startswith("usage: jaxgran") and err == ""


def test_run_help_units(capsys):
    assert cli_status(["run", "--help"]) == 0
    out = _flat(capsys.readouterr().out)
    assert "mm/s" in out
    # Durations are in seconds.
    assert re.search(r"--duration SECONDS .*in s\b", out)
    assert re.search(r"--warmup SECONDS .*in s\b", out)
    assert "CGS" in out
    for opt in ("--preset", "--velocity", "--set", "--seed", "--out", "--overwrite", "--resume"):
        assert opt in out


def test_help_process():
    p = subprocess.run([sys.executable, "-m", "jaxgran.cli", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0
    assert p.stderr == ""
    for cmd in ("run", "presets", "diagnose"):
        assert cmd in p.stdout


def test_help_loads_no_jax():
    """`jaxgran --help` and a bad option are answered by the parser alone:
    no JAX, no layer of the package (a command's module loads when it runs)."""
    code = ("import sys, jaxgran.cli as c\n"
            "for argv in (['--help'], ['run', '--velocity', 'fast']):\n"
            "    try:\n        c.main(argv)\n    except SystemExit:\n        pass\n"
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', "
            "'jaxgran.model', 'jaxgran.engine.api', 'jaxgran.cli.run'))))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[]", p.stdout


def test_help_states_the_api_defaults(capsys):
    """The help repeats the defaults that the parser leaves to the package."""
    from jaxgran.engine.options import RUN_CHUNK_STEPS, SWEEP_CHUNK_STEPS
    from jaxgran.engine.sweep import SWEEP_SAVE_STEPS
    from jaxgran.io.save import DEFAULT_EVERY_STEPS
    for cmd, chunk, frames in (("run", RUN_CHUNK_STEPS, DEFAULT_EVERY_STEPS),
                               ("sweep", SWEEP_CHUNK_STEPS, SWEEP_SAVE_STEPS)):
        assert cli_status([cmd, "--help"]) == 0
        out = _flat(capsys.readouterr().out)
        assert f"a performance setting (default {chunk})" in out
        assert f"(default: one frame per {frames} steps)" in out


def test_no_command_prints_help(capsys):
    assert cli_status([]) == 2
    assert "usage: jaxgran" in capsys.readouterr().out


def test_presets_lists_presets(capsys):
    assert cli_status(["presets"]) == 0
    out = capsys.readouterr().out
    for name in P.PRESETS:
        assert re.search(rf"^{re.escape(name)}\s", out, re.M), name


def test_presets_params_lists_every_parameter(capsys):
    assert cli_status(["presets", "--params"]) == 0
    out = capsys.readouterr().out
    listed = {ln.split()[0] for ln in out.splitlines() if ln.startswith("  ")}
    missing = set(P.known_names()) - listed
    assert not missing, missing
    # With units and ranges, e.g. d in cm, strictly positive quantities from 0.
    d_line = next(ln for ln in out.splitlines() if ln.split()[:1] == ["d"])
    assert "cm" in d_line and "[0.0, inf)" in d_line
    bond_line = next(ln for ln in out.splitlines() if ln.split()[:1] == ["bond_rupture"])
    assert "[0.0, 1.0)" in bond_line


def test_default_is_reading_c3_a_spring_of_41_4_dyn_per_cm(capsys):
    """The default preset (run, sweep, build_system) is reading C3: the
    paper's K = 41.4 g/s^2 as a spring constant in dyn/cm, bond force K x
    centre distance, K d in contact (docs/model.md 1.3), in both boxes."""
    from jaxgran.cli import common
    assert common.preset_name(cli.build_parser().parse_args(["run", "--out", "x.h5"]).preset) \
        == "paper-720-spring"
    assert common.sweep_presets(cli.build_parser().parse_args(
        ["sweep", "--duration", "1", "--out", "x.h5"]).presets) == \
        ["paper-720-spring", "paper-1080-spring"]
    for name in P.DEFAULT_PRESETS:
        spec = S.make_spec(name)
        d = spec["d"]
        # The code's bond K_code r_eff max(|r|, d) for equal disks (r_eff = d/4):
        assert spec["K"] * (d / 4) == pytest.approx(41.4, rel=1e-12)
        assert P.diagnostics(spec)["bond_force"] == pytest.approx(41.4 * d, rel=1e-12)
        c1 = S.make_spec(name.replace("-spring", ""))
        assert {k: v for k, v in spec.items() if k not in ("K", "preset")} == \
            {k: v for k, v in c1.items() if k not in ("K", "preset")}


@pytest.mark.parametrize("family, changed", [
    ("elastic", {"gamma"}), ("rolling", {"rotation"}), ("g2", {"d", "K", "skin", "dt"})])
def test_reading_families_change_only_their_reading(family, changed):
    """Issue 13's reading families are C3 with one reading changed (docs/model.md
    2.1): the elastic one has a pair restitution of 0.92, G2 keeps C3's
    spring of 41.4 dyn/cm for d = 0.4 mm."""
    for box in ("720", "1080"):
        base, fam = S.make_spec(f"paper-{box}-spring"), S.make_spec(f"paper-{box}-{family}")
        diff = {k for k in base if k != "preset" and base[k] != fam[k]}
        assert diff == changed
        q = P.diagnostics(fam)
        assert q["bond_force"] == pytest.approx(41.4 * fam["d"], rel=1e-12)
        if family == "elastic":
            assert q["restitution_pair"] == pytest.approx(0.922, abs=5e-4)


def test_diagnose_paper_720(capsys):
    assert cli_status(["diagnose", "--preset", "paper-720"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    spec = S.make_spec("paper-720", [("cover_velocity", cli.DEFAULT_VELOCITY / 10.0)])
    q = P.diagnostics(spec)
    assert "paper-720" in out and "8 mm/s" in out
    m = re.search(r"steps per contact\s+([\d.]+)", out)
    assert m and float(m.group(1)) == pytest.approx(q["steps_per_contact"], abs=0.05)
    m = re.search(r"overlap under the load\s+([\d.eE+-]+) % of d", out)
    assert m and float(m.group(1)) == pytest.approx(100 * q["overlap_load"], rel=1e-2)
    m = re.search(r"restitution.*pair ([\d.]+), wall ([\d.]+)", out)
    assert m and float(m.group(1)) == pytest.approx(q["restitution_pair"], abs=5e-4)
    assert float(m.group(2)) == pytest.approx(q["restitution_wall"], abs=5e-4)
    m = re.search(r"capillary force / weight\s+([\d.eE+-]+)", out)
    assert m and float(m.group(1)) == pytest.approx(q["bond_to_weight"], rel=1e-2)
    assert "time step" in out


def test_diagnose_overrides_and_velocity(capsys):
    assert cli_status(["diagnose", "--preset", "small", "--velocity", "2", "--set", "Y=1e6"]) == 0
    out = capsys.readouterr().out
    assert "v = 2 mm/s" in out
    # Soft contacts: the overlap under the load is flagged.
    assert "WARNING" in out and "overlap under the load" in out


def _bad_files(tmp_path):
    """A text file, an HDF5 file that is not jaxgran's, a truncated HDF5
    file, and a truncated checkpoint."""
    import h5py
    import numpy as np
    txt = tmp_path / "notes.txt"
    txt.write_text("not a result\n")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(foreign.read_bytes()[:100])
    ckpt = tmp_path / "run.h5.ckpt.npz"
    buf = tmp_path / "full.npz"
    np.savez(buf, **{"state.pos": np.zeros((4, 2)), "meta_json": np.array("{}")})
    ckpt.write_bytes(buf.read_bytes()[:200])
    return txt, foreign, truncated, ckpt


READERS = {
    "analyze": lambda f, d: ["analyze", f],
    "show": lambda f, d: ["show", f, "--out", str(d / "figs")],
    "animate": lambda f, d: ["animate", f, "--out", str(d / "cell.gif")],
    "export": lambda f, d: ["export", f, "--vtk", str(d / "vtk")],
    "calibrate": lambda f, d: ["calibrate", "--target", f, "--out", str(d / "cal")],
}


@pytest.mark.parametrize("command", sorted(READERS))
@pytest.mark.parametrize("which,needle", [(0, "is not an HDF5 file"),
                                          (1, "not a jaxgran result"),
                                          (2, "is not an HDF5 file")])
def test_reading_commands_refuse_bad_files_in_one_line(command, which, needle, tmp_path, capsys):
    """Every command that reads a result file: a text file, an HDF5 file
    that is not jaxgran's, a truncated one -- one line naming the file and
    the problem, exit 2, no traceback."""
    path = _bad_files(tmp_path)[which]
    rc = cli_status(READERS[command](str(path), tmp_path))
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    line = one_line(err)
    if command == "calibrate" and which == 1:               # what a target must hold
        needle = "(a jaxgran run or sweep file)"
    assert needle in line and str(path) in line and "Traceback" not in err


def test_truncated_checkpoint_is_one_parameter_error(tmp_path):
    import jaxgran.io.hdf5 as jio
    ckpt = _bad_files(tmp_path)[3]
    with pytest.raises(P.ParameterError, match="checkpoint cannot be read") as e:
        jio.load_checkpoint(ckpt)
    assert "\n" not in str(e.value) and "--overwrite" in str(e.value)


@pytest.mark.parametrize("signame", ["SIGTERM"])
def test_signal_before_the_first_chunk_is_one_message(signame, tmp_path):
    """SIGTERM while the run starts (settling, compiling): no traceback, no
    silent kill, one message that does not offer a --resume with no
    checkpoint to resume from, exit 143. (Not SIGINT: its KeyboardInterrupt
    can be dropped by Python when it lands in a garbage-collection callback,
    as it did here once; a second Ctrl-C then stops the run.)"""
    import signal
    out = tmp_path / "run.h5"
    p = subprocess.Popen([sys.executable, "-m", "jaxgran.cli", "run", "--preset", "small",
                          "--duration", "0.3", "--quiet", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().startswith("jaxgran ")      # printed before the build
    sig = getattr(signal, signame)
    p.send_signal(sig)
    so, se = p.communicate(timeout=240)
    assert p.returncode == 128 + sig, (so, se)
    assert "Traceback" not in se
    line = [ln for ln in se.splitlines() if ln.startswith("jaxgran: ")]
    assert len(line) == 1, se
    assert (signame == "SIGINT" and "interrupted (SIGINT)" in line[0]) or \
        (signame == "SIGTERM" and "SIGTERM received" in line[0]), se
    if not (tmp_path / "run.h5.ckpt.npz").exists():
        assert "--resume" not in line[0] and "rerun the same command" in line[0], se


def test_sigterm_stops_cleanly_and_resume_completes(tmp_path, capsys):
    """SIGTERM (a scheduler's end of job) while a run writes: the chunk in
    flight is finished, file and checkpoint agree, the message says how to go
    on, exit status 128 + 15; a truncated checkpoint is refused in one line;
    --resume with the good one then completes the run."""
    import signal
    import time
    out = tmp_path / "run.h5"
    ckpt = tmp_path / "run.h5.ckpt.npz"
    argv = [sys.executable, "-m", "jaxgran.cli", "run", "--preset", "small", "--set", "K=0", "--duration", "0.3",
            "--warmup", "0", "--chunk-steps", "400", "--quiet", "--out", str(out)]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=tmp_path)
    t0 = time.time()
    while not ckpt.exists() and p.poll() is None and time.time() - t0 < 240:
        time.sleep(0.05)
    assert ckpt.exists(), p.communicate()
    p.send_signal(signal.SIGTERM)
    so, se = p.communicate(timeout=240)
    assert p.returncode == 128 + signal.SIGTERM, (so, se)
    assert "SIGTERM received" in se and "--resume" in se and "Traceback" not in se
    import jaxgran.io.hdf5 as jio
    st, meta = jio.load_checkpoint(ckpt)
    n_done = meta["done"]["signals"]
    assert 0 < n_done < meta["n_main"]
    assert jio.read(out)["signals"]["time"].shape[-1] == n_done   # file and checkpoint agree
    # A truncated checkpoint: refused in one line before any work, the file kept.
    good, before = ckpt.read_bytes(), out.read_bytes()
    ckpt.write_bytes(good[:len(good) // 2])
    rc = cli_status(argv[3:] + ["--resume"])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "the checkpoint cannot be read" in line and str(ckpt) in line, line
    assert out.read_bytes() == before
    ckpt.write_bytes(good)
    r = subprocess.run(argv + ["--resume"], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert jio.is_complete(out) and not ckpt.exists()
    assert jio.read(out)["signals"]["time"].shape[-1] == meta["n_main"]


# --- the four inputs that used to run (issue 30) -------------------------------

def test_negative_seed_is_refused_everywhere(tmp_path, capsys):
    """Before any work, in one line: not numpy's SeedSequence traceback
    (exit 1) from the command line, nor from the API's builders."""
    import jaxgran
    from jaxgran.engine import sweep as SW
    for argv in (["run", "--seed", "-3", "--out", str(tmp_path / "r.h5")],
                 ["sweep", "--seed", "-3", "--duration", "0.1", "--out", str(tmp_path / "s.h5")]):
        rc = cli_status(argv)
        line = one_line(capsys.readouterr().err)
        assert rc == 2 and "--seed must be >= 0 (an integer packing seed), got -3" in line, line
    with pytest.raises(P.ParameterError, match=r"seed must be >= 0 .*got -3"):
        jaxgran.build_system("small", seed=-3)
    with pytest.raises(P.ParameterError, match=r"seed must be >= 0 .*got -1"):
        jaxgran.build_batch(["small", "small"], [8, 12], seeds=[0, -1])
    with pytest.raises(P.ParameterError, match=r"seeds must be >= 0"):
        SW.build_sweep(["small"], [8], seed=-1)


def test_size_beyond_the_memory_is_refused(tmp_path, capsys, monkeypatch, no_build):
    """--set N=1000000000 printed its header and settled for ever: refused
    before the header, with the estimate and the machine's memory."""
    monkeypatch.setattr(P, "machine_memory", lambda: 64 * 2**30)
    rc = cli_status(["run", "--set", "N=1000000000", "--out", str(tmp_path / "r.h5")])
    out, err = capsys.readouterr()
    line = one_line(err)
    assert rc == 2 and out == ""
    need = P.memory_estimate({**P.preset("paper-720-spring"), "N": 10**9}) / 2**30
    assert f"N=1000000000 needs at least {need:.4g} GiB" in line, line
    assert "more than this machine's memory (64 GiB)" in line and "N must be <= " in line
    # Every preset fits a small machine's memory many times over.
    monkeypatch.setattr(P, "machine_memory", lambda: 2**30)
    for name in P.PRESETS:
        S.make_spec(name)


def test_velocity_beyond_one_step_overlap_is_refused(tmp_path, capsys, no_build):
    """--velocity 1e30 ran and stopped on NaN at step 20 (exit 3): refused
    before the run, naming the velocity limit, where one step of the blade
    would overlap a disk by more than the run's bound."""
    from jaxgran.model.health import MAX_OVERLAP
    spec = S.make_spec("paper-720-spring")
    v_max = MAX_OVERLAP * spec["d"] / spec["dt"]         # cm/s
    for cmd in ("run", "diagnose"):
        argv = [cmd, "--velocity", "1e30"] + (["--out", str(tmp_path / "r.h5")]
                                              if cmd == "run" else [])
        rc = cli_status(argv)
        line = one_line(capsys.readouterr().err)
        assert rc == 2, line
        assert f"cover_velocity must be <= {v_max:.4g} cm/s (--velocity <= {10 * v_max:.4g} " \
            "mm/s)" in line and "overlap of 0.25 d" in line, line
    # Just below the limit is allowed; the preset's sweep range is far below it.
    S.make_spec("paper-720-spring", [("cover_velocity", 0.99 * v_max)])


def _one_frame_file(path):
    """A run file of the small cell with one saved frame (no simulation)."""
    import numpy as np
    import jaxgran.io.hdf5 as jio
    from jaxgran.engine.packing import lattice_packing
    spec = S.make_spec("small")
    pos, cover_y = lattice_packing(spec, 0)
    t = np.arange(1, 11) * spec["record_every"] * spec["dt"]
    with jio.H5Writer(path, [spec], [0], batched=False) as w:
        w.append_signals("signals", {"time": t, "cover_x": spec["cover_velocity"] * t,
                                     "cover_height": np.full(10, cover_y)})
        w.append_frame({"time": t[-1], "pos": pos, "vel": np.zeros_like(pos)})


def test_animate_of_one_frame_says_so(tmp_path, capsys):
    """A default `jaxgran run` keeps one frame: `animate` wrote a GIF of
    it without a word; now a warning line says how to save more."""
    src, gif = tmp_path / "run.h5", tmp_path / "cell.gif"
    _one_frame_file(src)
    assert cli_status(["animate", str(src), "--out", str(gif), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert gif.stat().st_size > 0 and "(1 frames)" in out
    line = one_line(err)
    assert line.startswith(f"warning: {src} holds one saved frame, so {gif} is a still picture")
    assert "--save-every SECONDS" in line and "jaxgran.Save(every=SECONDS)" in line

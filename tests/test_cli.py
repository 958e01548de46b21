"""The command line, run as a user would (a subprocess), on good and bad input."""

import os
import pathlib
import subprocess
import sys

import pytest


REPO = pathlib.Path(__file__).resolve().parent.parent


def run(*args, cwd=None, repo_paths=False):
    """The CLI in a subprocess; repo_paths: arguments naming the repository's files
    (sweeps/...) are made absolute, so that it may run in another directory (cwd)."""
    if repo_paths:
        args = [str(REPO / a) if a.startswith("sweeps/") else a for a in args]
        if args[0] == "claims" and "--dir" not in args:
            args = [*args, "--dir", str(REPO / "sweeps/claims")]
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "quadhybrid.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_simulate_drop_prints_transitions():
    r = run("simulate", "drop", "--t-final", "1.0")
    assert r.returncode == 0, r.stderr
    assert "FF -> LL" in r.stdout
    # Touchdown of the default drop (2 m, 0.4 m g): the closed form of test_integrate; the
    # CLI prints it to 1e-6 s.
    from test_integrate import drop_closed_form

    line = next(s for s in r.stdout.splitlines() if "FF -> LL" in s)
    t_c = drop_closed_form(2.0, 0.5)[0]
    assert abs(float(line.split("=")[1].split("s")[0]) - t_c) < 1e-6
    assert "status: finished" in r.stdout


def test_a_reader_that_goes_away_ends_the_command_quietly():
    # `quadhybrid ... | head`: the output's pipe closed before the command writes. No
    # "error: Broken pipe" and no traceback: the status of a process SIGPIPE ended, 128 + 13.
    # (The drop's program is test_simulate_drop_prints_transitions's, from the CLI's cache.)
    # --version too, which argparse answers before the commands' own handling.
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for argv in (("simulate", "drop", "--t-final", "1.0"), ("--version",)):
        read, write = os.pipe()
        os.close(read)  # the reader is gone before the command starts: its first write fails
        p = subprocess.Popen([sys.executable, "-m", "quadhybrid.cli", *argv], stdout=write,
                             stderr=subprocess.PIPE, env=env)
        os.close(write)
        err = p.stderr.read().decode()
        assert p.wait(timeout=300) == 141, (argv, err)
        assert "Broken pipe" not in err and "Traceback" not in err, (argv, err)


@pytest.mark.parametrize("args,needle", [
    (("simulate", "drop", "--dt", "-1"), "--dt must be finite and > 0"),
    (("simulate", "drop", "--thrust", "nan"), "--thrust must be finite"),
    (("simulate", "drop", "--height", "0.5"), "--height 0.5 must be above"),
    # tilted the other way, P1 is the lower foot: β + ℓ sin(γ + 0.3) = 1.1392 m (P2's
    # β + ℓ sin(γ − 0.3) = 0.9619 m would let it start below the ground)
    (("simulate", "drop", "--theta", "-0.3", "--height", "1.1"),
     "--height 1.1 must be above the touchdown height 1.1392 m for theta -0.3"),
    (("simulate", "fly"), "invalid choice"),
    (("simulate", "takeoff", "--hold", "0"), "--hold must be >= 1, got '0'"),
    # 2 s of 1 ms steps: 2000 steps, so a hold of 2001 would never sample (as sweep.hold)
    (("simulate", "takeoff", "--hold", "2001"), "--hold = 2001: must be <= the run's steps, "
                                                "--t-final / --dt = 2000"),
    (("simulate", "drop", "--t-final", "1.0", "--dt", "0.4"),
     "--t-final = 1.0: must be a whole number of steps of --dt = 0.4 (1.0 / 0.4 = 2.5"),
    (("simulate", "drop", "--t-final", "0.1", "--dt", "0.4"), "--t-final = 0.1: must be >= "
                                                             "--dt = 0.4"),
    (("simulate", "takeoff", "--seed", "-1"), "--seed must be in [0, 4294967295]"),
    # seeds are held to 32 bits (without 64-bit mode JAX keeps only those: 2**32 is key(0))
    (("simulate", "landing", "--seed", str(2**32)), "--seed must be in [0, 4294967295]"),
    (("simulate", "drop", "--thrust", "4"), "--thrust 4.0: each rotor's force, 19.62 N, must "
                                            "be in [F_min, F_max] = [0, 9.81] N"),
    (("simulate", "drop", "--thrust", "-1"), "--thrust -1.0: each rotor's force"),
    (("simulate", "drop", "--thrust", "4", "--out", "d", "--plot", "f.png"),
     "--thrust 4.0: each rotor's force"),
    (("simulate", "takeoff", "--plot", "fig.xyz"), "--plot 'fig.xyz': matplotlib cannot write "
                                                   "'xyz' figures"),
    (("sweep", "sweeps/quickstart.toml", "--out", "never", "--num-processes", "0"),
     "--num-processes 0 must be >= 1"),
    (("sweep", "sweeps/quickstart.toml", "--out", "never", "--seed", "-1"),
     "--seed = -1: must be >= 0"),
    (("sweep", "sweeps/quickstart.toml", "--out", "never", "--seed", str(2**32)),
     "--seed = 4294967296: must be <= 4294967295"),
    # a run's index is 32-bit: 4 cells x 2**29 runs = 2**31 > 2**31 - 1 would repeat runs
    (("sweep", "sweeps/quickstart.toml", "--out", "never", "--runs", str(2**29)),
     "--runs = 536870912: gives 2147483648 runs over 4 grid cell(s); a sweep holds at "
     "most 2147483647"),
    # 4 x 250001 runs in chunks of 1: 1,000,004 part files
    (("sweep", "sweeps/quickstart.toml", "--out", "never", "--runs", "250001", "--chunk", "1"),
     "--chunk = 1: splits the 1000004 runs into more than 1000000 chunks"),
    (("sweep", "sweeps/quickstart.toml", "--out", "never", "--devices", "99"),
     "--devices 99: must be in [1, "),
    (("claims", "--only", "bogus", "takeoff_transitions", "--out", "never"),
     "--only bogus: no such claim in"),
    # the engine counts steps in 32-bit integers: 1e12 steps is refused before it runs
    (("simulate", "drop", "--t-final", "1000", "--dt", "1e-9"),
     "--t-final = 1000.0, --dt = 1e-09: 1e+12 steps, more than a run may take, 2147483647"),
    # a figure under a file (README.md) cannot be written: refused before the run
    (("simulate", "drop", "--t-final", "0.1", "--plot", str(REPO / "README.md" / "p.png")),
     "README.md' is not a directory, so it cannot be made"),
])
def test_bad_input_is_a_clear_error_exit_2(args, needle, tmp_path):
    r = run(*args, cwd=tmp_path, repo_paths=True)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert r.stdout == ""
    assert list(tmp_path.iterdir()) == []  # nothing written (no --out, no figure)


def test_a_directory_the_file_system_refuses_is_refused_before_the_work(tmp_path, monkeypatch):
    # The permission bits pass (this user owns tmp_path) but making anything there fails, as
    # for root under /proc or on a root-squashed network mount: the check names the option
    # and the reason, and makes nothing.
    from quadhybrid import io

    def refuse(*args, **kwargs):
        raise OSError(30, "Read-only file system")  # EROFS

    monkeypatch.setattr(io.tempfile, "mkdtemp", refuse)
    out = str(tmp_path / "out")
    with pytest.raises(ValueError, match=r"^--out '.*out': nothing can be made in '.*' "
                                         r"\(Read-only file system\)$"):
        io.check_output_dir(out)
    assert list(tmp_path.iterdir()) == []


def test_a_broken_symbolic_link_as_out_is_refused_before_the_work(tmp_path):
    # Before, a link to nothing counted as a directory not made yet: the run went ahead and
    # failed at the end, when the directory could not be made over the link.
    (tmp_path / "out").symlink_to(tmp_path / "nowhere")
    for out in ("out", "out/sub"):
        r = run("simulate", "drop", "--t-final", "0.01", "--out", out, cwd=tmp_path)
        assert r.returncode == 2 and r.stdout == "", r.stderr
        assert (f"--out {out!r}: {str(tmp_path / 'out')!r} is a symbolic link to nothing"
                in r.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0 or not os.path.isdir(
    "/proc/self"), reason="root passes the permission bits on /proc; others fail them")
def test_root_is_refused_an_out_under_proc(tmp_path):
    r = run("simulate", "drop", "--t-final", "0.01", "--out", "/proc/quadhybrid-out",
            cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "--out '/proc/quadhybrid-out': nothing can be made in '/proc'" in r.stderr
    assert r.stdout == ""


@pytest.mark.parametrize("name, value, said", [
    ("QUADHYBRID_CPU_DEVICES", "abc", "must be a whole number >= 1"),
    ("QUADHYBRID_CPU_DEVICES", "0", "must be a whole number >= 1"),
    ("QUADHYBRID_POLY_TRIG", "yes", "expected 0 (the library functions), 1 (the polynomials)"),
])
def test_a_bad_setting_in_the_environment_is_a_clear_error(name, value, said, tmp_path):
    env = dict(os.environ, **{name: value})
    env.pop("XLA_FLAGS", None)  # a device count there would take precedence
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "quadhybrid.cli", "simulate", "drop", "--out",
                        str(out)], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    assert f"{name}={value!r}: {said}" in r.stderr
    assert not out.exists()


def test_the_default_is_one_cpu_device_per_core():
    # What the CLI's main() sets up before any command (devices.configure): without
    # QUADHYBRID_CPU_DEVICES or a count in XLA_FLAGS, one CPU device per core, whether JAX is
    # imported after configure() (its JAX_NUM_CPU_DEVICES) or before (its config); the
    # variable's count on any machine (3); the XLA flag's over a JAX_NUM_CPU_DEVICES of the
    # environment. test_sweep's sweeps run on one device (its cache_env): the default is held
    # here.
    base = {k: v for k, v in os.environ.items()
            if k not in ("QUADHYBRID_CPU_DEVICES", "XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    after = ("import sys; from quadhybrid.devices import configure; configure(); "
             "assert 'jax' not in sys.modules; import jax; print(len(jax.devices('cpu')))")
    before = ("import jax; from quadhybrid.devices import configure; configure(); "
              "print(len(jax.devices('cpu')))")
    flag = dict(XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_NUM_CPU_DEVICES="5")
    for extra, n in (({}, os.cpu_count()), (dict(QUADHYBRID_CPU_DEVICES="3"), 3), (flag, 2)):
        for code in (after, before):
            r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=dict(base, **extra),
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == 0, r.stderr
            assert int(r.stdout) == n, (extra, code)


def test_help_and_argument_errors_do_not_start_jax():
    # `import quadhybrid` loads its modules on first use: the CLI's --help and its argument
    # checks answer before JAX is imported (JAX's import alone takes seconds on a small CPU).
    code = ("import sys\nfrom quadhybrid import cli\ntry:\n    rc = cli.main(sys.argv[1:])\n"
            "except SystemExit as e:  # argparse's refusal\n    rc = e.code\n"
            "print('jax' in sys.modules, rc)")
    for args, rc in ((["--help"], 0), (["--version"], 0), (["simulate", "drop", "--dt", "-1"], 2),
                     (["simulate", "takeoff", "--hold", "0"], 2),
                     (["simulate", "drop", "--theta", "nan"], 2)):
        r = subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, capture_output=True,
                           text=True, timeout=300)
        assert r.stdout.split()[-2:] == ["False", str(rc)], (r.stdout, r.stderr)


def test_version_names_the_package_and_the_jax_it_runs_on():
    # For a bug report: the package's version, which has one home (pyproject.toml reads
    # quadhybrid.__version__), and the installed JAX distribution's.
    import importlib.metadata as md
    import tomllib

    import quadhybrid

    r = run("--version")
    assert r.returncode == 0 and r.stderr == ""
    assert r.stdout.split() == ["quadhybrid", quadhybrid.__version__, "(jax",
                                md.version("jax") + ",", "jaxlib", md.version("jaxlib") + ")"]
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "quadhybrid.__version__"}


def test_an_output_path_that_cannot_be_a_directory_is_a_clear_error(tmp_path):
    # --out under a regular file: refused before the run (nothing printed as a result),
    # naming the file, exit 2 (not a traceback).
    (tmp_path / "file").write_text("mine")
    d = tmp_path / "file" / "d" / "e"
    r = run("simulate", "drop", "--t-final", "0.1", "--out", str(d))
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stdout == ""
    assert f"--out {str(d)!r}: {str(tmp_path / 'file')!r} is not a directory" in r.stderr
    r = run("simulate", "drop", "--t-final", "0.1", "--out", str(tmp_path / "file") + "/")
    assert r.returncode == 2 and r.stdout == "" and "is not a directory" in r.stderr
    assert sorted(os.listdir(tmp_path)) == ["file"] and (tmp_path / "file").read_text() == "mine"


def test_an_existing_figure_is_not_overwritten_without_force(tmp_path):
    fig = tmp_path / "keep.png"
    fig.write_bytes(b"precious")
    r = run("simulate", "takeoff", "--t-final", "0.05", "--plot", str(fig))
    assert r.returncode == 2 and f"--plot {str(fig)!r} exists: pass --force" in r.stderr
    assert fig.read_bytes() == b"precious"


def test_simulate_takeoff_writes_figure_and_trajectory_and_refuses_overwrite(tmp_path):
    out, fig = tmp_path / "run", tmp_path / "fig2.png"
    r = run("simulate", "takeoff", "--out", str(out), "--plot", str(fig))
    assert r.returncode == 0, r.stderr
    assert "LL -> TL" in r.stdout and "TL -> FF" in r.stdout
    assert "TL theta-only -> TL (alpha, theta)" in r.stdout
    assert "peak tracking errors" in r.stdout
    assert fig.stat().st_size > 10_000
    import csv
    import json

    rows = list(csv.DictReader(open(out / "trajectory.csv")))
    assert len(rows) == 2001 and float(rows[-1]["t"]) == 2.0
    meta = json.load(open(out / "run.json"))
    assert [(tr["from"], tr["to"]) for tr in meta["transitions"]] == [("LL", "TL"), ("TL", "FF")]
    # Existing results are never overwritten silently.
    before = (out / "trajectory.csv").read_bytes()
    r2 = run("simulate", "takeoff", "--out", str(out))
    assert r2.returncode == 2 and "--force" in r2.stderr
    assert (out / "trajectory.csv").read_bytes() == before


def test_a_hold_of_the_whole_run_is_accepted():
    # 2 s of 1 ms steps: a hold of 2000 samples once (at t = 0), 2001 never
    import argparse

    from quadhybrid import cli
    from quadhybrid.config import ConfigError

    args = argparse.Namespace(t_final=2.0, dt=1e-3)
    cli._check_horizon(args, 2000)
    with pytest.raises(ConfigError, match="--hold = 2001: must be <="):
        cli._check_horizon(args, 2001)


def test_simulate_says_when_the_noise_is_outside_the_supervisors_hypothesis():
    # Sec. VI: |n| <= σ1 < σ2. A bound at or past σ2 (uniform + |bias|), or unbounded
    # Gaussian noise, is outside it: simulate says so (and still runs: that is the
    # experiment); noise bounded below σ2 gets no note.
    from quadhybrid import cli

    assert cli._noise_note(0.5, 0.0, 0.0, 1.0) is None
    assert cli._noise_note(0.5, 0.0, -0.4, 1.0) is None  # |n| <= 0.9 < 1
    assert "|n| reaches 1 N" in cli._noise_note(0.5, 0.0, -0.5, 1.0)  # = σ2: not below it
    assert "|n| reaches 1.5 N" in cli._noise_note(1.5, 0.0, 0.0, 1.0)
    assert "unbounded" in cli._noise_note(0.0, 0.1, 0.0, 1.0)
    assert "does not cover this run" in cli._noise_note(2.0, 0.0, 0.0, 1.0)


def test_a_run_json_alone_is_not_overwritten_without_force(tmp_path):
    # --out holds what the command writes: run.json as well as trajectory.csv
    (tmp_path / "run.json").write_text("mine")
    r = run("simulate", "drop", "--t-final", "0.1", "--out", str(tmp_path))
    assert r.returncode == 2 and "already holds run.json: pass --force" in r.stderr
    assert (tmp_path / "run.json").read_text() == "mine"


def test_a_diverging_run_gives_no_peak_errors(tmp_path):
    # λx = 1e30 N s/m: once the vehicle moves in x in free flight, explicit RK4 at dt = 1 ms is
    # unstable (its real-axis bound is dt λx / m <= 2.79), so the state overflows; its
    # errors are no result, and the status says so
    r = run("simulate", "takeoff", "--lam-x", "1e30")
    assert r.returncode == 0, r.stderr
    assert "status: nonfinite" in r.stdout
    assert "peak tracking errors: none (the run diverged" in r.stdout


def test_simulate_drop_writes_its_trajectory_and_figure(tmp_path):
    # The open-loop drop's --out/--plot: z in the CSV follows the closed form of
    # test_integrate (FF under constant thrust and drag, then landed); no state reference
    # (nan), the input's reference is the applied thrust, no controller phase (-1).
    import csv
    import json
    import math

    from test_integrate import THRUST, Z_LANDED, drop_closed_form

    out, fig = tmp_path / "drop", tmp_path / "drop.png"
    r = run("simulate", "drop", "--t-final", "1.0", "--out", str(out), "--plot", str(fig))
    assert r.returncode == 0, r.stderr
    assert fig.stat().st_size > 10_000
    rows = list(csv.DictReader(open(out / "trajectory.csv")))
    assert len(rows) == 1001
    t_c, z, _, _ = drop_closed_form(2.0, 0.5)
    for row in rows[::50]:
        t = float(row["t"])
        if t < t_c:  # %.10g in the CSV: 1e-9 m at z ~ 2 m; RK4's error ~1e-13
            assert abs(float(row["z"]) - z(t)) < 1e-8, t
        else:  # landed: z held at β + ℓ sin γ by the reset (the CSV's %.10g again)
            assert abs(float(row["z"]) - Z_LANDED) < 1e-8, t
    assert all(math.isnan(float(row[c])) for row in rows for c in ("x_ref", "z_ref"))
    # The default --thrust 0.4 m g, split equally: test_integrate's THRUST / 2 (1.962 N).
    assert all(abs(float(row[c]) - THRUST / 2) < 1e-9 for row in rows  # %.10g of 1.962
               for c in ("F1_ref", "F2_ref", "F1", "F2"))
    assert {row["phase"] for row in rows} == {"-1"}
    meta = json.load(open(out / "run.json"))
    assert [(tr["from"], tr["to"]) for tr in meta["transitions"]] == [("FF", "LL")]
    assert abs(meta["transitions"][0]["t"] - t_c) < 1e-9
    before = (out / "trajectory.csv").read_bytes()
    r2 = run("simulate", "drop", "--out", str(out))
    assert r2.returncode == 2 and "--force" in r2.stderr
    assert (out / "trajectory.csv").read_bytes() == before


def test_simulate_landing_bad_height():
    r = run("simulate", "landing", "--height", "1.0")
    assert r.returncode == 2 and "--height 1.0 must be above the landed height" in r.stderr


def test_the_compile_cache_goes_where_the_environment_says(monkeypatch, tmp_path):
    import jax

    from quadhybrid import cli, program_cache

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        monkeypatch.setenv("QUADHYBRID_CACHE_DIR", str(tmp_path / "xla"))
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xla")
        assert program_cache.directory() == str(tmp_path / "xla" / "programs")
        program_cache.set_directory(None)
        jax.config.update("jax_compilation_cache_dir", before)
        monkeypatch.setenv("QUADHYBRID_CACHE_DIR", "off")  # turned off: nothing set
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir == before
        assert program_cache.directory() is None
        monkeypatch.delenv("QUADHYBRID_CACHE_DIR")
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xdg" / "quadhybrid" / "xla")
        assert program_cache.directory() == os.path.join(jax.config.jax_compilation_cache_dir,
                                                         "programs")
        jax.config.update("jax_compilation_cache_dir", before)
        program_cache.set_directory(None)
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))  # the user's wins
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir == before
        assert program_cache.directory() is None  # nor keeps programs there
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
        (tmp_path / "a_file").write_text("")
        monkeypatch.setenv("QUADHYBRID_CACHE_DIR", str(tmp_path / "a_file" / "xla"))
        with pytest.raises(cli.UsageError, match="QUADHYBRID_CACHE_DIR=.*a_file/xla"):
            cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir == before
        assert program_cache.directory() is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        program_cache.set_directory(None)


def test_a_stored_program_is_read_back_untraced_and_computes_the_same(tmp_path):
    # program_cache on a small program: a Python counter counts its traces. A fresh `jit` of
    # a fresh function (what a new process has) finds the stored program and never traces
    # it; another key, argument shape or trace setting (trig's choice) is another program; a
    # damaged file is warned of and replaced, never read as a program.
    import jax
    import jax.numpy as jnp
    import numpy as np

    from quadhybrid import program_cache, trig

    traces = []

    def make():  # a new function object each time: JAX's in-memory trace cache misses
        def f(x, d):
            traces.append(x.shape)
            return {"y": trig.sin(x) * d["a"] + x**2}
        return jax.jit(f)

    def get(args, key="k"):
        return program_cache.exported(make(), args, "t", key)

    store = tmp_path / "programs"
    args = (jnp.linspace(0.0, 1.0, 8), {"a": jnp.full(8, 2.0)})
    want = np.asarray(make()(*args)["y"])
    traces.clear()
    program_cache.set_directory(str(store))
    try:
        assert get(args)[1] is False and len(traces) == 1
        [path] = store.iterdir()  # the program of (args, "k"), damaged below
        exp, stored = get(args)
        assert stored and len(traces) == 1  # read back
        np.testing.assert_array_equal(np.asarray(jax.jit(exp.call)(*args)["y"]), want)
        get(args, key="other")
        get((jnp.zeros(4), {"a": jnp.ones(4)}))
        with trig.library(not trig.using_library()):
            assert get(args)[1] is False
        assert len(traces) == 4 and len(list(store.iterdir())) == 4
        # (not found by its bytes: another key's export of the same function can be the same
        # bytes, as under JAX 0.12)
        assert path.read_bytes() == bytes(exp.serialize())
        path.write_bytes(b"not a program")
        with pytest.warns(program_cache.ProgramCacheWarning, match="not a stored program"):
            exp, stored = get(args)
        assert not stored and len(traces) == 5
        assert path.read_bytes() == bytes(exp.serialize())  # replaced whole
        assert get(args)[1] and len(traces) == 5
    finally:
        program_cache.set_directory(None)
    assert get(args)[1] is False and len(traces) == 6  # no store: traced every time


def test_a_stored_program_that_does_not_lower_here_is_replaced(tmp_path):
    # sweep's call of a stored program: a file that deserializes but holds a program for
    # other argument shapes (what a damaged or mismatched module amounts to) fails to lower;
    # it is warned of and replaced by a fresh trace, and the call computes the right values.
    import jax
    import jax.numpy as jnp
    import numpy as np

    from quadhybrid import program_cache, sweep

    prog = jax.jit(lambda x: {"y": 2 * x + 1})
    small, big = (jnp.arange(4.0),), (jnp.arange(8.0),)
    store = tmp_path / "programs"
    program_cache.set_directory(str(store))
    try:
        sweep._exported_call(prog, small, 1, "k")
        [other] = list(store.iterdir())
        sweep._exported_call(prog, big, 1, "k")
        [path] = [p for p in store.iterdir() if p != other]
        path.write_bytes(other.read_bytes())  # reads back as a program of shape (4,)
        with pytest.warns(program_cache.ProgramCacheWarning, match="does not lower or compile"):
            call = sweep._exported_call(prog, big, 1, "k")
        np.testing.assert_array_equal(np.asarray(call(*big)["y"]), 2 * np.arange(8.0) + 1)
        assert path.read_bytes() != other.read_bytes()  # replaced
    finally:
        program_cache.set_directory(None)


def test_a_program_traced_after_the_sources_changed_is_not_stored(tmp_path):
    # The digest names the sources as the process imported them; if the files on disk no
    # longer match it (an edit since, which a lazily imported module may already carry), a
    # traced program is not stored under either digest. The memo stands in for the edit.
    import jax
    import jax.numpy as jnp

    from quadhybrid import program_cache

    store = tmp_path / "programs"
    root = program_cache._PACKAGE
    taken = program_cache._SOURCE[root]
    assert taken == program_cache._read_digest(root)  # taken at import, of these files
    program_cache.set_directory(str(store))
    try:
        program_cache._SOURCE[root] = "0" * 64
        with pytest.warns(program_cache.ProgramCacheWarning, match="sources changed"):
            exp, stored = program_cache.exported(jax.jit(lambda x: x + 1), (jnp.zeros(3),),
                                                 "t", "k")
        assert not stored and not store.exists()
        program_cache._SOURCE[root] = taken
        program_cache.exported(jax.jit(lambda x: x + 1), (jnp.zeros(3),), "t", "k")
        assert len(list(store.iterdir())) == 1  # the files match again: stored
    finally:
        program_cache._SOURCE[root] = taken
        program_cache.set_directory(None)


def test_the_trace_settings_name_settings_this_jax_has():
    import jax

    from quadhybrid import program_cache

    # a misspelt name would be skipped silently by trace_settings: every listed one exists
    missing = [n for n in program_cache._JAX_SETTINGS if n not in jax.config.values]
    assert not missing, missing
    names = dict(program_cache.trace_settings())
    assert {"trig_library", "jax_enable_x64", "jax_default_prng_impl"} <= set(names)
    assert names["jax_enable_x64"] == str(jax.config.jax_enable_x64)


def test_the_source_digest_changes_with_any_module(tmp_path):
    from quadhybrid.program_cache import source_digest

    for name in ("a", "b"):
        (tmp_path / name / "sub").mkdir(parents=True)
        (tmp_path / name / "m.py").write_text("x = 1\n")
        (tmp_path / name / "sub" / "n.py").write_text("y = 2\n")
        (tmp_path / name / "notes.txt").write_text(name)  # not source: ignored
    assert source_digest(str(tmp_path / "a")) == source_digest(str(tmp_path / "b"))
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "m.py").write_text("x = 1\n")
    (tmp_path / "c" / "n.py").write_text("y = 2\n")  # the same files, another layout
    (tmp_path / "d" / "sub").mkdir(parents=True)
    (tmp_path / "d" / "m.py").write_text("x = 1\n")
    (tmp_path / "d" / "sub" / "n.py").write_text("y = 3\n")  # one byte
    digests = {source_digest(str(tmp_path / n)) for n in "acd"}
    assert len(digests) == 3

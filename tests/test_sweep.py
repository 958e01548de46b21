"""The sweep engine: config validation, statistics, determinism, resume, replay, several
processes, and physics sanity across a sweep.

Sweeps here are small (tens of runs, dt = 2 ms) so that compiles dominate; subprocesses
share the session's persistent compilation cache (see conftest).
"""

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.stats import binomtest

from _jaxprs import primitives
from quadhybrid.config import AXES, ConfigError, parse_config
from quadhybrid.model import FF as FF_
from quadhybrid.model import LL as LL_
from quadhybrid.model import TL as TL_
from quadhybrid.stats import clopper_pearson

SMALL = """
[sweep]
maneuver = "takeoff"
runs = 24
chunk = {chunk}
seed = 3
precision = "float32"
t_final = 2.0
dt = 0.002
worst = 0

[design]
sigma1 = 0.5
sigma2 = 1.0

[uncertainty]
lam_x = {{ dist = "uniform", low = 0.5, high = 1.5 }}
lam_h = {{ dist = "uniform", low = 6.0, high = 12.0 }}
noise_uniform = {{ values = [0.0, 0.8] }}
"""


#: SMALL for a claim: one restriction set, not a grid (config refuses a grid with a [claim]):
#: noise uniform on [0, 0.8] N < σ2 = 1 N, 48 runs in 3 chunks; the same static config.
CLAIM_SMALL = SMALL.format(chunk=16).replace("runs = 24", "runs = 48").replace(
    "noise_uniform = { values = [0.0, 0.8] }",
    'noise_uniform = { dist = "uniform", low = 0.0, high = 0.8 }')


def cli(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "quadhybrid.cli", *args], capture_output=True,
                          text=True, timeout=600, env=env, **kw)


def run_sweep_text(tmp_path, env, text):
    """Run a sweep from config text into tmp_path/out: (summary dict, dataset columns)."""
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out), env=env)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "summary.json").read_text()), dataset(out)


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def dataset(out):
    """The sweep's Parquet parts read as one table (as a user would), as a dict of columns."""
    return pq.read_table(os.path.join(out, "parts")).sort_by("run").to_pydict()


# --- Config validation: at least 15 kinds of bad config ---------------------------------------

BASE = '[sweep]\nmaneuver = "takeoff"\nruns = 10\n'
BAD = [
    (BASE + "colour = 3\n", "sweep.colour: unknown key"),
    ("[sweep]\nruns = 10\n[tubes]\nx = 1\n", "config.tubes: unknown key"),
    (BASE + "[uncertainty]\nlam_q = 1.0\n", "uncertainty.lam_q: unknown key"),
    (BASE.replace("10", '"ten"'), "sweep.runs = 'ten': must be an integer"),
    (BASE.replace("10", "-5"), "sweep.runs = -5: must be > 0"),
    (BASE.replace("10", "2.5"), "sweep.runs = 2.5: must be an integer"),
    (BASE + "dt = nan\n", "sweep.dt = nan: must be finite"),
    (BASE + "dt = 0.1\nt_final = 0.05\n", "sweep.t_final = 0.05: must be >= sweep.dt"),
    (BASE + "[uncertainty]\nbeta = [1.0, 1.02]\n", "uncertainty.beta = [1.0, 1.02]: must be a "
     "number, {values=[...]}, {linspace=[a, b, n]} or {dist=...} (a grid of these values: "
     "{ values = [1.0, 1.02] })"),
    (BASE + "chunk = 100000000\n", "sweep.chunk = 100000000: is more than the sweep's 10 runs "
     "and than 65536"),
    (BASE + "dt = 1e-300\n", "sweep.t_final = 2.0, sweep.dt = 1e-300: 2e+300 steps, more than "
     "a run may take"),
    (BASE + 'precision = "float16"\n', "sweep.precision = 'float16'"),
    (BASE.replace('"takeoff"', '"hover"'), "sweep.maneuver = 'hover'"),
    (BASE + "[uncertainty]\nlam_x = { dist = 'uniform', low = 2.0, high = 1.0 }\n",
     "uncertainty.lam_x.low = 2.0: must be < high = 1.0 (inverted range)"),
    (BASE + "[uncertainty]\nlam_h = { linspace = [10, 5, 3] }\n",
     "uncertainty.lam_h.linspace = [10, 5, 3]: is an inverted range"),
    (BASE + "[uncertainty]\nbeta = { dist = 'normal', mean = 1.0, std = 0.0 }\n",
     "uncertainty.beta.std = 0.0: must be > 0"),
    (BASE + "[uncertainty]\nlam_z = -1.0\n", "uncertainty.lam_z = -1.0: must be >= 0"),
    (BASE + "[uncertainty]\nbeta = { dist = 'gamma', k = 1 }\n", "uncertainty.beta.dist = 'gamma'"),
    (BASE + "[uncertainty]\nbeta = { dist = 'uniform', low = 1.0 }\n",
     "uncertainty.beta.high: missing"),
    (BASE + "[design]\nsigma1 = 1.5\nsigma2 = 1.0\n",
     "design.sigma2 = 1.0: must be > design.sigma1 = 1.5"),
    (BASE + "[design]\nkp = 3.0\n", "design.kp: unknown key"),
    # σ2 may be a grid (an axis, config.DESIGN_AXES): every value above σ1, and no distribution
    (BASE + "[design]\nsigma1 = 0.5\nsigma2 = { values = [2.0, 0.4] }\n",
     "design.sigma2.values[1] = 0.4: must be > design.sigma1 = 0.5"),
    (BASE + "[design]\nsigma2 = { dist = 'uniform', low = 1.0, high = 2.0 }\n",
     "design.sigma2 = {'dist': 'uniform', 'low': 1.0, 'high': 2.0}: is a design choice: a "
     "number or a grid"),
    (BASE + "[design]\nsigma2 = { linspace = [0.2, 2.0, 4] }\n",
     "design.sigma2.linspace = [0.2, 2.0, 4]: its value 0.2: must be > design.sigma1 = 0.5"),
    (BASE + "[design]\nsigma2 = { linspace = [3.0, 1.0, 3] }\n",
     "design.sigma2.linspace = [3.0, 1.0, 3]: is an inverted range"),
    (BASE + "[uncertainty]\nsigma2 = 2.0\n",
     "uncertainty.sigma2 = 2.0: is a design choice: give it in [design]"),
    (BASE + "[vehicle]\nm = -1.0\n", "vehicle.m = -1.0: must be > 0"),
    (BASE + "[vehicle]\ngamma = 2.0\n", "vehicle.gamma = 2.0: must be in (0, pi/2)"),
    (BASE + "[tube]\nx = 0\n", "tube.x = 0: must be > 0"),
    (BASE + "[uncertainty]\nlam_x = { values = [] }\n", "uncertainty.lam_x.values = []"),
    ("[sweep\nruns = 1\n", "not valid TOML"),
    ("[tube]\nx = 1.0\n", "sweep: missing section [sweep]"),
    (BASE + "[gains]\nKP = -70.0\n", "gains.KP = -70.0: must be >= 0"),
    (BASE + "[gains]\nKq = 1.0\n", "gains.Kq: unknown key"),
    (BASE + "[uncertainty]\ninit_theta = 0.1\n",
     "uncertainty.init_theta: must be 0 for a take-off starting landed"),
    (BASE + "[initial]\ntheta = 1.3\n", "initial.theta = 1.3: must be < 1.2 rad"),
    (BASE + "[initial]\nheight = 2.0\n", "initial.height = 2.0: is the landing's hover height"),
    # ℓ follows an overridden ℓ_g: β̄ + ℓ_g tan γ = 1.02 + 0.6 tan 10° = 1.1258 m
    ('[sweep]\nmaneuver = "landing"\nruns = 10\n[vehicle]\nl_g = 0.6\n[initial]\n'
     'height = 1.1\n', "initial.height = 1.1: must be above the landed height 1.126 m"),
    (BASE + "[claim]\nproperty = 'sec6_supervisor'\nrestrict_kind = 'bogus'\n",
     "claim.restrict_kind: needs claim.restrict_axis"),
    (BASE + "[claim]\nproperty = 'prop9'\n", "claim.property = 'prop9': must be one of"),
    (BASE + "[claim]\nproperty = 'sec6_supervisor'\np_max = 1.5\n",
     "claim.p_max = 1.5: must be < 1"),
    (BASE + "[claim]\nproperty = 'sec6_supervisor'\nrestrict_axis = 'noise_uniform'\n"
     "restrict_search = [2.0, 1.0]\n", "claim.restrict_search = [2.0, 1.0]: is an inverted"),
    (BASE + "[claim]\nproperty = 'sec6_supervisor'\nsequential = 'yes'\n",
     "claim.sequential = 'yes': must be true or false"),
    (BASE + "sampling = 'sobol'\n[claim]\nproperty = 'sec6_supervisor'\n",
     "sweep.sampling = 'sobol': must be 'random' in a config with a [claim]"),
    (BASE + "[claim]\nproperty = 'landing_transitions'\n",
     "claim.property = 'landing_transitions': is a statement about a landing, and this "
     "config's sweep.maneuver = 'takeoff'"),
    (BASE + "[uncertainty]\nnoise_uniform = { values = [0.5, 6.0] }\n[claim]\n"
     "property = 'sec6_supervisor'\n",
     "uncertainty.noise_uniform = [0.5, 6.0]: is a grid, in a config with a [claim]"),
    (BASE + "[design]\nsigma2 = { values = [1.0, 2.0] }\n[claim]\nproperty = 'sec6_supervisor'\n",
     "design.sigma2 = [1.0, 2.0]: is a grid, in a config with a [claim]"),
    (BASE + "[uncertainty]\nlam_h = { values = [6.0, 1e300] }\n",
     "uncertainty.lam_h = [6.0, 1e+300]: is beyond the range of sweep.precision = 'float32'"),
    (BASE + "[vehicle]\nm = 1e300\n",
     "vehicle.m = 1e+300: is beyond the range of sweep.precision = 'float32'"),
    (BASE + "[design]\nt_tilt = 1e-50\n",
     "design.t_tilt = 1e-50: is below the normal range of sweep.precision = 'float32'"),
    # seeds are held to 32 bits (without 64-bit mode JAX keeps only those: 2**32 is key(0))
    (BASE + "seed = 4294967296\n", "sweep.seed = 4294967296: must be in [0, 4294967295]"),
    (BASE + "t_final = 0.01\nhold = 20\n", "sweep.hold = 20: must be <= the run's steps, "
     "sweep.t_final / sweep.dt = 10"),
    (BASE + "[tube]\nt_start = 5.0\n", "tube.t_start = 5.0: must be < sweep.t_final = 2.0"),
    (BASE + "[design]\ntheta_on = -1.0\n", "design.theta_on = -1.0: must be > 0"),
    (BASE + "[design]\nt_ramp = 0.0\n", "design.t_ramp = 0.0: must be > 0"),
    (BASE + "[design]\ntheta_off = 0.25\n",
     "design.theta_off = 0.25: must be < design.theta_on = 0.2"),
    (BASE + "[design]\ntheta_on = 0.35\n", "design.theta_on = 0.35: must be < design.theta_bar"),
    # β̄ + ℓ sin γ = 1.02 + 0.3046 sin 10° = 1.0729 m
    ('[sweep]\nmaneuver = "landing"\nruns = 10\n[initial]\nheight = 0.5\n',
     "initial.height = 0.5: must be above the landed height 1.073 m"),
    ('[sweep]\nmaneuver = "landing"\nruns = 10\n[initial]\nheight = 1.2\n'
     "[uncertainty]\nbeta = { values = [1.0, 1.2] }\n",
     "initial.height = 1.2: must be above the landed height 1.253 m (ground up to β = 1.2 m"),
    # 1.1 − 0.5 m starts below the ground; tilted by 0.5 rad the lower foot reaches
    # β̄ + ℓ sin(γ + 0.5) = 1.02 + 0.30463 sin(0.67453) = 1.2103 m
    ('[sweep]\nmaneuver = "landing"\nruns = 10\n[initial]\nheight = 1.1\n'
     "[uncertainty]\ninit_z = { dist = 'uniform', low = -0.5, high = 0.0 }\n",
     "initial.height + init_z = 1.1 + (-0.5) m is not"),
    ('[sweep]\nmaneuver = "landing"\nruns = 10\n[initial]\nheight = 1.1\n'
     "[uncertainty]\ninit_theta = { values = [-0.5, 0.1] }\n",
     "initial.height = 1.1: must be above the landed height 1.21 m"),
    (BASE + "[uncertainty]\nbeta = { dist = 'truncnormal', mean = 5.0, std = 0.01, low = 0.97, "
     "high = 1.02 }\n", "uncertainty.beta: [low, high] = [0.97, 1.02] lies 398 std from mean"),
    (BASE + "[uncertainty]\nlam_h = { values = [6.0, 8.0, 6.0] }\n",
     "uncertainty.lam_h.values[2] = 6.0: repeats an earlier value"),
    (BASE + "[uncertainty]\nlam_h = { linspace = [6.0, 6.0, 3] }\n",
     "uncertainty.lam_h.linspace = [6.0, 6.0, 3]: repeats one value"),
    # a list or a table where a name goes: named, not a TypeError (unhashable)
    (BASE + "[uncertainty]\nlam_x = { dist = ['uniform'], low = 0.5, high = 1.5 }\n",
     "uncertainty.lam_x.dist = ['uniform']: must be one of uniform, normal, truncnormal"),
    (BASE + "[uncertainty]\nlam_x = { dist = { a = 1 } }\n",
     "uncertainty.lam_x.dist = {'a': 1}: must be one of"),
    (BASE + "[claim]\nproperty = ['sec6_supervisor']\n",
     "claim.property = ['sec6_supervisor']: must be one of"),
    (BASE.replace('"takeoff"', '["takeoff"]'), "sweep.maneuver = ['takeoff']: must be one of"),
    # 1.0 / 0.4 = 2.5 steps: the engine would end the runs at 2 x 0.4 = 0.8 s
    (BASE + "dt = 0.4\nt_final = 1.0\n", "sweep.t_final = 1.0: must be a whole number of "
     "steps of sweep.dt = 0.4 (1.0 / 0.4 = 2.5; the runs would end at 0.8 s)"),
]


@pytest.mark.parametrize("text,needle", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_configs_name_the_key_and_value(text, needle):
    with pytest.raises(ConfigError) as e:
        parse_config(text)
    assert needle in str(e.value)


def test_a_directory_swept_before_a_results_change_is_not_resumed(tmp_path, monkeypatch):
    # The digest holds config.RESULTS_VERSION: after a change of what runs give, the old
    # directory is "a different config" (refused, or discarded with --force), never resumed.
    from quadhybrid import config, runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = str(tmp_path / "out")
    runner.prepare_output(out, cfg)
    old = cfg.digest()
    monkeypatch.setattr(config, "RESULTS_VERSION", config.RESULTS_VERSION + 1)
    assert cfg.digest() != old
    with pytest.raises(ConfigError, match="holds results of a different config.*it differs in "
                       "results_version\\)"):
        runner.prepare_output(out, cfg)
    # the refusal names the fields that differ from the manifest's config
    other = cfg.with_overrides(seed=9, chunk=8)
    with pytest.raises(ConfigError, match="it differs in chunk, results_version, seed\\)"):
        runner.prepare_output(out, other)
    # and `report` / `replay` on it (load_output_config) say why they do not read it
    with pytest.raises(ConfigError, match="it differs in results_version: swept by another "
                       "version of quadhybrid, whose results this one does not read"):
        runner.load_output_config(out)


def test_a_config_whose_text_does_not_hold_its_values_is_not_swept(tmp_path):
    # replace() leaves the TOML text as it was: its directory's config.toml would describe
    # another sweep, so nothing is created (with_overrides writes the values into the text).
    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="does not hold its values"):
        runner.prepare_output(str(out), cfg.replace(runs=3))
    assert not out.exists()
    runner.prepare_output(str(out), cfg.with_overrides(runs=3))
    assert parse_config((out / "config.toml").read_text()).runs == 3


def test_command_line_overrides_are_written_into_the_config_text():
    cfg = parse_config(textwrap.dedent(SMALL.format(chunk=16)))
    over = cfg.with_overrides(runs=4, seed=7, precision="float64")
    # The rewritten text, read on its own, is the overridden config (what config.toml holds).
    again = parse_config(over.source)
    assert again.digest() == over.digest() == cfg.replace(runs=4, seed=7,
                                                          precision="float64").digest()
    assert (again.runs, again.seed, again.precision, again.chunk) == (4, 7, "float64", 16)
    assert "runs = 4  # set on the command line (--runs)" in over.source
    for kw, needle in ((dict(seed=-1), "--seed = -1: must be >= 0"),
                       (dict(runs=0), "--runs = 0: must be > 0"),
                       (dict(seed=2**32), "--seed = 4294967296: must be <= 4294967295")):
        with pytest.raises(ConfigError, match=re.escape(needle)):
            cfg.with_overrides(**kw)
    # A rule broken by a command-line value names the option; one whose key the command line
    # did not set names the config key. 1000001 runs in chunks of 1: more than 10**6 chunks.
    one = parse_config(BASE.replace("runs = 10", "runs = 10\nchunk = 1"))
    with pytest.raises(ConfigError, match=re.escape("sweep.chunk = 1: splits the 1000001 runs")):
        one.with_overrides(runs=1000001)
    with pytest.raises(ConfigError, match=re.escape("--chunk = 1: splits the 1000001 runs")):
        parse_config(BASE.replace("10", "1000001")).with_overrides(chunk=1)


def test_the_run_count_bound_is_the_32_bit_index():
    # one cell: 2**31 - 1 runs (indices 0 .. 2**31 - 2, and the count itself, fit an int32)
    # in chunks of 4096 (524,288 chunks) is a sweep; one run more is not
    one = BASE.replace("runs = 10", "runs = {}\nchunk = 4096")
    assert parse_config(one.format(2**31 - 1)).total_runs == 2**31 - 1
    with pytest.raises(ConfigError, match="a sweep holds at most 2147483647"):
        parse_config(one.format(2**31))


@pytest.mark.parametrize("t_final,dt", [(3.0, 0.001), (0.0115, 0.0005), (2.0, 0.0001),
                                        (1.7, 0.01), (0.3, 0.1), (5.0, 1e-5), (2.0, 0.004)])
def test_a_horizon_of_whole_steps_is_accepted(t_final, dt):
    # decimal values that divide (each quotient an integer by hand): accepted, with the
    # engine's own step count round(t_final / dt)
    from quadhybrid.config import whole_steps

    cfg = parse_config(BASE + f"t_final = {t_final!r}\ndt = {dt!r}\n")
    assert whole_steps(cfg.t_final, cfg.dt) == round(t_final / dt)


@pytest.mark.parametrize("t_final,dt", [(1.0000000001, 0.001), (2.000000001, 0.001),
                                        (0.0115, 0.001), (2.0, 0.003)])
def test_a_horizon_off_whole_steps_is_refused(t_final, dt):
    with pytest.raises(ConfigError, match="must be a whole number of steps of sweep.dt"):
        parse_config(BASE + f"t_final = {t_final!r}\ndt = {dt!r}\n")


def test_a_directory_swept_with_a_rounded_horizon_is_still_read(tmp_path):
    # a sweep directory whose config predates the whole-steps check (its runs ended at
    # round(t_final / dt) steps) is still read by report and replay
    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    runner.prepare_output(str(out), cfg)
    text = cfg.source.replace("t_final = 2.0\ndt = 0.002", "t_final = 1.0\ndt = 0.003")
    with pytest.raises(ConfigError, match="whole number of steps"):  # a new sweep: refused
        parse_config(text)
    old = parse_config(text, swept=True)
    (out / "config.toml").write_text(old.source)
    man = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps({**man, "digest": old.digest()}))
    assert runner.load_output_config(str(out)).digest() == old.digest()


def test_overrides_of_quoted_keys_and_of_an_inline_sweep_table():
    # a quoted key is the same TOML key: overridden in place, not a duplicate-key error
    cfg = parse_config('[sweep]\n"runs" = 500\n\'chunk\' = 8\n').with_overrides(runs=3, chunk=4)
    assert (cfg.runs, cfg.chunk) == (3, 4) and '"runs"' not in cfg.source
    assert parse_config(cfg.source).digest() == cfg.digest()
    # an inline [sweep] table has no lines to rewrite: refused as such, not as invalid TOML
    inline = parse_config('sweep = { maneuver = "takeoff", runs = 4, chunk = 8 }\n')
    with pytest.raises(ConfigError, match=re.escape("cannot write --runs into this config's "
                                                    "text")):
        inline.with_overrides(runs=3)


@pytest.mark.parametrize("mean,std,low,high", [
    (1.0, 0.01, 0.97, 1.02),    # straddling the mean (the quickstart's β)
    (1.0, 0.01, 1.05, 1.06),    # an upper tail, 5-6 std out
    (1.0, 0.01, 1.075, 1.079),  # 7.5-7.9 std: there Φ rounds to 1 - 3e-14 in float64
    (1.0, 0.01, 0.92, 0.925),   # a lower tail
])
def test_truncnormal_inverse_cdf_matches_scipy(mean, std, low, high):
    # A second method: scipy's truncnorm.ppf (which handles either tail in log space).
    from scipy.stats import truncnorm

    from quadhybrid.config import Axis
    from quadhybrid.sweep import _transform

    u = np.linspace(0.001, 0.999, 41)
    got = np.asarray(_transform(Axis("beta", "dist", dist="truncnormal",
                                     args=(mean, std, low, high)), jnp.asarray(u)))
    want = truncnorm.ppf(u, (low - mean) / std, (high - mean) / std, loc=mean, scale=std)
    # float64 on both sides; the inverse CDF's conditioning in the tails, a few ulp of Φ's
    # values around 1e-14 relative to the interval width: 1e-9 of the 5 mm width.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * (high - low))
    assert np.all(np.diff(got) > 0)  # increasing in u (QMC strata keep their order)


def test_bad_config_cli_exit_2_nothing_written(tmp_path):
    out = tmp_path / "out"
    for text, needle in (BAD[0], BAD[10], BAD[16]):
        r = cli("sweep", str(write(tmp_path, text)), "--out", str(out))
        assert r.returncode == 2, r.stderr
        assert needle in r.stderr
        assert not out.exists()
    r = cli("sweep", str(tmp_path / "missing.toml"), "--out", str(out))
    assert r.returncode == 2 and "not found" in r.stderr and not out.exists()


def test_valid_config_parses_grid_and_distributions():
    cfg = parse_config(SMALL.format(chunk=16))
    assert cfg.n_cells == 2 and cfg.total_runs == 48
    assert [a.kind for a in cfg.axes] == ["dist", "fixed", "dist", "fixed", "grid", "fixed",
                                          "fixed", "fixed", "fixed", "fixed", "fixed", "fixed"]
    assert cfg.axis("sigma2").values == (1.0,) and "sigma2" not in dict(cfg.design)
    assert cfg.digest() == parse_config(SMALL.format(chunk=16)).digest()
    assert cfg.digest() != parse_config(SMALL.format(chunk=32)).digest()


# --- Statistics ---------------------------------------------------------------------------------

@pytest.mark.parametrize("k,n", [(0, 10), (0, 3000), (3, 100), (50, 100), (100, 100), (1, 7)])
def test_clopper_pearson_matches_scipy_binomtest(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    lo, hi = clopper_pearson(k, n)
    # The beta quantiles (scipy.special.betaincinv) against binomtest's exact method, which
    # finds the same ends as brentq roots (xtol 2e-12, though Brent's last step lands far
    # closer on these smooth CDFs: 1.4e-14 at most over these cases, so 1e-12 has room).
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)


def test_the_intervals_are_scipy_stats_beta_quantiles_to_the_bit():
    # stats takes them from scipy.special.betaincinv so as not to import scipy.stats: the
    # summaries' numbers must stay those of beta.ppf, the textbook form, exactly.
    from scipy.stats import beta

    from quadhybrid.stats import upper_bound

    a = 1 - 0.95  # 0.05000000000000004, as clopper_pearson computes it
    for n in (1, 2, 7, 16, 48, 100, 2995, 10_000, 1_000_000):
        for k in sorted({0, 1, 3, n // 3, n // 2, n - 1, n} & set(range(n + 1))):
            lo, hi = clopper_pearson(k, n)
            assert lo == (0.0 if k == 0 else beta.ppf(a / 2, k, n - k + 1)), (k, n)
            assert hi == (1.0 if k == n else beta.ppf(1 - a / 2, k + 1, n - k)), (k, n)
            assert upper_bound(k, n) == (1.0 if k == n else beta.ppf(0.95, k + 1, n - k))


def test_zero_failures_upper_bound_is_rule_of_three():
    # Two-sided 95 %: 1 − 0.025^(1/n) ≈ 3.69 / n; the one-sided rule of three is 3 / n.
    _, hi = clopper_pearson(0, 3000)
    assert hi == pytest.approx(1 - 0.025 ** (1 / 3000), rel=1e-9)
    assert 3 / 3000 < hi < 3.7 / 3000


def test_clopper_pearson_coverage_on_synthetic_bernoulli():
    # The exact interval is conservative: coverage >= 95 % for every p. 4000 replications
    # give a standard error of 0.34 %; require >= 94 % (3 s.e. below the nominal level).
    rng = np.random.default_rng(0)
    for p, n in ((0.01, 300), (0.2, 50), (0.5, 40)):
        ks = rng.binomial(n, p, size=4000)
        cover = np.mean([lo <= p <= hi for lo, hi in (clopper_pearson(int(k), n) for k in ks)])
        assert cover >= 0.94, (p, n, cover)


# --- Transition analysis (sweep.analyse_transitions): buffers built by hand --------------------

def _analyse(maneuver, pairs, count=None, size=None):
    """analyse_transitions on a buffer of `size` slots holding `pairs` at times 0.1, 0.2, ...;
    `count` the engine's total (> len(pairs) when the buffer overflowed)."""
    from quadhybrid.sweep import analyse_transitions

    size = len(pairs) if size is None else size
    t = np.full(size, np.nan)
    q = np.full((2, size), -1)
    t[:len(pairs)] = 0.1 * np.arange(1, len(pairs) + 1)
    if pairs:
        q[:, :len(pairs)] = np.asarray(pairs).T
    return analyse_transitions(maneuver, t, q[0], q[1], len(pairs) if count is None else count)


def test_analyse_transitions_counts_what_the_intended_sequence_leaves():
    # The definition: a transition is spurious unless it is the next one of an intended
    # sequence (take-off: LL>TL, TL>FF; landing: FF>TL, TL>LL or FF>LL), matched in order,
    # keeping the intended sequence that leaves the fewest spurious (then fewest missing).
    assert _analyse("takeoff", [(LL_, TL_), (TL_, FF_)]) == ("LL>TL>FF", 0, np.inf, "")
    # A bounce back to LL during the tilt: TL>LL and the second LL>TL are extra (2, first at
    # the bounce, 0.2 s); the intended pair is still found around them.
    seq, spur, t1, kinds = _analyse("takeoff", [(LL_, TL_), (TL_, LL_), (LL_, TL_), (TL_, FF_)])
    assert (seq, spur, kinds) == ("LL>TL>LL>TL>FF", 2, "TL>LL;LL>TL")
    assert t1 == pytest.approx(0.2)
    # Landing: straight into LL is an intended sequence of its own, no spurious transition.
    assert _analyse("landing", [(FF_, LL_)])[:2] == ("FF>LL", 0)
    assert _analyse("landing", [(FF_, TL_), (TL_, LL_)])[:2] == ("FF>TL>LL", 0)
    # A touch-and-go then a level landing: against FF>TL>LL, TL>FF and FF>LL are extra (2,
    # TL>LL missing); against FF>LL, FF>TL and TL>FF are (2, none missing): the latter kept.
    seq, spur, t1, kinds = _analyse("landing", [(FF_, TL_), (TL_, FF_), (FF_, LL_)])
    assert (seq, spur, kinds) == ("FF>TL>FF>LL", 2, "FF>TL;TL>FF")
    assert t1 == pytest.approx(0.1)
    # Nothing happened: no sequence, nothing spurious.
    assert _analyse("takeoff", []) == ("", 0, np.inf, "")


def test_the_time_of_the_alpha_theta_law_counts_the_switches_beyond_the_latch():
    # The take-off starts in the θ-only law and latches FF at most once (Takeoff.update): the
    # (α, θ) law was switched on iff the run switched more often than its latch alone.
    from quadhybrid.control import TakeoffState
    from quadhybrid.sweep import _t_tl_law

    inf = np.inf
    anchor = np.zeros((5, 4))
    anchor[:, 0] = 0.7  # the (last) switch-on time the anchor holds
    cs = TakeoffState(phase=np.zeros(5, np.int32), alpha_anchor=anchor, ff_anchor=np.zeros((5, 9)),
                      switches=np.array([0, 1, 1, 2, 3], np.int32), chatter=np.zeros(5, np.int32),
                      raw=np.zeros(5, bool), t_latch=np.array([inf, 0.2, inf, 0.9, 1.1]))
    # never switched; latched from θ-only; switched on, not latched; on then latched;
    # on, back to θ-only, latched
    np.testing.assert_array_equal(_t_tl_law(cs), [inf, inf, 0.7, 0.7, 0.7])


def test_the_records_of_a_stopped_run_and_of_a_law_never_on_say_never():
    # chunk_rows on a hand-made chunk output of three take-offs (LL -> TL -> FF, 1000 steps):
    # run 0 finished after the (α, θ) law (two switches); run 1 finished after latching FF
    # from the θ-only law (one switch: the latch); run 2 overturned at 0.5 s. A stopped run's
    # saturation fraction is not a fraction of the whole run, and errors under a law never on
    # are not the accumulator's 0: both NaN, never a number that could be averaged in.
    from quadhybrid.integrate import Status
    from quadhybrid.runner import chunk_rows

    cfg = parse_config(SMALL.format(chunk=16))
    z3 = np.zeros((3, 3))
    tr_t = np.full((3, 16), np.inf)
    tr_t[:, :2] = [0.01, 0.9]
    tr_f, tr_to = np.zeros((3, 16), np.int32), np.zeros((3, 16), np.int32)
    tr_f[:, :2], tr_to[:, :2] = [LL_, TL_], [TL_, FF_]
    out = dict(
        sampled={a: np.zeros(3) for a in AXES}, status=np.array([0, 0, Status.OVERTURNED]),
        t_stop=np.array([2.0, 2.0, 0.5]), err_max=z3 + 0.01, err_final=z3 + 0.01,
        t_violate=np.full(3, np.inf), tr_t=tr_t, tr_from=tr_f, tr_to=tr_to,
        tr_count=np.array([2, 2, 1]), switches=np.array([2, 1, 1]), chatter=np.zeros(3, int),
        sat_steps=np.array([10, 10, 10]), min_fz_ground=np.ones(3), min_clearance=np.ones(3),
        tl_in_ff=np.zeros(3, int), theta_max=np.full(3, 0.3), err_tl_law=z3 + 0.02,
        t_tl_law=np.array([0.8, np.inf, 0.4]), t_latch=np.array([0.9, 0.2, np.inf]))
    rows = chunk_rows(cfg, np.arange(3), out)
    np.testing.assert_array_equal(rows["saturation_fraction"], [10 / 1000, 10 / 1000, np.nan])
    for c in ("x", "z", "theta"):
        np.testing.assert_array_equal(rows[f"err_tl_law_{c}"], [0.02, np.nan, np.nan])
    np.testing.assert_array_equal(rows["t_tl_law"], [0.8, np.nan, 0.4])


def test_analyse_transitions_counts_an_overflow_as_spurious_and_marks_it():
    # The engine counts every transition but keeps only the buffer's: the ones past it are
    # unknown, so each counts as spurious and the sequence ends in ">...".
    pairs = [(LL_, TL_), (TL_, LL_), (LL_, TL_), (TL_, LL_)]
    seq, spur, t1, kinds = _analyse("takeoff", pairs, count=7)
    # kept: LL>TL intended, then TL>LL, LL>TL, TL>LL spurious (3); 7 − 4 = 3 beyond the buffer
    assert (seq, spur, kinds) == ("LL>TL>LL>TL>LL>...", 3 + 3, "TL>LL;LL>TL;TL>LL")
    assert t1 == pytest.approx(0.2)
    # A buffer exactly full is not an overflow.
    assert _analyse("takeoff", pairs, count=4)[:2] == ("LL>TL>LL>TL>LL", 3)
    # The buffer's unused slots (count < size) are not read.
    assert _analyse("takeoff", [(LL_, TL_), (TL_, FF_)], size=6) == ("LL>TL>FF", 0, np.inf, "")


# --- Determinism, resume, replay, several processes ------------------------------------------

@pytest.fixture(scope="session")
def cache_env(cache_env):
    """conftest's environment with one CPU device (the CLI's default is one per core): the
    sweeps of this file that are not about the device count run on one device, and those of
    SMALL's static config share the reference's program instead of compiling a multi-device
    one (a compile is most of a sweep's time here). The device-count tests force theirs
    through XLA_FLAGS, which wins (quadhybrid.devices); the default itself is test_cli's
    test_the_default_is_one_cpu_device_per_core."""
    return dict(cache_env, QUADHYBRID_CPU_DEVICES="1")


# The reference: SMALL with chunk 16 and the tube plot of its worst run (its report's
# single-run program, which `replay --plot` then reads back: sweep.run_curves).
REFERENCE = SMALL.format(chunk=16).replace("worst = 0", "worst = 1")


@pytest.fixture(scope="module")
def reference_sweep(tmp_path_factory, cache_env):
    """The REFERENCE sweep, one device: the reference dataset."""
    tmp = tmp_path_factory.mktemp("ref")
    out = tmp / "out"
    r = cli("sweep", str(write(tmp, REFERENCE)), "--out", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    return out, dataset(out), r.stdout


def assert_same(a, b):
    assert set(a) == set(b)
    for k in a:
        va, vb = np.asarray(a[k]), np.asarray(b[k])
        if va.dtype.kind == "f":
            np.testing.assert_array_equal(va, vb, err_msg=k)  # NaN == NaN here
        else:
            assert list(va) == list(vb), k


def test_sweep_prints_summary_and_writes_outputs(reference_sweep):
    out, data, stdout = reference_sweep
    assert "P(violation) [95% CI]" in stdout
    for name in ("summary.json", "report.md", "config.toml", "manifest.json",
                 "tube_error_hist.png", "rates_by_axis.png", "rates_by_sampled.png"):
        assert (out / name).exists(), name
    assert len(os.listdir(out / "parts")) == 3  # 48 runs in chunks of 16
    from quadhybrid.sweep import METRIC_COLUMNS  # the documented columns, in their order

    assert pq.read_table(out / "parts").column_names == list(METRIC_COLUMNS)
    assert sorted(data["run"]) == list(range(48))
    assert set(data["cell"]) == {0, 1}
    assert all(s == "LL>TL>FF" for s in data["mode_sequence"])
    # worst = 1: the run whose largest tube error, each over its tube's half-width, is the
    # sweep's largest is the report's worst, and its tube plot is drawn.
    cfg = parse_config(REFERENCE)
    norm = np.max([np.asarray(data[c], float) / w for c, w in
                   zip(("err_x", "err_z", "err_theta"), cfg.tube)], axis=0)
    k = int(data["run"][int(np.argmax(norm))])
    assert json.loads((out / "summary.json").read_text())["worst_runs_by_tube_error"] == [k]
    assert (out / f"worst_run_{k}.png").stat().st_size > 10_000
    assert f"worst_run_{k}.png" in (out / "report.md").read_text()
    # The sampled parameters' bins (λx and λH, uniform) partition the 48 runs and their
    # violations, from the least value drawn to the largest. By hand, 48 distinct values in
    # five bins: the quantile j/5 lies between the sorted values 9.4 j and 9.4 j + 1 (0-based),
    # so the bins hold the values 0-9, 10-18, 19-28, 29-37 and 38-47: 10, 9, 10, 9, 10 runs.
    summary = json.loads((out / "summary.json").read_text())
    for name, rows in summary["by_sampled_parameter"].items():
        v = np.asarray(data[name], float)
        assert [r["low"] for r in rows[1:]] == [r["high"] for r in rows[:-1]], name
        assert (rows[0]["low"], rows[-1]["high"]) == (v.min(), v.max()), name
        assert [r["runs"] for r in rows] == [10, 9, 10, 9, 10], rows
        assert sum(r["runs"] for r in rows) == 48
        assert sum(r["violation"]["k"] for r in rows) == summary["overall"]["violation"]["k"]
        assert sum(r["spurious"]["k"] for r in rows) == summary["overall"]["spurious"]["k"]
        viol = np.asarray(data["violation"], bool)
        for j, r in enumerate(rows):  # recounted from the dataset, with the bins' edges
            m = (v >= r["low"]) & ((v < r["high"]) | ((j == len(rows) - 1) & (v <= r["high"])))
            assert (r["runs"], r["violation"]["k"]) == (m.sum(), viol[m].sum()), (name, j)
    assert list(summary["by_sampled_parameter"]) == ["lam_x", "lam_h"]


def test_the_printed_table_keeps_its_columns_under_a_long_cell_label():
    # Three grid axes (say λH, the noise and σ2) make labels longer than the 38 characters
    # the grid column holds: every row's rates still start in the header's column.
    from quadhybrid.report import summary_table

    rate = {"p": 0.0, "ci_low": 0.0, "ci_high": 0.0074, "k": 0, "n": 500}
    grids = [{"lam_h": 6.0}, {"lam_h": 10.0, "noise_uniform": 0.5, "sigma2": 0.6}]
    summary = {"maneuver": "takeoff", "runs": 1000, "cells": 2, "status_counts": {},
               "cell_results": [{"cell": i, "grid": g, "violation": rate, "spurious": rate}
                                for i, g in enumerate(grids)],
               "overall": {"violation": rate, "spurious": rate}}
    lines = summary_table(summary).splitlines()[1:-1]
    assert len("lam_h=10, noise_uniform=0.5, sigma2=0.6") > 38
    assert {line.index(s) for line, s in zip(lines, ["P(violation)"] + ["0.0000"] * 3)} == {
        lines[0].index("P(violation)")}


def _four_runs_inputs(cfg):
    """(indices, inputs) of a 4-run given=True chunk program: every axis 1, cfg's seed."""
    from quadhybrid.sweep import with_seed

    return (jnp.arange(4, dtype=jnp.int32),
            with_seed(cfg, {a: jnp.ones(4, jnp.float32) for a in AXES}))


def test_a_chunk_program_traces_the_trigonometry_chosen_when_it_was_made():
    # The program's memo and a stored program's key hold trig's choice when make_chunk_fn is
    # called (program_cache.trace_settings), so a trace taken later, under another choice,
    # must still be of the functions chosen then: library sin/cos, no polynomial.
    from quadhybrid import trig
    from quadhybrid.sweep import make_chunk_fn

    cfg = parse_config(SMALL.format(chunk=4))
    with trig.library(True):  # made under the library functions, whatever the environment's
        prog, _ = make_chunk_fn(cfg, 1, given=True)
    args = _four_runs_inputs(cfg)
    with trig.library(False):
        names = primitives(prog.trace(*args).jaxpr)
    assert {"sin", "cos"} <= names


def test_a_chunk_program_made_after_another_choice_holds_only_its_own_trigonometry():
    # The engine's inner functions are jitted (integrate.py), and jax.jit's cache does not see
    # trig's choice: a program made under the polynomials after one made under the library
    # functions must not take the library's traces of those functions (trig.jit keeps one
    # per choice). Traced only, not compiled: no sin or cos primitive anywhere in its jaxpr
    # (the inner functions' jaxprs nested in it), and the other way round no polynomial. (The
    # primitives' names, not the jaxpr's text: a program grown by a few variables named one
    # of them `sin`.)
    from quadhybrid import trig
    from quadhybrid.sweep import make_chunk_fn

    cfg = parse_config(SMALL.format(chunk=4))
    args = _four_runs_inputs(cfg)
    names = {}
    for lib in (True, False, True):
        with trig.library(lib):
            prog, _ = make_chunk_fn(cfg, 1, given=True)
            names[lib] = primitives(prog.trace(*args).jaxpr)
    assert {"sin", "cos"} <= names[True] and not {"sin", "cos"} & names[False]
    assert "round" in names[False] and "round" not in names[True]  # the reduction by π/2


def test_same_results_and_replays_on_four_devices(reference_sweep, tmp_path, cache_env):
    # The reference's config (chunk 16) on four forced devices (4 runs each) against the
    # reference on one device: every column, bit for bit (the CLI compiles without FMA
    # contraction: quadhybrid.devices). Then a replay across device counts (cli._cmd_replay:
    # any count gives the same bits): this sweep's largest tube error in x re-simulated on
    # one device, through the reference's program (no compile of its own). Chunk sizes 16/48
    # with 1/4 devices, on the other maneuver: test_same_results_on_one_and_four_devices_...
    _, ref, _ = reference_sweep
    env = dict(cache_env, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, SMALL.format(chunk=16))), "--out", str(out), env=env)
    assert r.returncode == 0, r.stderr
    assert len(json.loads((out / "manifest.json").read_text())["versions"]["devices"]) == 4
    assert len(os.listdir(out / "parts")) == 3
    meta = pq.read_schema(out / "parts" / "part-000000.parquet").metadata
    assert meta[b"quadhybrid_devices"] == b"4"  # the part records the count that computed it
    d = dataset(out)
    assert_same(d, ref)
    k = int(np.nanargmax(np.asarray(d["err_x"], float)))
    r = cli("replay", str(out), "--run", str(k), env=cache_env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the stored ones" in r.stdout


def test_a_second_run_reads_the_compiled_program_from_the_cli_cache(reference_sweep, tmp_path,
                                                                    cache_env, cli_cache_dir):
    # The reference sweep compiled its programs into the CLI's cache (QUADHYBRID_CACHE_DIR)
    # and kept the traced programs in its programs/ (program_cache): the chunk's and its
    # worst run's (sweep.run_curves). The same config again must read both kinds back: the
    # traced programs, so that only the ms-long wrappers that call them are traced (JAX logs
    # each trace when it logs compiles: a run that traces the engine logs `local` twice, the
    # engine's then the wrapper's, and `curves` for the worst run's), and the compiled ones
    # (JAX logs the hits); it must write no new program entry (the small sampling program's
    # is written only when its compile took over the cache's 1 s threshold, which on a busy
    # machine one run may and another may not), and give the same bits.
    _, ref, _ = reference_sweep

    def sweep_entries():
        return {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")}

    before = sweep_entries()
    programs = set(os.listdir(cli_cache_dir / "programs"))
    assert len(before) >= 2, sorted(os.listdir(cli_cache_dir))  # the chunk's, the curves
    assert {name.split("-")[0] for name in programs} >= {"chunk1", "curves"}, sorted(programs)
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, REFERENCE)), "--out", str(out),
            env=dict(cache_env, JAX_LOG_COMPILES="1"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("Finished tracing local for jit") == 2, r.stderr
    assert "Finished tracing curves" not in r.stderr, r.stderr
    assert r.stderr.count("Persistent compilation cache hit for 'jit_local'") == 2, r.stderr
    assert "Error reading persistent compilation cache" not in r.stderr
    assert "not a stored program" not in r.stderr
    assert sweep_entries() == before
    assert set(os.listdir(cli_cache_dir / "programs")) == programs
    assert_same(dataset(out), ref)


def test_another_uncertainty_spec_reuses_the_compiled_program(reference_sweep, tmp_path,
                                                              cache_env, cli_cache_dir):
    # The uncertainty enters the simulation program as inputs (sweep.sweep_chunk_fn): a config
    # that differs only in its axes and run count reads the reference's program back from the
    # cache (no new sweep program is written) and simulates its own values, not the
    # reference's (lam_x in [2, 3] and noise 0.3 N occur nowhere in the reference).
    _, ref, _ = reference_sweep
    before = {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")}
    programs = set(os.listdir(cli_cache_dir / "programs"))
    text = (SMALL.format(chunk=16).replace("runs = 24", "runs = 8")
            .replace("low = 0.5, high = 1.5", "low = 2.0, high = 3.0")
            .replace("values = [0.0, 0.8]", "values = [0.0, 0.3]"))
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out),
            env=dict(cache_env, JAX_LOG_COMPILES="1"))
    assert r.returncode == 0, r.stderr
    assert "Persistent compilation cache hit for 'jit_local'" in r.stderr
    assert {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")} == before
    assert set(os.listdir(cli_cache_dir / "programs")) == programs
    assert r.stderr.count("Finished tracing local for jit") == 1, r.stderr  # nor traced it
    d = dataset(out)
    assert len(d["run"]) == 16
    assert all(2.0 <= v <= 3.0 for v in d["lam_x"]) and max(ref["lam_x"]) <= 1.5
    assert sorted(set(d["noise_uniform"])) == [0.0, pytest.approx(0.3)]
    # A different plant: runs 0-7 (cell 0, no noise in either sweep, the same λH, which has
    # the same spec and key) differ from the reference's runs of the same index in λx alone,
    # and every one of their tube errors in x differs.
    assert d["lam_h"][:8] == ref["lam_h"][:8] and d["noise_uniform"][:8] == [0.0] * 8
    assert all(a != b for a, b in zip(d["err_x"][:8], ref["err_x"][:8]))


def _sweep_reading_both_programs_back(text, tmp_path, cache_env, cli_cache_dir):
    """The dataset of a CLI sweep of `text` that must read the reference's chunk and worst-run
    programs back: only the two programs' wrappers traced (as in the reference's second run
    above), both compiled programs read from the cache, no new entry written in either store."""
    before = {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")}
    programs = set(os.listdir(cli_cache_dir / "programs"))
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out),
            env=dict(cache_env, JAX_LOG_COMPILES="1"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("Finished tracing local for jit") == 2, r.stderr
    assert "Finished tracing curves" not in r.stderr, r.stderr
    assert r.stderr.count("Persistent compilation cache hit for 'jit_local'") == 2, r.stderr
    assert {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")} == before
    assert set(os.listdir(cli_cache_dir / "programs")) == programs
    return dataset(out)


def test_another_seed_reuses_the_compiled_programs(reference_sweep, tmp_path, cache_env,
                                                   cli_cache_dir):
    # The seed enters the chunk's and the worst run's programs as an input (sweep.with_seed):
    # the reference under seed 4 reads both programs back (traces neither, writes no new one)
    # and simulates seed 4's runs. (That the programs of two seeds are one program, no
    # constant of the seed left in them: the test below.)
    _, ref, _ = reference_sweep
    d = _sweep_reading_both_programs_back(REFERENCE.replace("seed = 3", "seed = 4"), tmp_path,
                                          cache_env, cli_cache_dir)
    # seed 4's own draws: every sampled λx differs from seed 3's run of the same index
    assert all(a != b for a, b in zip(d["lam_x"], ref["lam_x"]))


def test_other_gains_reuse_the_compiled_programs(reference_sweep, tmp_path, cache_env,
                                                 cli_cache_dir):
    # The controller's gains enter the chunk's and the worst run's programs as inputs
    # (sweep.with_seed): the reference with weaker attitude gains (the TL θ law's K_P 40 ->
    # 30, eq. (17)'s K_P 70 -> 35) reads both programs back (traces neither, writes no new
    # one) and simulates the other controller: the same draws (the same seed), and in every
    # run another largest θ error (the θ law acts from every take-off's first step).
    _, ref, _ = reference_sweep
    d = _sweep_reading_both_programs_back(REFERENCE + "[gains]\nkp_theta = 30.0\nKP = 35.0\n",
                                          tmp_path, cache_env, cli_cache_dir)
    assert d["lam_x"] == ref["lam_x"] and d["lam_h"] == ref["lam_h"]  # drawn, not a grid
    assert all(a != b for a, b in zip(d["err_theta"], ref["err_theta"]))


def test_a_grid_over_sigma2_reuses_the_compiled_program_and_latches_in_order(
        reference_sweep, tmp_path, cache_env, cli_cache_dir):
    # The supervisor's threshold σ2 is an input of the program (config.DESIGN_AXES): SMALL's
    # static config with σ2 a grid of five values reads the reference's program back (traces
    # and compiles no simulation program, writes none). The plant is fixed at the defaults
    # and noise-free, so a cell's runs are one run, and the cells differ in σ2 alone.
    before = {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")}
    programs = set(os.listdir(cli_cache_dir / "programs"))
    values = [0.6, 1.0, 2.0, 4.0, 10.0]
    head = SMALL.format(chunk=16).split("[uncertainty]")[0].replace("runs = 24", "runs = 2")
    text = head.replace("sigma2 = 1.0", f"sigma2 = {{ values = {values} }}")
    assert (parse_config(text).static_key()
            == parse_config(SMALL.format(chunk=16)).static_key())
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out),
            env=dict(cache_env, JAX_LOG_COMPILES="1"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("Finished tracing local for jit") == 1, r.stderr
    assert "Persistent compilation cache hit for 'jit_local'" in r.stderr
    assert {n for n in os.listdir(cli_cache_dir) if n.startswith("jit_local")} == before
    assert set(os.listdir(cli_cache_dir / "programs")) == programs
    s = json.loads((out / "summary.json").read_text())
    assert [c["grid"] for c in s["cell_results"]] == [
        {"sigma2": pytest.approx(v)} for v in values]
    d = dataset(out)
    np.testing.assert_allclose(d["sigma2"], np.repeat(values, 2), rtol=6e-8)  # float32's
    # the two runs of a cell: one run (another index, so another key, but no noise)
    assert_same({k: v[0::2] for k, v in d.items() if k not in ("run", "sample")},
                {k: v[1::2] for k, v in d.items() if k not in ("run", "sample")})
    t_latch = np.asarray(d["t_latch"][0::2])
    # F_Z = (F1 + F2) cos θ − m g >= −m g = −9.81 N (F_min = 0, |θ| < π/2), so the Sec. VI
    # test F̂_Z >= −σ2 holds at once for σ2 = 10 N without noise: the latch at the first sample.
    assert t_latch[-1] == 0.0
    # The latch is the first sample at which F_Z >= −σ2, and the runs are the same run until
    # the earliest latch; F_Z >= −a implies F_Z >= −b for a < b, so a larger σ2 never
    # latches later. The tilt holds F1 + F2 = 5 N (F_Z ≈ −4.8 N) and the approach raises F_Z
    # to +2 N over t_ramp = 1.2 s, crossing −4, −2, −1 and −0.6 N at distinct samples.
    assert np.all(np.diff(t_latch) < 0) and t_latch[-2] > 0, t_latch
    # Until then the same run: the (α, θ) switch in the tilt, before every latch of σ2 <= 4.
    t_at = np.asarray(d["t_tl_law"][0::2])
    assert np.all(t_at[:4] == t_at[0]) and t_at[0] < t_latch[3], (t_at, t_latch)
    # σ2 = 10 N latches FF at t = 0, before the tilt could reach θ_on (θ(0) = 0): the
    # (α, θ) law was never on, and its time is "never" (NaN), not the latch's 0 s.
    assert d["mode_sequence"][-1] == "LL>FF" and np.isnan(t_at[-1]), (t_at, d["mode_sequence"])
    # and the errors under it are "never" too, where the others' were measured
    for c in ("x", "z", "theta"):
        e = np.asarray(d[f"err_tl_law_{c}"][0::2])
        assert np.isnan(e[-1]) and np.all(np.isfinite(e[:4])), (c, e)


def test_the_programs_of_two_seeds_are_one_program():
    # The chunk's program (given=True) and the worst run's (sweep._make_curves_fn), each
    # traced for seeds 3 and 4, and for seed 3 with other gains: the same jaxpr, so nothing
    # in them depends on the config's seed or gains but the inputs. The check sees a seed and
    # a gain: the chunk's program with the sampling inside (given=False), where the seed and
    # the gains are constants, differs between each two.
    from quadhybrid import sweep

    cfgs = [parse_config(SMALL.format(chunk=4).replace("seed = 3", f"seed = {k}") + extra)
            for k, extra in ((3, ""), (4, ""), (3, "[gains]\nKP = 35.0\nkd_theta = 3.0\n"))]
    assert len({c.static_key() for c in cfgs}) == 1 and cfgs[2].gains
    chunk = [str(sweep._make_chunk_fn(c, 1, True)[0].trace(*_four_runs_inputs(c)).jaxpr)
             for c in cfgs]
    assert chunk[0] == chunk[1] == chunk[2]
    one = [(jnp.int32(0), jax.tree_util.tree_map(lambda v: v[0], _four_runs_inputs(c)[1]))
           for c in cfgs]
    curves = [str(sweep._make_curves_fn(c).trace(*a).jaxpr) for c, a in zip(cfgs, one)]
    assert curves[0] == curves[1] == curves[2]
    placeholder = (jnp.arange(4, dtype=jnp.int32), jnp.zeros((4, 0), jnp.float32))
    inside = [str(sweep._make_chunk_fn(c, 1, False)[0].trace(*placeholder).jaxpr) for c in cfgs]
    assert inside[0] != inside[1] and inside[0] != inside[2]


def test_gains_as_inputs_are_the_controllers_gains_as_constants(dtype):
    # The program's gains (sweep.with_seed, under GAINS) build the controller that the
    # config's [gains] built as constants, leaf for leaf and in the sweep's precision: the
    # overridden ones (KP = 35, kd_theta = 3) and the others at Sec. VII's values (K_P = 40,
    # K_D = 2 in TL; eq. (17)'s K1 = 2 ... k2 = 10, control.FFGains). And the gains given are
    # the ones used: the default config's gains, given to this config, build the default
    # config's controller.
    from quadhybrid import sweep

    precision = "float64" if dtype == jnp.float64 else "float32"
    base = SMALL.format(chunk=4).replace('"float32"', f'"{precision}"')
    cfg = parse_config(base + "[gains]\nKP = 35.0\nkd_theta = 3.0\n")
    default = parse_config(base)
    inputs = {a: jnp.ones(4, dtype) for a in AXES}
    gains = sweep.with_seed(cfg, inputs)[sweep.GAINS]
    assert {k: float(v[0]) for k, v in gains.items()} == {
        "kp_alpha": 40.0, "kd_alpha": 2.0, "kp_theta": 40.0, "kd_theta": 3.0, "K1": 2.0,
        "K2": 1.0, "lam1": 0.2 if dtype == jnp.float64 else float(np.float32(0.2)),
        "lam2": 3.0, "KP": 35.0, "KD": 1.0, "k1": 10.0, "k2": 10.0}
    const = sweep.build_run_inputs(cfg, 0)[1]
    given = jax.jit(lambda g: sweep.build_run_inputs(cfg, 0, gains=g)[1])(
        {k: v[0] for k, v in gains.items()})
    for a, b in zip(jax.tree_util.tree_leaves(const), jax.tree_util.tree_leaves(given)):
        assert a.dtype == b.dtype == dtype
        np.testing.assert_array_equal(a, b)
    assert const.ff_gains.KP == 35.0 and const.tl_gains.kd_theta == 3.0
    others = jax.jit(lambda g: sweep.build_run_inputs(cfg, 0, gains=g)[1])(
        {k: v[0] for k, v in sweep.with_seed(default, inputs)[sweep.GAINS].items()})
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(
        lambda a, b: bool(jnp.all(a == b)), others, sweep.build_run_inputs(default, 0)[1]))
    assert others.ff_gains.KP == 70.0 and others.tl_gains.kd_theta == 2.0


def test_a_seed_as_an_input_gives_the_keys_of_the_seed_as_a_constant():
    # The programs take the seed as uint32 (sweep.with_seed); every seed the config allows,
    # [0, 2**32 - 1], must give the key the seed as a Python int gives (as sweeps made it
    # before the seed was an input, and as the sampling still does), under jit and vmap.
    from quadhybrid.config import SEED_MAX

    seeds = [0, 3, 2**31 - 1, 2**31 + 5, SEED_MAX]
    want = np.stack([jax.random.key_data(jax.random.key(s)) for s in seeds])
    as_input = jax.jit(jax.vmap(lambda s: jax.random.key_data(jax.random.key(s))))
    np.testing.assert_array_equal(as_input(jnp.asarray(seeds, jnp.uint32)), want)
    assert len({tuple(k) for k in want.tolist()}) == len(seeds)  # five different keys


LANDING_F64 = """
[sweep]
maneuver = "landing"
runs = 24
chunk = 16
seed = 5
precision = "float64"
t_final = 3.0
dt = 0.002
worst = 0

[initial]
height = 1.5

[uncertainty]
lam_x = { dist = "uniform", low = 0.5, high = 1.5 }
beta = { values = [0.9, 1.02] }
noise_gaussian = { dist = "uniform", low = 0.1, high = 0.6 }
noise_bias = 0.1
"""


def test_same_results_on_one_and_four_devices_landing_float64(tmp_path, cache_env):
    # The other maneuver (FF -> contact events), float64 and Gaussian noise (its own draws);
    # both invariances in these two compiles: chunk 16 (three chunks) on one device, chunk 48
    # (one chunk, 12 runs a device) on four forced devices.
    sets = []
    for name, chunk, extra in (
            ("one", 16, {}),
            ("four", 48, dict(XLA_FLAGS="--xla_force_host_platform_device_count=4"))):
        cfg = write(tmp_path, LANDING_F64.replace("chunk = 16", f"chunk = {chunk}"), f"{name}.toml")
        out = tmp_path / name
        r = cli("sweep", str(cfg), "--out", str(out), env=dict(cache_env, **extra))
        assert r.returncode == 0, r.stderr
        assert len(os.listdir(out / "parts")) == 48 // chunk
        sets.append(dataset(out))
    assert len(sets[0]["run"]) == 48 and set(sets[0]["mode_sequence"]) <= {"FF>LL", "FF>TL>LL"}
    assert_same(sets[0], sets[1])
    d = {k: np.asarray(v) for k, v in sets[0].items()}
    # Landed, the controller ramps the rotors to F_min = 0 by design: not saturation. So only
    # the steps before the landing can count. The reference's F1 + F2 is 0 from the touchdown
    # latch plus t_unload on (Landing._touchdown_refs); in some run those steps outnumber all
    # the steps before its landing, so counting them would break the bound.
    from quadhybrid.control import LandingDesign

    n_steps = 3.0 / 0.002
    after_ramp = 3.0 - (d["t_latch"] + LandingDesign().t_unload)
    assert np.any(after_ramp > d["t_landed"] + 0.002), (after_ramp, d["t_landed"])
    assert np.all(d["saturation_fraction"] * n_steps <= d["t_landed"] / 0.002 + 1), (
        d["saturation_fraction"], d["t_landed"])
    # A landing has no (α, θ) law: its time and its errors are "never" (NaN), not 0.
    assert np.all(np.isnan(d["t_tl_law"]))
    assert all(np.all(np.isnan(d[f"err_tl_law_{c}"])) for c in ("x", "z", "theta"))


@pytest.mark.slow
def test_same_results_for_chunks_1000_and_4096(tmp_path, cache_env):
    # The issue's sizes: 5000 runs (t_final shortened: the claim is about chunking, and the
    # first 0.3 s hold the LL -> TL event and the supervisor's first switches).
    text = SMALL.replace("runs = 24", "runs = 2500").replace("t_final = 2.0", "t_final = 0.3")
    outs = []
    for chunk in (1000, 4096):
        out = tmp_path / f"out{chunk}"
        r = cli("sweep", str(write(tmp_path, text.format(chunk=chunk), f"c{chunk}.toml")),
                "--out", str(out), env=cache_env)
        assert r.returncode == 0, r.stderr
        outs.append(dataset(out))
    assert len(outs[0]["run"]) == 5000
    assert_same(outs[0], outs[1])


def test_kill_and_resume_equals_uninterrupted(reference_sweep, tmp_path, cache_env):
    _, ref, _ = reference_sweep
    cfg = write(tmp_path, SMALL.format(chunk=16))
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "quadhybrid.cli", "sweep", str(cfg), "--out",
                          str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env=cache_env)
    parts = out / "parts"
    deadline = time.time() + 300
    while time.time() < deadline:
        if parts.exists() and any(f.endswith(".parquet") for f in os.listdir(parts)):
            break
        time.sleep(0.002)
    p.send_signal(signal.SIGKILL)
    p.wait()
    n_done = len([f for f in os.listdir(parts) if f.endswith(".parquet")])
    # Killed within a few ms of its first part, the sweep cannot have run its other two
    # chunks (each 1000 steps of 16 runs, some 0.1-1 s): the resume has one or two to run.
    assert 1 <= n_done < 3
    r = cli("sweep", str(cfg), "--out", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    assert f"{3 - n_done} chunk(s) run" in r.stdout
    assert_same(dataset(out), ref)
    # Nothing half-written is left behind.
    assert not [f for f in os.listdir(parts) if f.startswith(".tmp")]


def test_a_resume_under_another_build_is_refused_and_force_sweeps_afresh(reference_sweep,
                                                                       tmp_path, monkeypatch):
    # The same config gives the same bits under one build only (sources, JAX, flags, ...):
    # a resume must not add chunks of another build to a dataset, whether the directory
    # holds parts of it or only its manifest. The reference was swept by the CLI; here the
    # build is that of the CLI with another JAX version. (test_kill_and_resume_equals_
    # uninterrupted resumes a CLI sweep with the CLI: the real build, the same both times.)
    import shutil

    from quadhybrid import runner, sweep

    src, _, _ = reference_sweep
    out = tmp_path / "out"
    shutil.copytree(src, out)
    cfg = runner.load_output_config(str(out))
    stamped = json.loads((out / "manifest.json").read_text())
    assert stamped["build_digest"] == runner.build_digest(stamped["build"])
    other = {**stamped["build"], "jax": "0.0.1"}
    monkeypatch.setattr(runner, "build", lambda n: other)
    assert runner.run_sweep(cfg, str(out), quiet=True) == (0, 3)  # whole: nothing to add
    # A sequential sweep whose rule decides on the chunks written needs none of this build,
    # as a whole one: rerun, it reads chunk 0, decides and runs nothing; a rule that does not
    # decide there needs chunk 2, and the resume is refused.
    part2, kept2 = out / "parts" / "part-000002.parquet", tmp_path / "part-000002.parquet"
    shutil.move(part2, kept2)
    seen = []

    def decides(rows):
        seen.append(rows["run"].tolist())
        return True
    assert runner.run_sweep(cfg, str(out), quiet=True, stop=decides) == (0, 3)
    assert seen == [list(range(16))] and not part2.exists()
    with pytest.raises(ConfigError, match="manifest.json: begun under another build"):
        runner.run_sweep(cfg, str(out), quiet=True, stop=lambda rows: False)
    assert not part2.exists()
    shutil.move(kept2, part2)
    part1 = out / "parts" / "part-000001.parquet"
    kept = tmp_path / "part-000001.parquet"
    shutil.move(part1, kept)
    differs = r"; it differs in jax \(" + re.escape(stamped["build"]["jax"]) + r" -> 0\.0\.1\)\)"
    with pytest.raises(ConfigError, match=re.escape(str(out / "manifest.json"))
                       + r": begun under another build .*" + differs
                       + ".*pass --force to discard its parts"):
        runner.run_sweep(cfg, str(out), quiet=True)
    assert sorted(os.listdir(out / "parts")) == ["part-000000.parquet", "part-000002.parquet"]
    for f in os.listdir(out / "parts"):  # no part left: the manifest alone still refuses
        os.remove(out / "parts" / f)
    with pytest.raises(ConfigError, match="manifest.json: begun under another build"):
        runner.run_sweep(cfg, str(out), quiet=True)

    class Ran(Exception):
        pass

    def first_chunk(*args, **kw):  # --force: no part of the other build left when it runs
        assert not [f for f in os.listdir(out / "parts") if f.endswith(".parquet")]
        raise Ran
    monkeypatch.setattr(sweep, "sweep_chunk_fn", first_chunk)
    shutil.copy(kept, part1)
    with pytest.raises(Ran):
        runner.run_sweep(cfg, str(out), force=True, quiet=True)
    assert json.loads((out / "manifest.json").read_text())["build"] == other
    # the manifest this build's, a part of the CLI's build: refused by the part
    shutil.copy(kept, part1)
    with pytest.raises(ConfigError, match=re.escape(str(part1))
                       + ": computed under another build .*pass --force"):
        runner.run_sweep(cfg, str(out), quiet=True)


def test_different_config_refused_without_force(reference_sweep, tmp_path, cache_env):
    out, _, _ = reference_sweep
    other = write(tmp_path, SMALL.format(chunk=16).replace("seed = 3", "seed = 4"))
    before = sorted(os.listdir(out / "parts"))
    r = cli("sweep", str(other), "--out", str(out), env=cache_env)
    assert r.returncode == 2 and "different config" in r.stderr and "--force" in r.stderr
    assert sorted(os.listdir(out / "parts")) == before


def _open_together(out, cfgs):
    """runner.prepare_output(out, cfg) for every cfg of cfgs at once (threads released
    together by a barrier: the race as tight as it gets); the exceptions, None where none."""
    import threading

    from quadhybrid import runner

    gate, errors = threading.Barrier(len(cfgs)), [None] * len(cfgs)

    def open_it(i):
        gate.wait()
        try:
            runner.prepare_output(out, cfgs[i])
        except Exception as e:  # noqa: BLE001 - any failure is the test's finding
            errors[i] = e

    threads = [threading.Thread(target=open_it, args=(i,)) for i in range(len(cfgs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return errors


def _manifest_digest(out):
    return json.loads(open(os.path.join(out, "manifest.json")).read())["digest"]


def test_processes_starting_together_all_join_the_new_directory(tmp_path):
    # Several processes of one sweep may open the same new --out at the same instant
    # (a CI run once failed here: one saw the other's half-made directory). Every one must
    # join, and the directory must end up holding one whole manifest.
    cfg = parse_config(SMALL.format(chunk=16))
    for trial in range(20):
        out = str(tmp_path / f"out{trial}")
        errors = _open_together(out, [cfg] * 8)
        assert errors == [None] * 8, [e for e in errors if e]
        assert _manifest_digest(out) == cfg.digest()
        assert sorted(os.listdir(out)) == ["config.toml", "manifest.json", "parts"]


@pytest.mark.parametrize("links", ["hard links", "no hard links"])
def test_two_configs_starting_together_one_wins(tmp_path, monkeypatch, links):
    # Two different sweeps started at once on one new directory: exactly one creates it, and
    # every process of the other is refused as "a different config", also on a file system
    # without hard links (os.link failing with EPERM, as on vfat or some network mounts).
    import errno

    if links == "no hard links":
        def no_link(src, dst):
            raise OSError(errno.EPERM, "Operation not permitted", dst)

        monkeypatch.setattr(os, "link", no_link)
    a = parse_config(SMALL.format(chunk=16))
    b = parse_config(SMALL.format(chunk=16).replace("seed = 3", "seed = 4"))
    for trial in range(10):
        out = str(tmp_path / f"out{trial}")
        errors = _open_together(out, [a, b] * 4)
        digest = _manifest_digest(out)
        assert digest in (a.digest(), b.digest())  # one whole manifest, of one of them
        winner = a if digest == a.digest() else b
        for cfg, e in zip([a, b] * 4, errors):
            if cfg is winner:
                assert e is None
            else:
                assert isinstance(e, ConfigError) and "different config" in str(e)
        assert not [f for f in os.listdir(out) if f.startswith(".tmp-")]


def test_force_on_a_directory_without_manifest_drops_old_results(tmp_path):
    # A directory with parts but no manifest (a sweep killed while --force discarded it, or
    # someone's copy): --force must not let the new sweep take those parts as its own done
    # chunks, and must leave the files that are not a sweep's where they are.
    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    (out / "parts").mkdir(parents=True)
    (out / "parts" / "part-000000.parquet").write_bytes(b"old")
    (out / "report.md").write_text("old")
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="holds no sweep"):
        runner.prepare_output(str(out), cfg)
    runner.prepare_output(str(out), cfg, force=True)
    assert os.listdir(out / "parts") == []
    assert sorted(os.listdir(out)) == ["config.toml", "manifest.json", "notes.txt", "parts"]
    assert _manifest_digest(out) == cfg.digest()


def test_a_directory_without_its_manifest_is_not_read_as_a_sweep(tmp_path):
    # The manifest names the config its parts belong to; without it (a copy, an interrupted
    # --force) report and replay would pool whatever parts lie there: refused, as
    # prepare_output refuses to resume it.
    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    runner.prepare_output(str(out), cfg)
    assert runner.load_output_config(str(out)).digest() == cfg.digest()
    os.remove(out / "manifest.json")
    with pytest.raises(ConfigError, match="not a sweep output directory \\(no manifest.json"):
        runner.load_output_config(str(out))


def test_an_out_under_a_file_and_a_config_with_a_byte_order_mark(tmp_path):
    from quadhybrid import runner
    from quadhybrid.config import load_config

    cfg = parse_config(SMALL.format(chunk=16))
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="is not a directory, so it cannot be made"):
        runner.prepare_output(str(tmp_path / "file" / "sub"), cfg)
    assert sorted(os.listdir(tmp_path)) == ["file"]
    # a UTF-8 file that starts with a byte-order mark (as some editors write) is the same config
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + SMALL.format(chunk=16).encode())
    assert load_config(str(bom)).digest() == cfg.digest()


def test_force_discards_another_configs_sweep_and_nothing_else(tmp_path, monkeypatch):
    # --force on another config's sweep: its manifest, parts, report and config go (the
    # manifest first, so a kill midway leaves a directory that holds no sweep, which a later
    # sweep refuses without --force), and the new sweep starts empty; the user's own files in
    # the directory stay, a symlinked directory stays a symlink, and a working directory
    # inside the parts is refused instead of deleted.
    from quadhybrid import runner

    a = parse_config(SMALL.format(chunk=16))
    b = parse_config(SMALL.format(chunk=16).replace("seed = 3", "seed = 4"))
    real, out = tmp_path / "real", tmp_path / "out"
    real.mkdir()
    out.symlink_to(real)
    runner.prepare_output(str(out), a)
    (out / "parts" / "part-000000.parquet").write_bytes(b"a's")
    (out / "report.md").write_text("a's")
    (out / "notes.txt").write_text("mine")
    monkeypatch.chdir(out / "parts")
    with pytest.raises(ConfigError, match="would delete the current directory"):
        runner.prepare_output(str(out), b, force=True)
    assert _manifest_digest(out) == a.digest()
    monkeypatch.chdir(out)  # the sweep's directory itself is not deleted: allowed
    runner.prepare_output(str(out), b, force=True)
    assert _manifest_digest(out) == b.digest() and os.listdir(out / "parts") == []
    assert sorted(os.listdir(out)) == ["config.toml", "manifest.json", "notes.txt", "parts"]
    assert (out / "notes.txt").read_text() == "mine" and out.is_symlink()
    assert (out / "config.toml").read_text() == b.source
    assert sorted(os.listdir(tmp_path)) == ["out", "real"]


def test_force_killed_midway_leaves_no_sweep_to_resume_or_read(tmp_path, monkeypatch):
    # A --force that dies after removing the manifest and config but before the parts: the
    # old parts are then never taken as the new sweep's (refused without --force, and by
    # report/replay, which find no sweep), and a second --force clears them. A parts/ that
    # links to another disk loses its parts (no other file there), the link kept.
    from quadhybrid import runner

    a = parse_config(SMALL.format(chunk=16))
    b = parse_config(SMALL.format(chunk=16).replace("seed = 3", "seed = 4"))
    out, disk = tmp_path / "out", tmp_path / "disk"
    runner.prepare_output(str(out), a)
    (out / "parts").rmdir()
    disk.mkdir()
    (out / "parts").symlink_to(disk)
    (disk / "part-000000.parquet").write_bytes(b"a's")
    (disk / "other.txt").write_text("not a sweep's")

    def killed(d):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "_discard_results", killed)
    with pytest.raises(KeyboardInterrupt):
        runner.prepare_output(str(out), b, force=True)
    assert sorted(os.listdir(out)) == ["parts"]
    assert sorted(os.listdir(disk)) == ["other.txt", "part-000000.parquet"]
    with pytest.raises(ConfigError, match="holds no sweep"):
        runner.prepare_output(str(out), b)
    with pytest.raises(ConfigError, match="not a sweep output directory"):
        runner.load_output_config(str(out))
    monkeypatch.undo()
    runner.prepare_output(str(out), b, force=True)
    assert (out / "parts").is_symlink() and os.listdir(disk) == ["other.txt"]
    assert _manifest_digest(out) == b.digest()


def test_a_part_of_another_config_is_never_read_as_this_ones(tmp_path):
    # A part file carries the digest of the config that wrote it: one copied in from another
    # sweep is refused on resume and on reading, not taken as a done chunk; an unstamped
    # part (written before the stamp) is read; metadata differences do not stop the concat.
    import pyarrow.parquet as pq

    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    runner.prepare_output(str(out), cfg)
    rows = {"run": np.arange(16, dtype=np.int64)}
    runner._write_part(runner.part_path(str(out), 0), rows, cfg.digest())
    import pyarrow as pa

    pq.write_table(pa.table({"run": np.arange(16, 24, dtype=np.int64)}),
                   runner.part_path(str(out), 1))  # unstamped
    assert runner.read_dataset(str(out)).column("run").to_pylist() == list(range(24))
    runner._write_part(runner.part_path(str(out), 1), {"run": np.arange(16, 24)}, "f" * 64)
    with pytest.raises(ConfigError, match="part-000001.parquet: a part of another config"):
        runner.read_dataset(str(out))
    with pytest.raises(ConfigError, match="a part of another config"):
        runner.run_sweep(cfg, str(out), quiet=True)


def test_a_stray_part_file_or_a_broken_one_is_refused_by_name(tmp_path):
    # parts/ holds exactly part-NNNNNN.parquet for the sweep's chunks: a copy beside a part,
    # a part numbered past the last chunk, a run in two parts or an unreadable file would be
    # counted into the report (or crash it): each is refused, naming the file.
    import shutil

    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))  # 2 cells of 24 runs: chunks 0, 1 and 2
    out = tmp_path / "out"
    runner.prepare_output(str(out), cfg)
    for c in range(3):
        runner._write_part(runner.part_path(str(out), c),
                           {"run": np.arange(16 * c, 16 * c + 16, dtype=np.int64)}, cfg.digest())
    assert runner.read_dataset(str(out), cfg=cfg).column("run").to_pylist() == list(range(48))
    parts = out / "parts"
    for stray in ("part-000000 (copy).parquet", "part-000003.parquet", "extra.parquet"):
        shutil.copy(parts / "part-000000.parquet", parts / stray)
        with pytest.raises(ConfigError, match=re.escape(f"{stray}: not a part of this sweep")):
            runner.read_dataset(str(out), cfg=cfg)
        os.remove(parts / stray)
    runner._write_part(runner.part_path(str(out), 1), {"run": np.arange(8, 24)}, cfg.digest())
    # (runs 8..15 now in chunks 0 and 1)
    with pytest.raises(ConfigError, match="run 8 is in more than one part file"):
        runner.read_dataset(str(out), cfg=cfg)
    (parts / "part-000001.parquet").write_bytes(b"not parquet")
    with pytest.raises(ConfigError, match="part-000001.parquet: not a readable part file"):
        runner.read_dataset(str(out), cfg=cfg)
    # and a manifest that is not one names itself
    (out / "manifest.json").write_text("[1]")
    with pytest.raises(ConfigError, match="manifest.json: not a sweep manifest"):
        runner.load_output_config(str(out))
    (out / "manifest.json").write_text("{oops")
    with pytest.raises(ConfigError, match="manifest.json: not a sweep manifest"):
        runner.load_output_config(str(out))


def test_the_dataset_is_read_in_run_order_whole_or_by_column(tmp_path):
    # Parts out of run order are sorted; a column list reads those columns (and "run") only.
    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    runner.prepare_output(str(out), cfg)
    runs = [np.arange(16, 24), np.arange(0, 16)]  # chunk 0's file holds the later runs
    for c, r in enumerate(runs):
        runner._write_part(runner.part_path(str(out), c),
                           {"run": r.astype(np.int64), "x": r * 2.0, "y": -r}, cfg.digest())
    t = runner.read_dataset(str(out))
    assert t.column("run").to_pylist() == list(range(24))
    assert t.column("x").to_pylist() == [2.0 * i for i in range(24)]
    t = runner.read_dataset(str(out), columns=["y"])
    assert t.column_names == ["run", "y"] and t.column("y").to_pylist() == [-i for i in range(24)]


def test_the_report_counts_strings_as_a_counter_over_the_runs_does():
    # `_counts` (Arrow, no Python object per run) and the summary's mode sequences and
    # spurious kinds against collections.Counter over the rows, as the report counted them
    # before: the same counts, ties in the order of the first run, across chunks, a null
    # counted as itself.
    import collections

    import pyarrow as pa

    from quadhybrid.report import _counts, build_summary

    rows = ["b", "a", "", "a;c", "b", None, "c", "a", "b;a", "c", "", "a;c"]
    col = pa.chunked_array([rows[:5], rows[5:9], rows[9:]], pa.string())
    want = collections.Counter(rows)
    got = _counts(col)
    # By hand: b at rows 0 and 4, a at 1 and 7, "" at 2 and 10, a;c at 3 and 11, ...
    assert got == list(want.items()) == [("b", 2), ("a", 2), ("", 2), ("a;c", 2), (None, 1),
                                         ("c", 2), ("b;a", 1)]
    assert collections.Counter(dict(got)).most_common(3) == [("b", 2), ("a", 2), ("", 2)]
    assert _counts(pa.chunked_array([], pa.string())) == []

    cfg = parse_config(SMALL.format(chunk=16))
    n = len(rows)
    seqs = ["LL>TL>FF", "LL>TL>FF>TL>FF", "LL", "LL>TL>FF>TL>FF", "LL"] * 3
    cols = {"run": np.arange(n), "cell": np.arange(n) % 2, "status": np.zeros(n, np.int32),
            "violation": np.zeros(n, bool), "spurious": np.ones(n, np.int32),
            "err_x": np.linspace(0, 0.1, n), "err_z": np.zeros(n), "err_theta": np.zeros(n),
            "tl_law_in_ff_steps": np.zeros(n, np.int32),
            "lam_x": np.ones(n), "lam_h": np.ones(n), "noise_uniform": np.arange(n) % 2 * 0.8}
    table = pa.table({**cols, "mode_sequence": pa.array(seqs[:n], pa.string()),
                      "spurious_kinds": pa.array(rows, pa.string())})
    table = pa.concat_tables([table.slice(0, 5), table.slice(5)])  # two chunks
    summary = build_summary(cfg, table)
    kinds = collections.Counter()  # the report's previous per-row loop
    for v in rows:
        for k in (v.split(";") if v else []):
            kinds[k] += 1
    # By hand: a in rows 1, 3, 7, 8, 11; c in 3, 6, 9, 11; b in 0, 4, 8.
    assert list(summary["spurious_kinds"].items()) == kinds.most_common() == [
        ("a", 5), ("c", 4), ("b", 3)]
    assert list(summary["mode_sequences"].items()) == collections.Counter(
        seqs[:n]).most_common(10) == [(seqs[1], 5), ("LL", 4), (seqs[0], 3)]


def test_the_worst_runs_are_the_finished_runs_of_largest_error_whatever_stopped():
    # Abnormal runs (NaN errors) are listed apart; they must not take the worst runs' places
    # (they once did: sorted first as −inf, then dropped, leaving the list empty). By hand,
    # with z, θ errors 0: normalized errors 0.2, 1.0, 2.0, 0.6 at runs 0, 2, 5, 7 (x errors
    # in units of the x tube); runs 1, 3, 4, 6 stopped abnormally.
    import pyarrow as pa

    from quadhybrid.report import build_summary

    cfg = parse_config(SMALL.format(chunk=16).replace("worst = 0", "worst = 3"))
    assert cfg.worst == 3
    n = 8
    status = np.array([0, 1, 0, 5, 3, 0, 2, 0], np.int32)
    err = np.where(status == 0, [0.2, 0, 1.0, 0, 0, 2.0, 0, 0.6], np.nan) * cfg.tube[0]
    zero = np.where(status == 0, 0.0, np.nan)
    table = pa.table({
        "run": np.arange(n), "cell": np.arange(n) % 2, "status": status,
        "violation": (status != 0) | (err > cfg.tube[0]), "spurious": np.zeros(n, np.int32),
        "err_x": err, "err_z": zero, "err_theta": zero,
        "tl_law_in_ff_steps": np.zeros(n, np.int32), "lam_x": np.ones(n),
        "lam_h": np.ones(n), "noise_uniform": np.arange(n) % 2 * 0.8,
        "mode_sequence": pa.array(["LL>TL>FF"] * n, pa.string()),
        "spurious_kinds": pa.array([""] * n, pa.string())})
    summary = build_summary(cfg, table)
    assert summary["worst_runs_by_tube_error"] == [5, 2, 7]
    assert summary["abnormal_runs"] == [1, 3, 4]
    assert summary["overall"]["abnormal"]["k"] == 4


def test_the_report_says_how_the_runs_were_drawn():
    # Clopper–Pearson assumes independent runs: the report says when they are not (Sobol',
    # LHS: the same points in every cell) and when a Sobol' set is cut short of a power of
    # two (scipy's balance needs 2^m points: 2000 of 2048).
    from quadhybrid.report import _sampling_text

    base = SMALL.format(chunk=16)
    assert "independent random draws" in _sampling_text(parse_config(base))
    for sampling, runs, cut in (("sobol", 2000, "the first 2000 of 2048"), ("sobol", 1024, None),
                                ("lhs", 24, None)):
        text = _sampling_text(parse_config(base.replace("runs = 24", f"runs = {runs}").replace(
            "worst = 0", f'worst = 0\nsampling = "{sampling}"')))
        assert "not independent" in text and "lam_x, lam_h" in text, text
        assert (cut in text) if cut else ("power of two" not in text), text


def test_the_heatmap_reads_each_cell_by_its_index_and_pools_the_other_axes():
    # Cells are row-major over the grid axes (sweep.sample_parameters); with three axes of
    # sizes 2, 3, 2 a run's cell c sits at (c // 6, (c // 2) % 3) of the first two. One run
    # per cell, its value the cell's index: each entry is the mean of its two cells, c and
    # c + 1 with c = 6 i + 2 j, so 6 i + 2 j + 0.5, by hand. A cell without runs is NaN.
    from quadhybrid.report import grid_rates

    cell = np.arange(12)
    M = grid_rates(cell, cell.astype(float), (2, 3, 2))
    np.testing.assert_array_equal(M, [[0.5, 2.5, 4.5], [6.5, 8.5, 10.5]])
    # two axes, runs out of order and repeated; cell 5 = (1, 2) has none
    cell = np.array([4, 0, 0, 3, 1, 2, 4])
    val = np.array([1, 1, 0, 0, 1, 1, 0])
    M = grid_rates(cell, val, (2, 3))
    np.testing.assert_array_equal(M, [[0.5, 1.0, 1.0], [0.0, 0.5, np.nan]])
    with pytest.raises(ValueError, match="two grid axes"):
        grid_rates(cell, val, (6,))


def test_the_rates_by_sampled_parameter_count_the_runs_of_equal_count_bins():
    # By hand: 100 distinct λx, (r + 0.5)/100 for ranks r = 0..99 in a shuffled run order,
    # make five bins of 20 runs by rank (the quantile j/5 falls between ranks 20j − 1 and
    # 20j). A run violates where λx > 0.5 (ranks 50..99): 0, 0, 10, 20, 20 per bin; spurious
    # where its rank is a multiple of 4: 5 a bin. λH takes 3 values (30 runs at 6, 30 at 7,
    # 40 at 8): three bins, 30, 30, 40. The grid axis (the noise) has no bins.
    import pyarrow as pa

    from quadhybrid.report import _markdown, build_summary, sampled_bins
    from quadhybrid.stats import rate

    cfg = parse_config(SMALL.format(chunk=16))
    n = 100
    rank = np.random.default_rng(0).permutation(n)
    lam_x = (rank + 0.5) / n
    lam_h = np.repeat([6.0, 7.0, 8.0], [30, 30, 40])[np.random.default_rng(1).permutation(n)]
    table = pa.table({
        "run": np.arange(n), "cell": np.arange(n) % 2, "status": np.zeros(n, np.int32),
        "violation": lam_x > 0.5, "spurious": (rank % 4 == 0).astype(np.int32),
        "err_x": np.zeros(n), "err_z": np.zeros(n), "err_theta": np.zeros(n),
        "tl_law_in_ff_steps": np.zeros(n, np.int32), "lam_x": lam_x, "lam_h": lam_h,
        "noise_uniform": np.arange(n) % 2 * 0.8,
        "mode_sequence": pa.array(["LL>TL>FF"] * n, pa.string()),
        "spurious_kinds": pa.array([""] * n, pa.string())})
    summary = build_summary(cfg, table)
    by = summary["by_sampled_parameter"]
    assert list(by) == ["lam_x", "lam_h"]  # the distributions' axes, in AXES's order
    rows = by["lam_x"]
    assert [r["runs"] for r in rows] == [20] * 5
    assert [r["violation"]["k"] for r in rows] == [0, 0, 10, 20, 20]
    assert [r["spurious"]["k"] for r in rows] == [5] * 5
    assert all(r["violation"] == rate(r["violation"]["k"], 20) for r in rows)
    for j, r in enumerate(rows):  # each bin spans its ranks' values (the edges between them)
        assert r["low"] <= (20 * j + 0.5) / n and (20 * j + 19.5) / n <= r["high"]
        assert j == 0 or r["low"] == rows[j - 1]["high"]
    assert rows[0]["low"] == lam_x.min() and rows[-1]["high"] == lam_x.max()
    assert [(r["low"], r["high"], r["runs"]) for r in by["lam_h"]] == [
        (6.0, 7.0, 30), (7.0, 8.0, 30), (8.0, 8.0, 40)]
    text = _markdown(cfg, summary, [])
    assert "| lam_x | [0.005, 0.2" in text and "| lam_h | [8, 8] | 40 |" in text, text
    assert "| lam_h | [6, 7) | 30 |" in text and "| lam_h | [7, 8) | 30 |" in text, text
    edges, idx = sampled_bins(np.full(7, 2.5))  # a constant: one bin of every run
    assert list(edges) == [2.5, 2.5] and list(idx) == [0] * 7
    with pytest.raises(ValueError, match="1 not finite"):
        sampled_bins([1.0, np.nan, 2.0])


def test_the_report_of_its_columns_is_the_report_of_the_whole_dataset(reference_sweep):
    # The CLI reads only `report.columns(cfg)` for the report (a large sweep's memory): the
    # summary must be the one built from every column.
    from quadhybrid import report, runner

    out, data, _ = reference_sweep
    cfg = runner.load_output_config(str(out))
    whole = report.build_summary(cfg, runner.read_dataset(str(out)))
    part = runner.read_dataset(str(out), columns=report.columns(cfg))
    assert len(part.column_names) < len(data)
    assert report.strict_json(report.build_summary(cfg, part)) == report.strict_json(whole)
    assert report.strict_json(whole) == (out / "summary.json").read_bytes()


def test_a_stored_run_is_read_from_its_chunk_alone(reference_sweep, tmp_path):
    # `read_run` (replay) reads one part file: the run's row of the dataset, or None when its
    # chunk is missing (process 0 of 2 wrote chunks 0 and 2 of 3).
    import shutil

    from quadhybrid import runner

    out, data, _ = reference_sweep
    cfg = runner.load_output_config(str(out))
    k = 21  # chunk 1 of 16-run chunks
    row, i = runner.read_run(str(out), cfg, k), data["run"].index(k)
    assert set(row) == set(data)
    for c, v in data.items():
        assert type(row[c]) is type(v[i]), c
        assert row[c] == v[i] or (row[c] != row[c] and v[i] != v[i]), c  # NaN == NaN here
    half = tmp_path / "half"
    shutil.copytree(out, half)
    os.remove(runner.part_path(str(half), 1))
    assert runner.read_run(str(half), cfg, k) is None
    assert runner.read_run(str(half), cfg, 40)["run"] == 40


def test_force_is_refused_with_several_processes(tmp_path, cache_env):
    cfg = write(tmp_path, SMALL.format(chunk=16))
    r = cli("sweep", str(cfg), "--out", str(tmp_path / "out"), "--force", "--num-processes",
            "2", "--process-id", "0", env=cache_env)
    assert r.returncode == 2 and "--force with --num-processes 2" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_coordinator_starts_jax_distributed_before_the_config_is_read(reference_sweep,
                                                                        tmp_path, cache_env):
    # jax.distributed must start before JAX's backend, which reading a config starts: one
    # process as its own coordinator sweeps the reference's dataset; a string that can
    # not be one gives exit 2 naming --coordinator, and nothing written.
    import socket

    _, ref, _ = reference_sweep
    cfg = write(tmp_path, SMALL.format(chunk=16))
    with socket.socket() as sk:
        sk.bind(("localhost", 0))
        port = sk.getsockname()[1]
    out = tmp_path / "out"
    r = cli("sweep", str(cfg), "--out", str(out), "--coordinator", f"localhost:{port}",
            "--num-processes", "1", "--process-id", "0", env=cache_env)
    assert r.returncode == 0, r.stderr
    assert_same(dataset(out), ref)
    r = cli("sweep", str(cfg), "--out", str(tmp_path / "bad"), "--coordinator", "nonsense",
            env=cache_env)
    assert r.returncode == 2 and "error: --coordinator 'nonsense': must be host:port" in r.stderr
    assert not (tmp_path / "bad").exists()


def test_a_joining_process_without_its_coordinator_stops_naming_the_option(tmp_path, cache_env):
    # JAX aborts a process whose coordinator never answers, after its wait (a fatal error of
    # its own, no exception): a joining process checks first, within --coordinator-timeout,
    # that something listens there, and exits 2 naming the option; nothing is written. The
    # port is one just closed, so nothing listens on it.
    import socket

    with socket.socket() as sk:
        sk.bind(("localhost", 0))
        port = sk.getsockname()[1]
    cfg = write(tmp_path, SMALL.format(chunk=16))
    t0 = time.monotonic()
    r = cli("sweep", str(cfg), "--out", str(tmp_path / "out"), "--coordinator",
            f"localhost:{port}", "--num-processes", "2", "--process-id", "1",
            "--coordinator-timeout", "1", env=cache_env)
    assert r.returncode == 2, r.stderr
    assert (f"error: --coordinator 'localhost:{port}': nothing accepted a connection there "
            "in 1 s") in r.stderr
    assert time.monotonic() - t0 < 120  # not JAX's 300 s (the CLI's start-up included)
    assert not (tmp_path / "out").exists()
    r = cli("sweep", str(cfg), "--out", str(tmp_path / "out"), "--coordinator-timeout", "5",
            env=cache_env)
    assert r.returncode == 2 and "--coordinator-timeout 5: only with --coordinator" in r.stderr


def test_force_never_replaces_the_config_being_swept(reference_sweep, tmp_path, cache_env):
    # A config kept in the --out directory it sweeps into, as its config.toml: --force there
    # on another config's sweep would discard that very file, and command-line overrides would
    # be written into it; both refused, nothing moved. Without either, the sweep writes the
    # file's own text back: allowed, the file unchanged.
    import shutil

    exp = tmp_path / "exp"
    exp.mkdir()
    text = textwrap.dedent(SMALL.format(chunk=16))
    cfg = write(exp, text, "config.toml")
    (exp / "notes.md").write_text("mine")
    r = cli("sweep", str(cfg), "--out", str(exp), "--force", "--seed", "4", env=cache_env)
    assert r.returncode == 2 and "--force would replace" in r.stderr
    assert "--seed would be written into it" in r.stderr
    assert sorted(os.listdir(exp)) == ["config.toml", "notes.md"] and cfg.read_text() == text
    shutil.copy(reference_sweep[0] / "manifest.json", exp / "manifest.json")
    (exp / "manifest.json").write_text(
        (exp / "manifest.json").read_text().replace('"digest": "', '"digest": "0'))
    r = cli("sweep", str(cfg), "--out", str(exp), "--force", env=cache_env)
    assert r.returncode == 2 and "holds another sweep, whose config.toml --force" in r.stderr
    assert cfg.read_text() == text
    os.remove(exp / "manifest.json")
    r = cli("sweep", str(cfg), "--out", str(exp), "--force", env=cache_env)
    assert r.returncode == 0, r.stderr
    assert cfg.read_text() == text and (exp / "notes.md").read_text() == "mine"
    assert_same(dataset(exp), reference_sweep[1])


def test_force_discards_a_broken_manifest(tmp_path):
    # A manifest that is not one (truncated, edited) is refused by name without --force, and
    # --force discards it as it discards another config's sweep.
    from quadhybrid import runner

    cfg = parse_config(SMALL.format(chunk=16))
    out = tmp_path / "out"
    runner.prepare_output(str(out), cfg)
    for broken in ("{oops", "[1]"):
        (out / "manifest.json").write_text(broken)
        with pytest.raises(ConfigError, match="manifest.json: not a sweep manifest"):
            runner.prepare_output(str(out), cfg)
        runner.prepare_output(str(out), cfg, force=True)
        assert _manifest_digest(out) == cfg.digest()


def test_two_processes_share_one_directory(reference_sweep, tmp_path, cache_env):
    _, ref, _ = reference_sweep
    cfg = write(tmp_path, SMALL.format(chunk=16))
    out = tmp_path / "out"
    # Both start at once on a directory that does not exist yet.
    procs = [subprocess.Popen([sys.executable, "-m", "quadhybrid.cli", "sweep", str(cfg),
                               "--out", str(out), "--num-processes", "2", "--process-id",
                               str(i)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=cache_env) for i in (0, 1)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    assert_same(dataset(out), ref)
    r = cli("report", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((reference_sweep[0] / "summary.json").read_text())
    assert a["overall"] == b["overall"] and a["cell_results"] == b["cell_results"]


def test_replay_reproduces_metrics_bit_for_bit(reference_sweep, tmp_path, cache_env):
    out, data, _ = reference_sweep
    k = int(np.nanargmax(np.asarray(data["err_x"], float)))
    fig = tmp_path / "run.png"
    r = cli("replay", str(out), "--run", str(k), "--plot", str(fig),
            env=dict(cache_env, JAX_LOG_COMPILES="1"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the stored ones" in r.stdout
    assert fig.stat().st_size > 10_000
    # The drawn run is run k: the single-run program (sweep.run_curves, read back from the
    # store where the reference's worst-run plot put it: not traced here) gives its tube
    # errors. It computes the sweep's arithmetic in another program (one run, its reference
    # evaluated after the run rather than in the flow's law branch); without FMA contraction
    # its operations round as the chunk's, so 1e-5 relative (~100 float32 ulp) only allows
    # for a last-bit difference carried through the loop; run k is the only run whose
    # errors match.
    assert "Finished tracing curves" not in r.stderr, r.stderr
    drawn = re.search(r"drawn run's largest tube errors x/z/theta: (\S+) (\S+) (\S+)", r.stdout)
    assert drawn, r.stdout
    errs = np.stack([np.asarray(data[c], float) for c in ("err_x", "err_z", "err_theta")], 1)
    same = np.all(np.isclose(errs, [float(v) for v in drawn.groups()], rtol=1e-5, atol=0), 1)
    assert list(np.asarray(data["run"])[same]) == [k]


def test_replay_tells_a_changed_record_and_reads_a_manifest_without_versions(
        reference_sweep, tmp_path, cache_env):
    # The negative control of the replay tests: a copy of the reference whose stored err_x of
    # run k is one ulp off must be told apart (exit 1, the column named); and a manifest
    # without its "versions" (hand-written) still replays, the sweep's flags taken as unknown.
    import shutil

    out, data, _ = reference_sweep
    k = int(np.nanargmax(np.asarray(data["err_x"], float)))
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    part = sorted((copy / "parts").iterdir())[k // 16]  # REFERENCE's chunk of 16
    table = pq.read_table(part)
    col = table.column("err_x").to_numpy(zero_copy_only=False).copy()
    row = int(np.flatnonzero(np.asarray(table.column("run")) == k)[0])
    col[row] = np.nextafter(col[row], np.inf)
    table = table.set_column(table.schema.get_field_index("err_x"), "err_x",
                             pa.array(col, table.schema.field("err_x").type))
    pq.write_table(table.replace_schema_metadata(pq.read_schema(part).metadata), part)
    r = cli("replay", str(copy), "--run", str(k), env=cache_env)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "replayed metrics differ:" in r.stdout and "err_x: stored" in r.stdout, r.stdout
    shutil.rmtree(copy)
    shutil.copytree(out, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    del manifest["versions"]
    (copy / "manifest.json").write_text(json.dumps(manifest))
    r = cli("replay", str(copy), "--run", str(k), env=cache_env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the stored ones" in r.stdout and "ran without" in r.stdout, r.stdout


def test_a_sweep_with_overrides_replays_and_reports_as_swept(reference_sweep, tmp_path,
                                                            cache_env):
    # --runs 4 on SMALL (2 noise cells): 8 runs; the same compiled programs as the reference's.
    out = tmp_path / "over"
    r = cli("sweep", str(write(tmp_path, SMALL.format(chunk=16))), "--out", str(out),
            "--runs", "4", env=cache_env)
    assert r.returncode == 0, r.stderr
    assert parse_config((out / "config.toml").read_text()).runs == 4
    assert len(dataset(out)["run"]) == 8
    # Run 6 is cell 1's third run: it exists in this sweep, and replays bit for bit.
    r = cli("replay", str(out), "--run", "6", env=cache_env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "run 6 (cell 1)" in r.stdout and "identical to the stored ones" in r.stdout
    before = json.loads((out / "summary.json").read_text())
    r = cli("report", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    after = json.loads((out / "summary.json").read_text())
    assert after["runs"] == 8 and after["runs_per_cell"] == 4 and after == before


def test_report_refuses_a_sweep_with_chunks_missing(reference_sweep, tmp_path, cache_env):
    # SMALL with chunk 16: 48 runs, 3 chunks; process 0 of 2 runs chunks 0 and 2 only.
    out = tmp_path / "half"
    r = cli("sweep", str(write(tmp_path, SMALL.format(chunk=16))), "--out", str(out),
            "--num-processes", "2", "--process-id", "0", env=cache_env)
    assert r.returncode == 0, r.stderr
    assert "other chunks are still missing" in r.stdout
    r = cli("report", str(out), env=cache_env)
    assert r.returncode == 2
    assert "holds 2 of the sweep's 3 chunks" in r.stderr
    assert not (out / "report.md").exists() and not (out / "summary.json").exists()


# --- Physics sanity across a sweep ------------------------------------------------------------

def test_nominal_plant_without_noise_has_zero_rates(tmp_path, cache_env):
    # SMALL's static config (the reference's compiled program: a cache hit), its axes replaced
    # by the controller's own model (λx = λx0, λz = λz0, λH = λH0, no noise, β sampled) in
    # cell 0, and drags 10 % off in the other cells (λz, λx, both): the bound is seen to
    # discriminate.
    head = SMALL.format(chunk=16).split("[uncertainty]")[0].replace("runs = 24", "runs = 16")
    text = head + textwrap.dedent("""
    [uncertainty]
    lam_x = { values = [0.5, 0.55] }
    lam_z = { values = [0.5, 0.55] }
    lam_h = 8.0
    beta = { dist = "uniform", low = 0.95, high = 1.02 }
    """)
    assert (parse_config(text).static_key()
            == parse_config(SMALL.format(chunk=16)).static_key())
    s, d = run_sweep_text(tmp_path, cache_env, text)
    nominal = s["cell_results"][0]
    assert nominal["grid"] == {"lam_x": 0.5, "lam_z": 0.5}
    assert nominal["violation"]["k"] == 0 and nominal["spurious"]["k"] == 0
    # Zero failures in 16: the reported upper bound is 1 − 0.025^(1/16).
    assert nominal["violation"]["ci_high"] == pytest.approx(1 - 0.025 ** (1 / 16))
    # The inversion is exact on the nominal plant: the tube errors of x, z and θ are the
    # integrator's, whatever β is. RK4's own is < 1.6e-8 at this dt = 2 ms (16× the < 1e-9
    # of test_control.test_inversions_exact_on_nominal_plant at 1 ms); float32's rounding is
    # ~1e-7 a step (half an ulp of |ξ| < 2, 6e-8, and h times the rate's), of either sign,
    # so over 1000 steps it sums like a random walk, √1000 · 1e-7 ≈ 3e-6 (a few 1e-6 are
    # seen); the bound is ten times that. A drag 10 % off errs by about a millimetre (λz) or
    # a centimetre (λx): more than ten times the bound.
    cell = np.asarray(d["cell"])
    err = {c: np.asarray(d[c], float) for c in ("err_x", "err_z", "err_theta")}
    for c, e in err.items():
        assert np.max(e[cell == 0]) < 3e-5, c
    assert np.min(err["err_z"][cell == 1]) > 3e-4  # λz off (λx does not move z)
    assert np.min(err["err_x"][cell == 2]) > 3e-4 and np.min(err["err_theta"][cell == 2]) > 3e-4


@pytest.mark.parametrize("path", sorted(
    os.path.join(root, f) for root, _, files in os.walk(os.path.join(
        os.path.dirname(__file__), "..", "sweeps")) for f in files if f.endswith(".toml")))
def test_shipped_sweeps_are_valid(path):
    from quadhybrid.config import load_config

    # load_config raising is the failure; beyond it, each file names its maneuver (the default
    # would take a landing config for a take-off) and a claim config holds its property.
    import tomllib

    cfg = load_config(path)
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    assert cfg.maneuver == raw["sweep"]["maneuver"]
    assert ("claims" in path) == bool(cfg.claim)


def test_rates_do_not_fall_as_noise_grows_past_sigma2(tmp_path, cache_env):
    # SMALL's static config (the reference's compiled program, one device: a cache hit), its
    # axes replaced by four noise levels, 24 runs each.
    head = SMALL.format(chunk=16).split("[uncertainty]")[0]
    text = head + '[uncertainty]\nnoise_uniform = { values = [0.0, 0.9, 3.0, 6.0] }\n'
    assert (parse_config(text).static_key()
            == parse_config(SMALL.format(chunk=16)).static_key())
    s, d = run_sweep_text(tmp_path, cache_env, text)
    fail = [c["violation"] for c in s["cell_results"]]
    spur = [c["spurious"] for c in s["cell_results"]]
    tl_ff = np.asarray(d["tl_law_in_ff_steps"]).reshape(4, 24)
    # |n| <= σ1 < σ2 (cells 0, 1): the TL law is never used in FF (Sec. VI), no violation,
    # no spurious transition.
    assert tl_ff[:2].sum() == 0
    assert fail[0]["k"] == fail[1]["k"] == spur[0]["k"] == spur[1]["k"] == 0
    # A monotone trend within the intervals: no cell's rate falls below an earlier cell's
    # lower (95 %) confidence bound as the noise grows.
    def monotone(cells):
        return all(b["p"] >= a["ci_low"] for j, b in enumerate(cells) for a in cells[:j])

    for rates in (fail, spur):
        assert monotone(rates), [(c["k"], c["n"], c["ci_low"]) for c in rates]
    # Far beyond σ2 (6 N) the guarantee is broken: runs leave their tube, after spurious
    # transitions (LL -> FF).
    assert fail[-1]["k"] > 0 and spur[-1]["k"] > 0
    # Not vacuous: the same cells in the opposite order (rate 0 after a cell with k > 0, whose
    # lower bound is > 0) break it.
    assert not monotone(fail[::-1]) and not monotone(spur[::-1])


# --- Claim sweeps (the statistical form of tests/test_claims.py) ------------------------------

def test_sequential_claim_sweep_stops_when_the_bound_is_reached(reference_sweep, tmp_path,
                                                                cache_env):
    # SMALL's program (a cache hit): noise <= 0.8 N < σ2 = 1 N, so Sec. VI holds; with
    # p_max = 0.5 the one-sided bound 1 − 0.05^(1/16) = 0.17 is reached after one chunk.
    text = CLAIM_SMALL + ("[claim]\nproperty = 'sec6_supervisor'\np_max = 0.5\n"
                                     "sequential = true\n")
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    assert "holds" in r.stdout and "bound reached" in r.stdout
    res = json.loads((out / "claim.json").read_text())
    assert (res["verdict"], res["runs"], res["violations"]) == ("holds", 16, 0)
    assert res["bound"] == pytest.approx(1 - 0.05 ** (1 / 16))
    assert len(os.listdir(out / "parts")) == 1
    # Its report covers the 16 runs it ran (a stopped sequential sweep is whole as it is),
    # and says so; written by the sweep and again by `report` (with the verdict).
    assert "stopped after 1 of 3 chunks" in r.stderr
    assert "decided after 1 of 3 chunks" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 16 and summary["stopped_after_chunks"] == [1, 3]
    assert "stopped when its rule decided**, after 1 of its 3 chunks" in (
        out / "report.md").read_text()
    before = (out / "claim.json").read_bytes()
    (out / "summary.json").unlink()
    (out / "claim.json").unlink()
    r = cli("report", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    assert "stopped after 1 of 3 chunks" in r.stderr
    assert json.loads((out / "summary.json").read_text()) == summary
    assert (out / "claim.json").read_bytes() == before
    # Rerun on the directory, it counts the chunk already written: decided, it runs none.
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    assert "0 chunk(s) run" in r.stdout and len(os.listdir(out / "parts")) == 1
    assert (out / "claim.json").read_bytes() == before


def test_a_claim_sweep_split_over_processes_gives_its_verdict_only_when_whole(
        reference_sweep, tmp_path, cache_env):
    # Non-sequential: process 0 of 2 runs chunks 0 and 2 of 3; a verdict on those alone would
    # read as the claim's, so it writes none (and no report) until the last chunk is there.
    text = CLAIM_SMALL + "[claim]\nproperty = 'sec6_supervisor'\n"
    cfg, out = write(tmp_path, text), tmp_path / "out"
    r = cli("sweep", str(cfg), "--out", str(out), "--num-processes", "2", "--process-id", "0",
            env=cache_env)
    assert r.returncode == 0, r.stderr
    assert "other chunks are still missing" in r.stdout
    assert sorted(os.listdir(out / "parts")) == ["part-000000.parquet", "part-000002.parquet"]
    assert not (out / "claim.json").exists() and not (out / "summary.json").exists()
    r = cli("sweep", str(cfg), "--out", str(out), "--num-processes", "2", "--process-id", "1",
            env=cache_env)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "claim.json").read_text())
    assert (res["runs"], res["violations"], res["verdict"]) == (48, 0, "inconclusive")
    assert json.loads((out / "summary.json").read_text())["runs"] == 48
    # `report` on the whole directory gives the verdict too (a last process that died
    # after its last part would have left none).
    before = (out / "claim.json").read_bytes()
    (out / "claim.json").unlink()
    r = cli("report", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    assert (out / "claim.json").read_bytes() == before


def test_a_sequential_verdict_counts_the_runs_up_to_its_decision():
    # claims.evaluate_dataset replays the rule over chunk ends (16 runs): p_max = 0.5 needs 5
    # runs without a violation (0.5^5 = 0.031 < 0.05), so the rule decides "bound reached"
    # at the first chunk's end, 16 runs, whatever follows (a directory swept past it); with
    # a violation in run 3 it decides "counterexample" there, at run 16 too. The sweep's 48
    # runs in chunks of 5 end in a short chunk (45-47): with p_max = 0.01 (need 299) only a
    # violation decides, at the sweep's end if it is run 46; with none, or with a gap in the
    # runs (a chunk missing) before any decision, the rule has not decided.
    from quadhybrid import claims

    text = CLAIM_SMALL + ("[claim]\nproperty = 'sec6_supervisor'\np_max = 0.5\n"
                                     "sequential = true\n")
    cfg = parse_config(text)

    def rows(bad, runs=range(48)):
        runs = np.asarray(list(runs))
        sw = np.where(np.isin(runs, list(bad)), 1, 2)
        return {"run": runs, "tl_law_in_ff_steps": np.zeros(len(runs), int),
                "controller_switches": sw, "t_latch": np.full(len(runs), 0.9),
                "status": np.zeros(len(runs), int)}

    def result(bad, runs=range(48), c=cfg):
        r = claims.evaluate_dataset(c, rows(bad, runs))
        return r.stopped, r.runs, r.violations, None if r.counterexample is None else \
            r.counterexample["run"]

    assert result([30]) == ("bound reached", 16, 0, None)
    assert result([3, 30]) == ("counterexample", 16, 1, 3)
    assert result([]) == ("bound reached", 16, 0, None)
    many = cfg.with_overrides(chunk=4)  # need 5: decided at 8 runs, the second chunk's end
    assert result([9], c=many) == ("bound reached", 8, 0, None)
    assert result([4], c=many) == ("counterexample", 8, 1, 4)
    gapped = [*range(4), *range(8, 12)]  # chunk 1 (runs 4-7) missing: no decision at 8
    assert result([], runs=gapped, c=many) == ("runs done", 8, 0, None)
    rare = parse_config(text.replace("p_max = 0.5", "p_max = 0.01")).with_overrides(chunk=5)
    assert result([46], c=rare) == ("counterexample", 48, 1, 46)
    assert result([], c=rare) == ("runs done", 48, 0, None)


def test_sequential_claim_sweep_stops_at_a_counterexample(reference_sweep, tmp_path,
                                                          cache_env):
    # Noise of 6 N, far above σ2 = 1 N: the tilt starts at F_Z = 5 − m g = −4.81 N, so any
    # sample with n > 3.81 N (18 % of them) reads F̂_Z >= −σ2 and latches the FF law in the
    # θ-only phase, hundreds of samples long: Sec. VI's two switches fail on the first run.
    # The sweep stops after that chunk and names the run.
    text = SMALL.format(chunk=16).replace("noise_uniform = { values = [0.0, 0.8] }",
                                          "noise_uniform = 6.0") + (
        "[claim]\nproperty = 'sec6_supervisor'\nsequential = true\n")
    out = tmp_path / "out"
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "claim.json").read_text())
    assert res["verdict"] == "fails" and res["stopped"] == "counterexample"
    assert res["counterexample"]["run"] == 0 and "counterexample: run 0" in r.stdout
    assert len(os.listdir(out / "parts")) == 1
    # A rerun reads that chunk back and stops at the same counterexample, running none.
    r = cli("sweep", str(write(tmp_path, text)), "--out", str(out), env=cache_env)
    assert r.returncode == 0, r.stderr
    assert "0 chunk(s) run" in r.stdout and len(os.listdir(out / "parts")) == 1
    assert json.loads((out / "claim.json").read_text()) == res


def test_claims_command_refuses_bad_input(tmp_path, cache_env):
    r = cli("claims", "--dir", str(tmp_path / "nope"), "--out", str(tmp_path / "o"),
            env=cache_env)
    assert r.returncode == 2 and "nope" in r.stderr
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "claims.md").write_text("old")
    r = cli("claims", "--out", str(tmp_path / "o"), "--only", "sec6_supervisor",
            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))), env=cache_env)
    assert r.returncode == 2 and "--force" in r.stderr
    assert (tmp_path / "o" / "claims.md").read_text() == "old"

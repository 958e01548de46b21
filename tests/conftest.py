"""Test configuration: 64-bit JAX, strict dtype promotion, hypothesis profiles."""

import os

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

# "ci" is deterministic (derandomized, a fixed number of examples); "explore" searches longer.
settings.register_profile(
    "ci", max_examples=20, derandomize=True, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile(
    "explore", max_examples=500, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

DTYPES = (jnp.float32, jnp.float64)


@pytest.fixture(params=DTYPES, ids=["f32", "f64"])
def dtype(request):
    return request.param


@pytest.fixture(scope="session", autouse=True)
def cli_cache_dir(tmp_path_factory):
    """The CLI's compilation cache (QUADHYBRID_CACHE_DIR) in a directory of the session, not
    the user's ~/.cache, for every CLI subprocess the tests start; shared by the session, so
    that a subprocess does not recompile a sweep program another one compiled."""
    cache = tmp_path_factory.mktemp("xla_cache")
    saved = {k: os.environ.get(k) for k in ("QUADHYBRID_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR")}
    os.environ["QUADHYBRID_CACHE_DIR"] = str(cache)
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)  # it would take precedence
    yield cache
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="session")
def cache_env(cli_cache_dir):
    """Environment for CLI subprocesses: the session's compilation cache."""
    return dict(os.environ, QUADHYBRID_CACHE_DIR=str(cli_cache_dir))


# The files that take longest, longest first (worker seconds in a full run of session 19:
# 623, 274, 269, 158, 66; each of the others under 15). `--dist loadfile` gives a worker the
# next file in this order when it is almost done, so the longest start first and the two
# workers finish together (measured: 707 and 708 worker seconds); xdist's own default orders
# the files by their number of tests instead. Files not named keep their collection order
# after these; within a file the order is unchanged.
LONGEST_FIRST = ("test_sweep.py", "test_control.py", "test_integrate.py", "test_cli.py",
                 "test_claims.py")


# The trigonometry the in-process tests trace (quadhybrid.trig). By default the library's sin,
# cos, exp and atan2 in both precisions, not the shipped by-precision choice (float64: the
# polynomials):
# a float64 program with the polynomials compiles 15-20 s longer, and the in-process tests'
# float64 programs then take about 200 worker seconds more (test_control.py and
# test_integrate.py: 556 against 348 s, session 35). What these tests check (closed forms,
# convergence orders, gradients, invariances) holds under either; the polynomials themselves
# are checked in test_trig.py, the float64 engine under them against the library's in
# test_control.py (`test_float64_polynomial_trigonometry_gives_the_library_runs`), and the CLI
# tests' subprocesses run the shipped choice (they read QUADHYBRID_POLY_TRIG, left as it is).
# `--trig precision` (or poly) runs the in-process tests under the other choices; a
# QUADHYBRID_POLY_TRIG set in the environment is the default instead of library.
TRIG_CHOICES = {"library": True, "poly": False, "precision": None}


def pytest_addoption(parser):
    parser.addoption(
        "--trig", choices=sorted(TRIG_CHOICES), default=None,
        help="the in-process tests' sin/cos: library (the default, unless QUADHYBRID_POLY_TRIG "
             "is set), poly, or precision (the shipped choice: the polynomials in float64)")


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # pytest-xdist's: keep the order below
        config.option.loadscopereorder = False
    from quadhybrid import trig

    choice = config.getoption("--trig")
    if choice is not None:
        trig.use_library(TRIG_CHOICES[choice])
    elif os.environ.get("QUADHYBRID_POLY_TRIG", "") == "":
        trig.use_library(True)
    # else: trig read QUADHYBRID_POLY_TRIG on import


def pytest_report_header(config):
    from quadhybrid import trig

    names = {v: k for k, v in TRIG_CHOICES.items()}
    return f"quadhybrid in-process trigonometry: {names[trig.using_library()]} (--trig)"


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # a stable sort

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


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # pytest-xdist's: keep the order below
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # a stable sort

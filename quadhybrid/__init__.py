"""quadhybrid: batch Monte-Carlo robustness analysis of hybrid quadrotor take-off and landing.

The model, maneuvers and controllers are those of "Robust take-off and landing for a quadrotor
vehicle" (equation numbers in the code refer to it). Everything exported here is pure and
`jit`/`vmap`-able unless it says otherwise; float64 needs `jax_enable_x64`.

The names below load on first use (PEP 562): `import quadhybrid` does not import JAX, so the
command line answers `--help` and argparse's refusals without JAX's start-up (seconds on a
small CPU). `from quadhybrid import simulate` and `quadhybrid.simulate` work as usual.
"""

import importlib

from . import program_cache as program_cache  # first: it digests the sources before they load

#: public name -> the module of this package that defines it
_EXPORTS = {
    **dict.fromkeys(("ConfigError", "SweepConfig", "load_config", "parse_config"), "config"),
    **dict.fromkeys(("FFGains", "Landing", "LandingDesign", "Takeoff", "TakeoffDesign",
                     "TLGains", "landing_robustness", "takeoff_robustness", "tracking_errors"),
                    "control"),
    **dict.fromkeys(("STATUS_NAMES", "SimConfig", "Status", "Trajectory", "Transitions",
                     "simulate", "simulate_batch"), "integrate"),
    **dict.fromkeys(("PROPERTIES", "run_claim"), "claims"),
    **dict.fromkeys(("FF", "LL", "MODE_NAMES", "TL", "flow", "force_z", "guard", "reset",
                     "to_com", "torque_contact"), "model"),
    **dict.fromkeys(("Environment", "Nominal", "Params", "Vehicle", "paper_params",
                     "validate_params"), "params"),
    "run_sweep": "runner",
    **dict.fromkeys(("ConstantInput", "Controller", "Measurement", "NoisySensor",
                     "PerfectSensor", "constant_input"), "signals"),
}
#: the package's modules, loaded on first use as attributes too (`quadhybrid.model`)
_MODULES = ("claims", "cli", "config", "control", "devices", "integrate", "io", "maneuvers",
            "model", "params", "plots", "report", "runner", "signals", "stats", "sweep", "trig")

__all__ = ["program_cache", *_EXPORTS]
__version__ = "0.1.0"


def __getattr__(name):
    if name in _MODULES:
        return importlib.import_module(f".{name}", __name__)  # binds it here as well
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'quadhybrid' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(_MODULES))

"""The paper's robustness claims as hypothesis properties, with their negative controls.

Every example is a *batch* of B runs (fixed shape) through one compiled program per static
config (take-off, hover, landing): the parameters, initial errors and noise seeds are drawn by
hypothesis as arrays and enter the program as traced values, so no example recompiles. A
failing example reports the first violating run, its sampled values and a TOML config that
replays it (`quadhybrid sweep` + `quadhybrid replay`). The restriction sets are the claim
configs' own (sweeps/claims/*.toml), so the tests and `quadhybrid claims` check the same sets.

Negative controls break one hypothesis of each claim on purpose and assert that hypothesis
*finds* a violating batch (`hypothesis.find`), so none of these properties is vacuous.

The take-off claims share one program and run in CI; the hover (Prop. 2), landing and weak-gain
programs (the last for its 4-s horizon: the gains are inputs of the program), and the take-off
claims' in float64, cost a compile each and are marked slow
(`python -m pytest -m slow tests/`).
"""

import dataclasses
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quadhybrid import claims
from quadhybrid.config import AXES, load_config
from quadhybrid.integrate import Status
from quadhybrid.runner import chunk_rows
from quadhybrid.stats import runs_for_bound, upper_bound
from quadhybrid.sweep import make_chunk_fn, sample_parameters, with_seed

CLAIMS_DIR = pathlib.Path(__file__).resolve().parents[1] / "sweeps" / "claims"
B = 32  # runs per hypothesis example: one call of one compiled program
# Batched examples are expensive (B closed-loop runs each): a handful per property under the
# deterministic CI profile (20 examples a test elsewhere); HYPOTHESIS_PROFILE=explore (500)
# scales them by the same factor, 25, so it searches longer here too.
def _examples(n_ci: int) -> int:
    return max(1, n_ci * settings.default.max_examples // 20)


FEW = settings(max_examples=_examples(4), suppress_health_check=list(HealthCheck))
# Negative controls need a violating batch to exist, not the smallest one: no shrinking.
SEARCH = settings(max_examples=_examples(12), suppress_health_check=list(HealthCheck),
                  phases=[Phase.explicit, Phase.generate])
# The known failure (an xfail with its counterexample in the reason) is not shrunk again.
KNOWN = settings(max_examples=_examples(4), suppress_health_check=list(HealthCheck),
                 phases=[Phase.explicit, Phase.generate])


def load(name):
    return load_config(str(CLAIMS_DIR / f"{name}.toml")).replace(name=name)


def bounds(axis):
    """(low, high) of an axis of a claim config (a fixed axis: (v, v))."""
    if axis.kind == "fixed":
        return axis.values[0], axis.values[0]
    if axis.kind == "grid":
        return min(axis.values), max(axis.values)
    if axis.dist == "uniform":
        return axis.args
    if axis.dist == "truncnormal":
        return axis.args[2], axis.args[3]
    raise ValueError(axis)


def batches(cfg, **override):
    """Strategy of (indices (B,), sampled dict of (B,) arrays) over the claim's restriction
    set; `override` replaces an axis' (low, high)."""
    parts = {}
    for a in cfg.axes:
        lo, hi = override.get(a.name, bounds(a))
        if lo == hi:
            parts[a.name] = st.just(np.full(B, lo))
        else:
            # fill=nothing: every element drawn on its own (by default hypothesis fills most
            # of an array with one repeated value, so a batch held a few distinct runs)
            parts[a.name] = arrays(np.float64, (B,), elements=st.floats(
                lo, hi, allow_nan=False, allow_subnormal=False), fill=st.nothing())
    offset = st.integers(0, 10**6)  # the runs' indices, hence their noise keys
    return st.tuples(offset, st.fixed_dictionaries(parts))


_FNS = {}


def evaluate(cfg, example):
    """Per-run records and the property's verdicts for one batch (one compiled call)."""
    offset, sampled = example
    key = cfg.static_key()
    if key not in _FNS:
        _FNS[key] = make_chunk_fn(cfg, given=True)[0]
    fn = _FNS[key]
    idx = np.arange(offset, offset + B, dtype=np.int32)
    dtype = jnp.float32 if cfg.precision == "float32" else jnp.float64
    out = jax.device_get(fn(jnp.asarray(idx), with_seed(cfg, {
        k: jnp.asarray(v, dtype) for k, v in sampled.items()})))
    rows = chunk_rows(cfg, idx, out)
    return rows, claims.property_holds(claims.claim_rule(cfg)["property"], rows, cfg)


def assert_holds(cfg, example):
    rows, ok = evaluate(cfg, example)
    if not ok.all():
        j = int(np.flatnonzero(~ok)[0])
        rec = {c: (v[j].item() if hasattr(v[j], "item") else v[j]) for c, v in rows.items()}
        params = ", ".join(f"{a}={rec[a]:.6g}" for a in AXES)
        pytest.fail(f"{cfg.name}: run {rec['run']} violates {claims.claim_rule(cfg)['property']}"
                    f" ({int((~ok).sum())}/{B} in the batch): {params}; sequence "
                    f"{rec['mode_sequence']}, status {rec['status']}, err "
                    f"{rec['err_x']:.4g}/{rec['err_z']:.4g}/{rec['err_theta']:.4g}.\n"
                    f"Replay with this config:\n{claims.replay_snippet(cfg, rec)}")


def check_holds(cfg, strategy, profile=FEW):
    """Run the property of cfg's claim on every example batch of `strategy`."""
    @profile
    @given(strategy)
    def prop(example):
        assert_holds(cfg, example)

    prop()


def violated(cfg):
    return lambda example: not evaluate(cfg, example)[1].all()


# --- The acceptance rule --------------------------------------------------------------------

def test_acceptance_rule_matches_the_rule_of_three_and_scipy():
    from scipy.stats import binomtest

    # Zero failures in n: the one-sided bound is 1 − 0.05^(1/n) (≈ 3/n, the rule of three).
    assert runs_for_bound(1e-3, 0.95) == 2995
    assert upper_bound(0, 2995) < 1e-3 < upper_bound(0, 2994)
    assert abs(upper_bound(0, 3000) * 3000 - 3.0) < 0.01
    # The bound's own strict test decides where the closed form rounds to equality: at
    # confidence 0.75, 0 in 2 gives 1 − 0.25^(1/2) = 0.5 exactly, not < 0.5 (0 in 3: 0.37);
    # at 0.5, 0 in 1 gives 0.5 exactly (0 in 2: 0.29).
    assert runs_for_bound(0.5, 0.75) == 3 and runs_for_bound(0.5, 0.5) == 2
    # With failures: scipy's exact one-sided interval.
    for k, n in ((1, 300), (7, 50), (0, 10)):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        two_sided_hi = ref.high
        # scipy's interval end, a brentq root (xtol 2e-12), against ours, the beta quantile
        # (betaincinv): 1e-9 relative is ~500× brentq's tolerance at these ends (>= 0.003).
        assert upper_bound(k, n, 0.975) == pytest.approx(two_sided_hi, rel=1e-9)
    assert claims.verdict(0, 3000, 1e-3, 0.95)[0] == "holds"
    assert claims.verdict(0, 300, 1e-3, 0.95)[0] == "inconclusive"
    assert claims.verdict(1, 3000, 1e-3, 0.95)[0] == "fails"


# --- Take-off claims (one compiled program for all four) -------------------------------------

TAKEOFF_CLAIMS = ("prop1_tl_tracking", "thm3_ff_law_in_tl", "sec6_supervisor",
                  "takeoff_transitions")


def test_takeoff_claims_share_one_program():
    keys = {load(n).static_key() for n in TAKEOFF_CLAIMS}
    assert len(keys) == 1


@pytest.mark.parametrize("name", TAKEOFF_CLAIMS)
def test_takeoff_claim_holds_on_its_restriction_set(name):
    cfg = load(name)
    check_holds(cfg, batches(cfg))


@pytest.mark.slow
@pytest.mark.parametrize("name", TAKEOFF_CLAIMS)
def test_takeoff_claim_holds_on_its_restriction_set_in_float64(name):
    # The same properties with the engine in float64 (the claim configs are float32, as the
    # CLI's `claims` runs them): the four share one more program, so they are slow here.
    cfg = load(name).replace(precision="float64")
    check_holds(cfg, batches(cfg))


def test_sec6_counts_the_switches_of_the_maneuver_it_is_run_on():
    # The take-off's controller switches twice (θ-only → (α, θ) → FF), the landing's once
    # (its touchdown latch, Landing.update): the same records pass on one and fail on the other.
    rows = {"tl_law_in_ff_steps": np.zeros(3, int), "controller_switches": np.array([1, 2, 3]),
            "t_latch": np.full(3, 0.9), "status": np.zeros(3, int)}
    for name, want in (("sec6_supervisor", [False, True, False]),
                       ("landing_transitions", [True, False, False])):
        cfg = load(name)
        got = claims.property_holds("sec6_supervisor", rows, cfg)
        assert list(got) == want, (cfg.maneuver, got)
    for bad in (dict(tl_law_in_ff_steps=np.ones(3, int)),  # the TL law in FF fails it
                dict(t_latch=np.full(3, np.nan)),  # and so does no latch (θ-only ↔ (α, θ))
                dict(status=np.array([1, 3, 5]))):  # and an abnormal stop (overturn, caps)
        for name in ("sec6_supervisor", "landing_transitions"):
            assert not claims.property_holds("sec6_supervisor", dict(rows, **bad),
                                             load(name)).any()


def test_thm3_bounds_theta_by_the_overturn_angle_less_the_tube():
    # Thm. 3's θ < π/2 − γ − ε, with the paper's γ = 10° (Sec. VII) and the config's tube
    # θ = 0.15 rad: a max θ 1e-9 rad either side of it decides, and a run without a max θ
    # (NaN) or without a take-off fails. A vehicle with γ = 20° moves the bound by 10°.
    cfg = load("thm3_ff_law_in_tl")
    assert cfg.tube[2] == 0.15
    limit = math.pi / 2 - math.radians(10) - 0.15
    rows = {"status": np.zeros(5, int), "t_takeoff": np.array([0.5, 0.5, 0.5, np.nan, 0.5]),
            "max_theta": np.array([limit - 1e-9, limit + 1e-9, np.nan, 0.1, 0.1])}
    got = claims.property_holds("thm3_ff_law_in_tl", rows, cfg)
    assert list(got) == [True, False, False, False, True]
    tilted = cfg.replace(vehicle=(("gamma", math.radians(20)),))
    rows["max_theta"] = np.array([limit - math.radians(10) - 1e-9, limit - math.radians(10)
                                  + 1e-9, np.nan, 0.1, 0.1])
    assert list(claims.property_holds("thm3_ff_law_in_tl", rows, tilted)) == [
        True, False, False, False, True]


def test_sec6_negative_control_noise_above_sigma2_latches_the_ff_law_at_once():
    # Uniform noise of amplitude 4.5-6 N > σ2 = 1 N: on noise alone the supervisor reads
    # F̂_Z >= −σ2 within the first steps and latches the FF law, so the controller switches
    # once (θ-only → FF), skipping the (α, θ) phase the claim's two switches require. (Below
    # ≈ 3.8 N it still holds here: see the bisection in docs/claims.md; the guarantee needs
    # |n| <= σ1 < σ2, the failure needs much more.)
    cfg = load("sec6_supervisor")
    ex = find(batches(cfg, noise_uniform=(4.5, 6.0)), violated(cfg), settings=SEARCH)
    rows, ok = evaluate(cfg, ex)
    assert (rows["controller_switches"][~ok] == 1).all()
    assert (rows["t_latch"][~ok] < 0.1).all()  # the (α, θ) phase alone lasts ≈ 0.4 s


@pytest.mark.slow
def test_thm3_negative_control_weak_ff_attitude_gain_loses_theta():
    # Thm. 3 needs K_P > K_P2*: the FF attitude gain far below the paper's (70 -> 0.5) lets θ
    # drift past π/2 − γ − ε within 4 s (the gains are inputs of the program, the horizon is
    # static: a program of its own).
    cfg = load("thm3_ff_law_in_tl")
    weak = cfg.replace(gains=(("KP", 0.5),), t_final=4.0)
    assert weak.static_key() != cfg.static_key()
    ex = find(batches(weak), violated(weak), settings=SEARCH)
    rows, ok = evaluate(weak, ex)
    assert (rows["max_theta"][~ok] > np.pi / 2 - np.radians(10) - 0.15).all()


def test_prop1_negative_control_noise_far_above_sigma2_keeps_tl_law_after_lift_off():
    # The noise bound is part of Prop. 1's set (the supervisor must switch the law when the
    # mode changes, and only then). With |n| up to 4.5-6 N the supervisor latches the FF law
    # on noise alone at t ≈ 0 (the vehicle jumps LL -> FF, never tracking in TL), or in TL
    # before the (α, θ) law came on (so the run gives no evidence for it: a violation), or
    # misses the lift-off (the TL law runs in FF): a latch without the mode change, or a mode
    # change without the latch.
    # (Within the take-off, the (α, θ) phase lasts ≈ 0.4 s and its feed-forward does most of
    # the work: weak TL gains, λH up to 600 or the ground height do not break it.)
    cfg = load("prop1_tl_tracking")
    ex = find(batches(cfg, noise_uniform=(4.5, 6.0)), violated(cfg), settings=SEARCH)
    rows, ok = evaluate(cfg, ex)
    early = rows["spurious"][~ok] > 0
    before_law = np.isnan(rows["t_tl_law"][~ok]) & np.isfinite(rows["t_latch"][~ok])
    missed = (np.nan_to_num(rows["t_takeoff"][~ok], nan=np.inf)
              < np.nan_to_num(rows["t_latch"][~ok], nan=np.inf))
    assert (early | before_law | missed).all()


# --- Prop. 2 (FF tracking, hover) ------------------------------------------------------------

PROP2_COUNTEREXAMPLE = (
    "Prop. 2 fails with the paper's FF gains: from hover with x̃0 = −0.54 m, z̃0 = 0.09 m, "
    "θ̃0 = 0.013 rad, λx = 0.505, λz = 0.634 (run 3 of sweeps/claims/prop2_ff_tracking.toml) "
    "the x–θ loop oscillates with a growing amplitude (period ≈ 2 s; |x̃| 0.05 → 0.14 m, "
    "|θ̃| 0.05 → 0.15 rad from 4 s to 9 s): K_D = 1 puts the attitude loop's slow pole at "
    "≈ −1/K_D = −1 rad/s, too slow for the nested-saturation outer loop; the proposition "
    "asks K_D < K_D*.")


# raises: the property's own failure (assert_holds's pytest.fail), not any error of the harness
@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=pytest.fail.Exception, reason=PROP2_COUNTEREXAMPLE)
def test_prop2_ff_tracking_holds_with_the_papers_gains():
    cfg = load("prop2_ff_tracking")
    check_holds(cfg, batches(cfg), KNOWN)


@pytest.mark.slow
def test_prop2_the_documented_counterexample_is_run_3_and_violates_it():
    # The counterexample the xfail above and the README quote: run 3 of the claim sweep (its
    # sampled values, drawn as the sweep draws them), in the batch of runs 3-34. Its values
    # are those documented (to their printed digits), and it fails the property the way the
    # reason says: it stays in FF and finishes, but x has not converged by 9 s. (The values
    # are the sampler's, so that part checks the documentation against it; the property's
    # failure is the test.)
    cfg = load("prop2_ff_tracking")
    idx = jnp.arange(3, 3 + B)
    sampled = jax.vmap(lambda i: sample_parameters(cfg, i))(idx)
    rows, ok = evaluate(cfg, (3, {k: np.asarray(v) for k, v in sampled.items()}))
    documented = {"init_x": -0.54, "init_z": 0.09, "init_theta": 0.013, "lam_x": 0.505,
                  "lam_z": 0.634}
    for k, v in documented.items():  # printed to 2-3 digits: half of the last one
        assert rows[k][0] == pytest.approx(v, abs=0.5 * 10.0 ** -len(repr(v).split(".")[1]))
    assert not ok[0]
    assert rows["n_transitions"][0] == 0 and rows["status"][0] == Status.FINISHED
    assert rows["final_err_x"][0] > cfg.tube[0] / 5


@pytest.mark.slow
def test_prop2_negative_control_attitude_error_beyond_r_theta():
    # θ̃0 up to 1 rad, far outside any R_θ. The vehicle does not drop (it stays in FF, no
    # transition, finished): the attitude error throws it sideways, and x leaves its tube or
    # has not converged to tube_x / 5 by the end (the property's x-convergence bound).
    cfg = load("prop2_ff_tracking")
    ex = find(batches(cfg, init_theta=(0.8, 1.0)), violated(cfg), settings=SEARCH)
    rows, ok = evaluate(cfg, ex)
    assert (rows["n_transitions"][~ok] == 0).all() and (rows["status"][~ok] == 0).all()
    assert ((rows["err_x"][~ok] > cfg.tube[0])
            | (rows["final_err_x"][~ok] > cfg.tube[0] / 5)).all()


# --- Landing ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_landing_transitions_hold_on_their_restriction_set():
    cfg = load("landing_transitions")
    check_holds(cfg, batches(cfg))


@pytest.mark.slow
def test_landing_negative_control_initial_error_outside_the_set_hits_the_wrong_foot():
    # The landing's set starts level at 1.5 m. Started 0.4 m lower and tilted −0.3 to −0.5 rad
    # (an initial error far outside it), the foot P1 touches first: a mirror contact, outside
    # the model. (The landing resists much else: noise up to 9 N, β up to 1.5 m, λz up to 10
    # and a 3 m/s descent all still give FF -> LL.)
    cfg = load("landing_transitions")
    ex = find(batches(cfg, init_theta=(-0.5, -0.3), init_z=(-0.42, -0.38)), violated(cfg),
              settings=SEARCH)
    rows, ok = evaluate(cfg, ex)
    assert (rows["status"][~ok] == Status.MIRROR_CONTACT).all()


def test_a_claims_line_says_its_violations_are_the_propertys():
    # A claim sweep prints this line above the sweep's table, whose P(violation) counts tube
    # exits: the claim's count must read as the property's, not the tube's.
    r = claims.ClaimResult(name="prop2", property="ff_tracking", runs=100, violations=33,
                           bound=0.41, verdict="fails", stopped="runs done", counterexample=None)
    line = claims.format_result(r)
    assert line.startswith("prop2: fails — 33 violation(s) of the property in 100 runs, ")
    assert "P(property violated) <= 0.41 (95 % one-sided CP)" in line
    # the bound's confidence is the claim's, not a fixed 95 %
    line = claims.format_result(dataclasses.replace(r, confidence=0.99))
    assert "P(property violated) <= 0.41 (99 % one-sided CP)" in line


# --- The counterexample's replay config and its line in claims.md ----------------------------

@pytest.mark.parametrize("name", ["takeoff_transitions", "prop2_ff_tracking"])
def test_a_counterexample_replays_from_its_config_and_reads_in_the_report(name, tmp_path):
    # The snippet is a loadable config (a take-off's [initial] holds its tilt only, a
    # landing's its height) with every axis fixed at the run's values and the run inside it;
    # in claims.md a run with no transition says so (its sequence is the empty string).
    from quadhybrid import report
    from quadhybrid.config import parse_config

    cfg = load(name)
    values = {a.name: float(np.mean(bounds(a))) for a in cfg.axes}  # a run inside the set
    rec = values | {"run": 7, "status": 0, "mode_sequence": ""}
    again = parse_config(claims.replay_snippet(cfg, rec))
    assert again.runs == 8 and again.maneuver == cfg.maneuver and again.seed == cfg.seed
    assert {a.name: (a.kind, a.values) for a in again.axes} == {  # repr: exact round trip
        a: ("fixed", (v,)) for a, v in values.items()}
    assert (again.height, again.theta0) == (cfg.height, cfg.theta0)
    res = claims.ClaimResult(name=name, property=claims.claim_rule(cfg)["property"], runs=8,
                             violations=1, bound=0.5, verdict="fails",
                             stopped="counterexample", counterexample=rec)
    path = report.write_claims_report(str(tmp_path), [(cfg, res)], [], claims.QUICK)
    text = open(path).read()
    assert f"run 7 (no transition, status 0); [replay config](counterexample_{name}.toml)" in text
    assert (tmp_path / f"counterexample_{name}.toml").read_text() == claims.replay_snippet(cfg,
                                                                                          rec)
    # Written again (as `claims --force` does) with the claim holding, at the claim's own
    # confidence: the earlier counterexample's config is gone, not left beside a "—".
    with pytest.raises(ValueError, match="already holds claims.md"):
        report.check_claims_output(str(tmp_path), force=False)
    ok = dataclasses.replace(res, violations=0, verdict="holds", stopped="bound reached",
                             counterexample=None, confidence=0.99)
    mine = tmp_path / "counterexample_mine.toml"  # a file the earlier report did not write
    mine.write_text("# the user's\n")
    text = open(report.write_claims_report(str(tmp_path), [(cfg, ok)], [], claims.QUICK)).read()
    assert not (tmp_path / f"counterexample_{name}.toml").exists()
    assert mine.read_text() == "# the user's\n"
    assert "at 99 % (p_max" in text and "[replay config]" not in text


def test_the_carried_input_gives_the_metrics_of_the_law_evaluated_afresh(monkeypatch):
    # The engine takes a sample's output from the previous step's end point, and the monitor's
    # reading at t from there (integrate._run, "the input carried over"; SimConfig.carry_output),
    # re-evaluating the law only for runs whose update changed what it reads, whose step ended
    # in an event or whose state a jump moved. The take-off claims' program (tilt, (α, θ)
    # switch, FF latch and lift-off inside 32 noisy runs) against the same program evaluating
    # the law afresh at every sample: every per-run metric the same.
    import functools

    from quadhybrid import sweep
    from quadhybrid.integrate import SimConfig

    cfg = load("takeoff_transitions")
    carried = make_chunk_fn(cfg, given=True)[0]  # the claims' shared program
    monkeypatch.setattr(sweep, "SimConfig", functools.partial(SimConfig, carry_output=False))
    fresh = sweep._make_chunk_fn(cfg, 1, True)[0]
    rng = np.random.default_rng(4)
    sampled = with_seed(cfg, {a.name: jnp.asarray(rng.uniform(*bounds(a), size=B), jnp.float32)
                              for a in cfg.axes})
    idx = jnp.arange(B, dtype=jnp.int32)
    a, b = (jax.device_get(f(idx, sampled)) for f in (carried, fresh))
    assert (np.asarray(a["switches"]) >= 2).all()  # every run switched law twice
    assert (np.asarray(a["tr_count"]) >= 2).all()  # and tilted and lifted off
    # Decisions exactly; values to 256 ulp: this process keeps XLA's FMA contraction (the
    # CLI turns it off, and then the two programs give the same bits, checked on 2048-run
    # take-off chunks in float32 and float64), which may round the two programs' products
    # differently; a law evaluated at a stale state or output state moves them by far more.
    tol = 256 * float(jnp.finfo(jnp.float32).eps)
    for k in a:
        for x, y in zip(jax.tree_util.tree_leaves(a[k]), jax.tree_util.tree_leaves(b[k])):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype.kind == "f":
                np.testing.assert_allclose(x, y, rtol=tol, atol=0, err_msg=k)
            else:
                np.testing.assert_array_equal(x, y, err_msg=k)

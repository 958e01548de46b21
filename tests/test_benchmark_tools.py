"""The benchmarks' own measuring tools: the profile's self times and HLO reading, and the floor's
formulations (they must compute the same rollout, or their ratio measures nothing)."""

import os
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import _common  # noqa: E402
import profile_compile  # noqa: E402
import profile_step  # noqa: E402

import quadhybrid as qh  # noqa: E402
from _jaxprs import equations  # noqa: E402
from quadhybrid.params import paper_params  # noqa: E402


def _ev(name, ts, dur, tid=1):
    return {"name": name, "ph": "X", "ts": ts, "dur": dur, "pid": 1, "tid": tid}


def test_self_time_is_the_duration_less_the_nested_kernels():
    # A [0, 100] holds B [10, 40] and C [50, 60]; B holds B2 [15, 20]; D follows A; E runs on
    # another thread at the same time as A. Self times by hand: A 100 - 30 - 10 = 60,
    # B 30 - 5 = 25, B2 5, C 10, D 10, E 50; D twice counts twice.
    events = [_ev("A", 0, 100), _ev("B", 10, 30), _ev("B2", 15, 5), _ev("C", 50, 10),
              _ev("D", 120, 10), _ev("D", 140, 10), _ev("E", 0, 50, tid=2)]
    st = profile_step.self_times(events)
    assert st == {"A": (60, 1), "B": (25, 1), "B2": (5, 1), "C": (10, 1), "D": (20, 2),
                  "E": (50, 1)}


def test_a_kernel_belongs_to_the_outermost_phase_its_op_name_holds():
    # the names as XLA writes them: an event's own flow is the events phase's
    assert profile_step.phase_of("jit(local)/while/body/closed_call/events/cond/branch_1_fun/"
                                 "while/body/flow/vmap()/sin") == "events"
    assert profile_step.phase_of("jit(local)/while/body/flow/vmap()/div") == "flow"
    assert profile_step.phase_of("jit(local)/while/body/flowers/x") == "between phases"
    # a scope traced under a transform is written wrapped: still its phase
    assert profile_step.phase_of("jit(local)/vmap(jvp(settle))/add") == "settle"
    assert profile_step.phase_of("") == "between phases"


def test_the_step_names_the_phases_the_profile_reads():
    # profile_step.PHASES must match integrate._run's scopes: traced (not compiled) with a
    # noisy sensor and the sweep's monitor absent, every phase but the monitor's appears
    xi0 = jnp.asarray([0.0, 0.0, 2.0, 0.0, 0.0, 0.0], jnp.float32)
    params = paper_params(jnp.float32)
    ctrl = qh.constant_input(2.0, 2.0, jnp.float32)
    sensor = qh.NoisySensor(uniform=0.1)
    found = {profile_step.phase_of(str(e.source_info.name_stack)) for e in equations(
        lambda x: qh.simulate(params, qh.FF, x, ctrl, 0.004, 1e-3, sensor=sensor,
                              key=jax.random.key(0)).xi, xi0)}
    assert set(profile_step.PHASES) - {"monitor"} <= found, found


def test_the_sweep_program_names_the_monitor_phase_too():
    # the sweep's chunk program (the one profile_step.py profiles) runs the metrics monitor:
    # traced, not compiled, all six phases appear, the monitor's among them
    cfg = _common.takeoff_config(8, t_final=0.004)
    fn, _ = qh.sweep.make_chunk_fn(cfg)
    idx = jnp.arange(8, dtype=jnp.int32)
    found = {profile_step.phase_of(str(e.source_info.name_stack))
             for e in equations(fn, idx, jnp.zeros((8, 0), jnp.float32))}
    assert set(profile_step.PHASES) <= found, found


def test_compile_phases_sum_the_spans_xla_names():
    # XLA's spans carry the module's name after the pass's ("... (jit_local)"); a phase is
    # the sum of its spans' wall times, fused-kernel compiles counted one by one, and a
    # phase with no span (no SPMD partitioner on one device) is None, not 0. Sums by hand
    # (µs -> s): HLO passes 1.5 + 0.5 = 2.0, fusions 0.25 + 0.25 + 0.5 = 1.0 over 3.
    events = [_ev("PjRtCpuClient::Compile", 0, 9_000_000),
              _ev("HLO passes through layout assignment (jit_local)", 0, 1_500_000),
              _ev("HLO passes after layout assignment (jit_local)", 2e6, 500_000),
              _ev("CpuCompiler::RunBackend", 3e6, 6_000_000),
              _ev("FusionCompiler::Compile", 3e6, 250_000, tid=2),
              _ev("FusionCompiler::Compile", 3e6, 250_000, tid=3),
              _ev("FusionCompiler::Compile", 4e6, 500_000, tid=2),
              {"name": "FusionCompiler::Compile", "ph": "i", "ts": 0}]  # not a span
    got = profile_compile.phase_times(events)
    assert got["xla_total_s"] == 9.0 and got["backend_s"] == 6.0
    assert got["hlo_passes_s"] == 2.0
    assert got["fusion_compile_thread_s"] == 1.0 and got["fusions"] == 3
    assert got["spmd_partitioner_s"] is None and got["thunk_emit_s"] is None


HLO = """HloModule m

%fused_computation.7 (param_0: f32[8,6]) -> f32[8] {
  %param_0 = f32[8,6]{1,0} parameter(0)
  %slice = f32[8,1]{1,0} slice(%param_0), slice={[0:8], [2:3]}
  %bitcast = f32[8]{0} bitcast(%slice)
  ROOT %sine = f32[8]{0} sine(%bitcast)
}

ENTRY %main (p: f32[8,6]) -> f32[8] {
  %p = f32[8,6]{1,0} parameter(0)
  %sine_fusion = f32[8]{0} fusion(%p), kind=kLoop, calls=%fused_computation.7, metadata={op_name="jit(f)/sin"}
  %cond.3 = (f32[8]{0}, f32[8,6]{1,0}, /*index=2*/s32[8]{0}) conditional(%x, %a, %b), branch_computations={%b0, %b1}
  ROOT %copy.1 = f32[6,8]{1,0} copy(%p)
}
"""  # noqa: E501 (XLA's HLO text: an instruction is one line)


def test_the_hlo_index_reads_fusions_tuple_shapes_and_layout_classes():
    idx = profile_step.hlo_index(HLO)
    # the fusion: its output, its opcode, the JAX op it came from, and 4 fused instructions
    # (parameter, slice, bitcast, sine)
    assert idx["sine_fusion"] == ("f32[8]{0}", "fusion", "jit(f)/sin", 4)
    # a tuple shape with an "/*index=2*/" comment (an '=' inside the shape) is still read
    assert idx["cond.3"][1] == "conditional"
    assert idx["cond.3"][0].startswith("(f32[8]{0}")
    assert profile_step.classify("sine_fusion", "f32[8]{0}", "fusion", 8) == "fusion (B,)"
    # the layout, not the logical shape, decides: {minor, ..., major}
    assert profile_step.classify("x", "f32[8,6]{1,0}", "fusion", 8) == (
        "fusion, run-major (B major)")
    assert profile_step.classify("x", "f32[6,8]{1,0}", "fusion", 8) == (
        "fusion, component-major (B minor)")
    assert profile_step.classify("x", "f32[8,2]{0,1}", "fusion", 8) == (
        "fusion, component-major (B minor)")
    assert profile_step.classify("x", "f32[2,8]{0,1}", "fusion", 8) == (
        "fusion, run-major (B major)")
    assert profile_step.classify("cond.3", idx["cond.3"][0], "conditional", 8) == "conditional"
    assert profile_step.classify("end: sine_fusion", "", "other", 8) == (
        "runtime: kernel completion")


@pytest.fixture(scope="module")
def floor_inputs():
    B = 3
    p = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,)), paper_params(jnp.float64))
    hover = [0.0, 0.0, 1.5, 0.0, 0.0, 0.0]  # the hover law's equilibrium (x, z, θ = 0, 1.5, 0)
    xi0 = jnp.asarray([hover, [0.1, 0.0, 1.4, 0.0, 0.05, 0.0], [-0.2, 0.3, 1.6, -0.1, -0.1, 0.2]],
                      jnp.float64)
    return p, xi0


def test_the_floor_forms_compute_the_same_rollout(floor_inputs):
    p, xi0 = floor_inputs
    from quadhybrid import trig

    # under the library's functions (float64's default is the polynomials), so that the
    # scalar forms differ in their trigonometry alone
    with trig.library(True):
        compiled = {form: _common.floor_compiled(40, 1e-3, jnp.float64, p, xi0, form)
                    for form in _common.FLOOR_FORMS}
    ends = {form: np.asarray(fn(p, xi0)) for form, fn in compiled.items()}
    # the polynomial form really is one: no library sine or cosine in its program
    text = compiled["scalar_poly"].as_text()
    assert " sine(" not in text and " cosine(" not in text
    assert " cosine(" in compiled["scalar"].as_text()
    # Closed form: at the equilibrium the hover law gives F1 + F2 = m g / cos 0 = m g and
    # F1 - F2 = 0, so eq. (2) gives zero acceleration and the state does not move, exactly.
    for form, end in ends.items():
        np.testing.assert_array_equal(end[0], xi0[0], err_msg=form)
        assert np.all(np.abs(end[1:] - np.asarray(xi0[1:])) > 0)  # the others do move
    # The same arithmetic in another layout (and, for scalar_poly, sin/cos within a few ulp
    # of the library's): 40 RK4 steps of a stable loop keep the difference at rounding level;
    # 1e-12 leaves three orders of magnitude above float64's 2.2e-16 per operation.
    for form in ("scalar", "scalar_poly"):
        np.testing.assert_allclose(ends[form], ends["engine"], rtol=0, atol=1e-12,
                                   err_msg=form)
    with pytest.raises(ValueError, match="floor form 'bogus'"):
        _common.floor_compiled(4, 1e-3, jnp.float64, p, xi0, "bogus")


def test_the_law_floors_run_the_papers_closed_loop():
    # The floors under the take-off's own laws must run the closed loop they name, or the
    # ratios engine / law floor measure nothing. Four runs of the nominal take-off sweep's
    # sampled parameters, 1.6 s.
    cfg = _common.takeoff_config(4, "float64", t_final=1.6)
    ff, args, steps = _common.law_floor_compiled(cfg, "ff")
    assert steps == 1600
    end, u_end, start = (np.asarray(a) for a in ff(*args))
    z0 = start[:, 2]
    assert u_end.shape == (4, 2) and np.all(u_end > 0)  # the law's last input, both rotors
    # FF: the reference climbs with a_z = 1 m/s² from rest (TakeoffDesign.az_ff), so
    # z*(1.6 s) = z0 + 1.28 m. The law tracks it; what is left is the drag the nominal
    # lambda_z0 = 0.5 leaves out: with the sampled lambda_z in [0.5, 1.5], the z error's
    # linear dynamics m ë + (k2 + lambda_z) ė + k1 e = −(lambda_z − lambda_z0) ż*(t), ż* = t,
    # from rest (m = 1 kg, k1 = k2 = 10) end at most 0.070 m below at 1.6 s (lambda_z = 1.5,
    # solved by scipy). 0.1 m is 1.4× that and twice the sweep's z tube; a law that did not
    # track would be metres off.
    np.testing.assert_allclose(end[:, 2], z0 + 0.5 * 1.0 * 1.6**2, atol=0.1)
    tl, targs, _ = _common.law_floor_compiled(cfg, "tl")
    end = np.asarray(tl(*targs)[0])
    # TL: the tilt's theta-law takes theta from 0 to theta_bar = 0.3 rad over t_tilt = 1.4 s
    # (C4 ramp, TakeoffDesign) and holds it; 0.02 rad is about an eighth of the theta tube
    # (the law's remaining error, from the sampled lambda_H against the nominal: < 0.007 rad
    # here). A law that did not track would not stop at theta_bar.
    np.testing.assert_allclose(end[:, 4], 0.3, atol=0.02)
    with pytest.raises(ValueError, match="law floor 'bogus'"):
        _common.law_floor_compiled(cfg, "bogus")


def _render(data, tmp_path, monkeypatch):
    """REPORT.md's text as make_report renders it from `data`, {(name, bench): rows}, in
    tmp_path (the kept results and the committed report untouched)."""
    import make_report

    monkeypatch.setattr(make_report, "rows", lambda name, bench: data.get((name, bench), []))
    monkeypatch.setattr(make_report, "HERE", str(tmp_path))
    monkeypatch.setattr(make_report, "FIGS", str(tmp_path / "report"))
    make_report.render("quick")
    return (tmp_path / "REPORT.md").read_text()


#: One throughput.py row: float32, 1024 runs, one device, 2000 steps in 1 s (2.048 M run-steps/s),
#: its bare floor 10× faster.
_THROUGHPUT_ROW = {"bench": "throughput", "precision": "float32", "batch": 1024, "unroll": 1,
                   "devices": 1, "steps": 2000, "compile_s": 25.0, "run_s_median": 1.0,
                   "run_s_min": 1.0, "run_s_max": 1.0, "run_steps_per_s": 2048000,
                   "runs_per_s": 1024.0, "floor_run_steps_per_s": 20480000,
                   "engine_over_floor": 10.0}


def test_the_report_tables_the_law_floors_and_the_stretches(tmp_path, monkeypatch):
    row = {**_THROUGHPUT_ROW, "law_floor_ff_run_steps_per_s": 4096000,
           "engine_over_law_floor_ff": 2.0, "law_floor_ff_finite": True,
           "law_floor_tl_run_steps_per_s": 3072000, "engine_over_law_floor_tl": 1.5,
           "law_floor_tl_finite": False}
    stretch = {"bench": "stretch", "precision": "float64", "batch": 2048, "devices": 1,
               "start": 1.0, "end": 1.5, "steps": 500, "us_per_step": 1438.0,
               "ns_per_run_step": 702.1, "ns_per_run_step_min": 650.0,
               "ns_per_run_step_max": 810.5, "over_law_floor_ff": 1.9,
               "over_law_floor_tl": 2.21, "tilts": 0, "lift_offs": 2040, "ff_latches": 2041}
    # the TL law floor's end state was not finite: the stretch's ratio to it is marked
    floor = {"bench": "stretch_law_floor", "precision": "float64", "batch": 2048, "law": "tl",
             "steps": 2048, "ns_per_run_step": 317.0, "finite": False}
    # a two-device row with its one-device program timed in turns
    pair = {**_THROUGHPUT_ROW, "devices": 2, "batch": 4096, "over_one_device": 1.83,
            "one_device_run_steps_per_s": 1119000, "one_device_compile_s": 21.5,
            "one_device_same_results": True, "share_runs": 2048, "share_over_full": 1.1,
            "split_over_share": 1.66, "share_same_results": True}
    data = {("throughput_1dev", "throughput"): [row], ("stretches_f64", "stretch"): [stretch],
            ("stretches_f64", "stretch_law_floor"): [floor],
            ("throughput_2dev", "throughput"): [pair]}
    text = _render(data, tmp_path, monkeypatch)
    # the ratios by hand: 20.48 M / 4.096 M = 5.0, 20.48 M / 3.072 M = 6.67; the TL law's
    # end state was not finite, so its rate is marked
    assert ("| float32 | 1024 | 20,480,000 | 4,096,000 | 3,072,000 † | 2,048,000 | 5.0 | 6.7 "
            "| 2.0 | 1.5 |") in text
    # the stretch's rounds' median with their min-max, and its ratios to the law floors
    assert ("| float64 | 2048 | 1–1.5 | 1,438.0 | 702.1 (650.0–810.5) | 1.9 | 2.21 † | 0 | 2040 "
            "| 2041 |") in text
    assert ("float32, 4096 runs: 1.83× (one device 1,119,000 run-steps/s, compile 21.5 s; "
            "results equal bit for bit) ≈ 1.1× from the batch's size (one device at 2048 runs "
            "against 4096) and 1.66× from the split (its results equal to the first runs')"
            ) in text
    assert "ns per run-step: float64 TL tilt law 317.0." in text


def test_the_report_tables_the_device_counts_timed_in_turns(tmp_path, monkeypatch):
    runs = {"bench": "scaling_runs", "runs": 4000, "chunk": 4096, "wall_s": 9.0,
            "peak_rss_mib": 900, "runs_per_s": 444.4}
    devs = [{"bench": "scaling_devices", "devices": d, "runs": 4096, "wall_s": w,
             "wall_s_min": lo, "wall_s_max": hi, "runs_per_s": round(4096 / w, 1),
             "peak_rss_mib": 900, "rounds": 3, "over_1_devices": o}
            for d, w, lo, hi, o in ((1, 16.0, 15.0, 18.0, 1.0), (2, 9.0, 8.5, 9.9, 1.78))]
    text = _render({("scaling", "scaling_runs"): [runs], ("scaling", "scaling_devices"): devs},
                   tmp_path, monkeypatch)
    assert "called in turns (3 rounds" in text
    assert "the speed-up over 1 device(s)" in text
    assert "| 2 | 4096 | 9.0 (8.5–9.9) | 455.1 | 1.78 |" in text


def test_a_stretch_is_its_two_chunks_difference_within_each_round():
    # Two chunks of 10 runs, 100 and 300 steps, in three rounds; the machine runs 2× slower
    # in the third round. Steps 0-100 cost 1 µs a run-step and steps 100-300 cost 2 µs, times
    # the round's slowness: the short chunk takes 1e-3 s, the long one 1e-3 + 4e-3 s.
    import stretches

    speed = [1.0, 1.0, 2.0]
    short = [1e-3 * v for v in speed]
    long_ = [(1e-3 + 4e-3) * v for v in speed]
    got = stretches.stretch_ns([(100, short), (300, long_)], batch=10)
    # the first stretch from nothing: 1e-3 s / (100 * 10) = 1000 ns, 2000 in the slow round;
    # the second: 4e-3 s / (200 * 10) = 2000 ns, 4000 in the slow round
    assert got[0] == pytest.approx([1000.0, 1000.0, 2000.0], rel=1e-12)
    assert got[1] == pytest.approx([2000.0, 2000.0, 4000.0], rel=1e-12)
    # (timed one after the other, the long chunk's fast calls against the short one's slow
    # round would give 3e-3 s for the second stretch; within a round both see one speed)
    with pytest.raises(ValueError):  # rounds of unequal count are refused
        stretches.stretch_ns([(100, short), (300, long_[:2])], batch=10)
    # a law floor at 500 ns a run-step, 1000 in the slow round: the second stretch costs 4× it
    # in every round; its µs per step is 2000 ns × 10 runs = 20 µs
    law = [500.0, 500.0, 1000.0]
    costs = stretches.stretch_costs([(100, short), (300, long_)], 10, {"tl": law})
    assert [c["steps"] for c in costs] == [100, 200]
    assert costs[1]["us_per_step"] == pytest.approx(20.0)
    assert (costs[1]["ns_per_run_step_min"], costs[1]["ns_per_run_step_max"]) == (2000.0, 4000.0)
    assert costs[0]["over_law_floor_tl"] == pytest.approx(2.0)
    assert costs[1]["over_law_floor_tl"] == pytest.approx(4.0)


def test_the_one_device_program_in_turns_gives_the_speed_up_and_compares_the_results():
    import throughput

    out = {"err": np.array([0.1, np.nan]), "n": np.array([1, 2])}
    # per round, one device takes 2×, 1.5× and 2.2× the two devices' time: the median 2
    f = throughput.one_device_fields([1.0, 2.0, 1.0], [2.0, 3.0, 2.2], 1000, 20.0, out,
                                     {"err": np.array([0.1, np.nan]), "n": np.array([1, 2])})
    assert f["over_one_device"] == pytest.approx(2.0)
    assert f["one_device_run_steps_per_s"] == round(1000 / 2.2)  # the median 2.2 s
    assert f["one_device_same_results"] is True  # NaN where both have NaN is equal
    other = {"err": np.array([0.1, np.nan]), "n": np.array([1, 3])}
    assert throughput.one_device_fields([1.0], [2.0], 1, 0.0, out, other)[
        "one_device_same_results"] is False
    fewer = {"err": np.array([0.1, np.nan])}
    assert throughput.one_device_fields([1.0], [2.0], 1, 0.0, out, fewer)[
        "one_device_same_results"] is False
    # the share: one device runs the first 2 of 4 runs in 1 s, the whole batch in 2.2 s, the
    # two devices the whole batch in 1 s: the batch's size alone gives one device
    # (2 / 1) / (4 / 2.2) = 1.1x, and the split 2x the share's runs/s (a perfect split)
    out4 = {"err": np.array([0.1, np.nan, 0.3, 0.4]), "n": np.array([1, 2, 3, 4])}
    share = ([1.0], 3.0, {"err": np.array([0.1, np.nan])})
    f = throughput.one_device_fields([1.0], [2.2], 4, 0.0, out4, out4, share=share)
    assert f["share_runs"] == 2
    assert f["share_over_full"] == pytest.approx(1.1)
    assert f["split_over_share"] == pytest.approx(2.0)
    assert f["share_same_results"] is False  # the share lacks the "n" output
    # the share's results are the first two runs': equal; the last two's would not be
    for runs, same in ((slice(0, 2), True), (slice(2, 4), False)):
        share = ([1.0], 3.0, {k: v[runs] for k, v in out4.items()})
        assert throughput.one_device_fields([1.0], [2.2], 4, 0.0, out4, out4, share=share)[
            "share_same_results"] is same


def test_the_report_opens_with_its_verdicts_and_what_bounds_the_misses(tmp_path, monkeypatch):
    # A reader meets the targets' verdicts and the notes on them before the tables they come
    # from, and the session-by-session record is a link, not the report's tail.
    (tmp_path / "REPORT_NOTES.md").write_text("## What bounds each miss\n\nMARKER-NOTES\n")
    row = _THROUGHPUT_ROW
    text = _render({("throughput_1dev", "throughput"): [row]}, tmp_path, monkeypatch)
    at = [text.index(s) for s in ("## Machine", "## Targets of issue 5", "MARKER-NOTES",
                                  "## Throughput of the sweep engine", "[HISTORY.md](HISTORY.md)")]
    assert at == sorted(at)
    assert text.count("MARKER-NOTES") == 1
    # the floor target's verdict is computed from the throughput row: 10× against ≤ 3×
    # misses by 10 / 3 = 3.33×
    verdict = next(line for line in text.splitlines() if line.startswith("| engine ≤ 3×"))
    assert verdict.endswith("| missed by 3.33× (float32) |")


def test_the_report_names_the_trigonometry_and_the_sections_run_under_another(tmp_path,
                                                                            monkeypatch):
    # The machine lines record trig's choice (from session 34); a section whose line does not
    # was run under the library's functions, and a report mixing the two says which is which.
    import make_report

    lines = {"throughput_1dev": [{"bench": "machine", "cpu_model": "X", "trig": "by precision"}],
             "peers_f64": [{"bench": "machine", "cpu_model": "X"}]}
    monkeypatch.setattr(make_report, "load", lambda name: lines.get(name, []))
    text = _render({("throughput_1dev", "throughput"): [_THROUGHPUT_ROW]}, tmp_path,
                   monkeypatch)
    assert "- trigonometry (quadhybrid.trig): by precision\n" in text
    [line] = [x for x in text.splitlines() if "different trigonometry choices" in x]
    assert (f"by precision: throughput_1dev; {make_report.TRIG_UNRECORDED}: peers_f64 (a "
            "float32 program is the same under both") in line
    assert "different (or unrecorded) CPUs" not in text  # both on CPU X


def test_the_report_tables_the_trigonometry_choices(tmp_path, monkeypatch):
    # probe_trig.py's rows: the library's program and the polynomials' 1.6× faster, whose
    # speed-up, spread and comparison of results the table shows as given
    base = {"bench": "probe_trig", "precision": "float64", "batch": 2048, "steps": 2000,
            "rounds": 5, "program": "engine"}
    lib = dict(base, choice="library", compile_s=23.2, ns_per_run_step=850.0, ns_min=813.0,
               ns_max=905.0, speedup_over_library=1.0, speedup_min=1.0, speedup_max=1.0)
    poly = dict(base, choice="poly", compile_s=39.8, ns_per_run_step=541.0, ns_min=452.0,
                ns_max=585.0, speedup_over_library=1.613, speedup_min=1.459,
                speedup_max=1.797, same_transitions=False, max_err_diff=1.3e-15)
    text = _render({("throughput_1dev", "throughput"): [_THROUGHPUT_ROW],
                    ("trig_f64", "probe_trig"): [lib, poly]}, tmp_path, monkeypatch)
    assert "## The trigonometry's choice" in text
    assert "| float64 | 2048 | engine | library | 23.2 | 850 (813–905) | 1 (1) | — |" in text
    assert ("| float64 | 2048 | engine | poly | 39.8 | 541 (452–585) | 1.61 (1.46–1.8) | "
            "NO; 1.3e-15 |") in text


def test_the_report_tables_each_float32_runner_against_the_float64_solution(tmp_path,
                                                                             monkeypatch):
    def peers(runner, runs_per_s):
        return {"bench": "peers", "runner": runner, "precision": "float32", "runs": 64,
                "run_s_median": 1.0, "run_s_min": 0.9, "run_s_max": 1.1,
                "runs_per_s": runs_per_s, "run_steps_per_s": 128000}

    def truth(runner, beyond, dt_tr):
        return {"bench": "accuracy_f64", "runner": runner, "runs": 64, "tolerance": 1e-4,
                "same_sequence": 1.0, "runs_beyond_tol": beyond, "max_dt_transition": dt_tr,
                "max_derr": {"x": 1e-7, "z": 9e-4, "theta": 2e-6},
                "derr_run_quantiles": {"50": 5.6e-7, "99": 3.3e-6}}

    data = {("peers_f32", "peers"): [peers("engine", 64.0), peers("diffrax", 16.0)],
            ("peers_f32", "agreement"): [{"bench": "agreement", "runner": "diffrax",
                                          "ok": False, "same_sequence": 1.0, "tolerance": 1e-4,
                                          "max_derr": {"x": 0.0, "z": 9e-4, "theta": 0.0}}],
            ("peers_f32", "accuracy_f64"): [truth("engine", 1, 6e-3), truth("diffrax", 1, None)]}
    text = _render(data, tmp_path, monkeypatch)
    assert ("| engine | 64 | 100% | 1 (tol 0.0001) | 5.6e-07, 3.3e-06 | 1.0e-07, 9.0e-04, "
            "2.0e-06 | 6.0e-03 |") in text
    assert ("| diffrax | 64 | 100% | 1 (tol 0.0001) | 5.6e-07, 3.3e-06 | 1.0e-07, 9.0e-04, "
            "2.0e-06 | — |") in text
    # the engine's transitions 6 ms from the float64 solution's, diffrax's not compared (None):
    # not as accurate by that measure, so no verdict
    row = next(line for line in text.splitlines() if "ahead of diffrax (float32" in line)
    assert row.endswith("| not settled: the engine is less accurate than diffrax against the "
                        "float64 solution |"), row
    # as accurate as diffrax by every measure: 64 / 16 = 4× counts at matched accuracy
    data[("peers_f32", "accuracy_f64")][0]["max_dt_transition"] = None
    text = _render(data, tmp_path, monkeypatch)
    row = next(line for line in text.splitlines() if "ahead of diffrax (float32" in line)
    assert row.endswith("| met |") and "4.0×" in row, row


def test_compare_counts_the_runs_that_differ_from_the_reference():
    # 6 runs against a reference: run 0 the same; run 1 a z error 2e-4 apart (> tol 1e-4);
    # run 2 another mode sequence; run 3 NaN on the peer's side only (a diverged run: not
    # "within tolerance" because NaN compares false); run 4 NaN on both sides and the same
    # status (equal); run 5 another status. By hand: runs 1, 2, 3 and 5 differ.
    import peer_numpy

    seq = ((0, 1), (1, 2))
    ref = {"seq": [seq] * 6, "t": [[0.01, 1.1]] * 6, "status": np.array([0, 0, 0, 0, 5, 0]),
           "err_max": np.array([[1e-3, 2e-3, 3e-3]] * 4 + [[np.nan] * 3, [1e-3, 2e-3, 3e-3]])}
    peer = {"seq": [seq, seq, ((0, 1),), seq, seq, seq], "t": [[0.01, 1.1]] * 6,
            "status": np.array([0, 0, 0, 0, 5, 1]),
            "err_max": np.array([[1e-3, 2e-3, 3e-3], [1e-3, 2.2e-3, 3e-3], [1e-3, 2e-3, 3e-3],
                                 [np.nan] * 3, [np.nan] * 3, [1e-3, 2e-3, 3e-3]])}
    a = peer_numpy.compare(ref, peer, tol=1e-4)
    assert a["runs_beyond_tol"] == 4 and a["same_status"] is False
    assert a["same_sequence"] == 5 / 6
    # per-run largest Δ: 0, 2e-4, 0, NaN, 0, 0 -> a NaN quantile (a diverged run shows)
    assert np.isnan(a["derr_run_quantiles"]["50"])
    peer["err_max"][3] = ref["err_max"][3]
    a = peer_numpy.compare(ref, peer, tol=1e-4)
    assert a["runs_beyond_tol"] == 3
    assert a["derr_run_quantiles"]["50"] == 0.0
    assert a["derr_run_quantiles"]["99"] == pytest.approx(0.95 * 2e-4)  # numpy's linear rule


def test_agreement_fails_on_a_nan_or_another_status_wherever_it_falls():
    # The ratio to a peer is printed as agreeing only if every run's sequence and status are
    # the engine's and every tube error is within tol. Python's max skips a NaN that is not
    # first (max([1e-9, nan]) is 1e-9): a NaN in z or θ on one side must still fail.
    import make_report
    import peer_numpy

    ok = {"runs": 4, "same_sequence": 1.0, "same_status": True,
          "max_derr": {"x": 1e-9, "z": 2e-9, "theta": 0.0}}
    assert peer_numpy.agrees(ok, 1e-6)
    for bad in ({"max_derr": {"x": 1e-9, "z": float("nan"), "theta": 0.0}},
                {"max_derr": {"x": 1e-9, "z": 0.0, "theta": float("nan")}},
                {"max_derr": {"x": 2e-6, "z": 0.0, "theta": 0.0}},
                {"same_status": False}, {"same_sequence": 0.75}):
        assert not peer_numpy.agrees({**ok, **bad}, 1e-6), bad
    # as accurate against the float64 solution: a NaN Δ on the engine's side is never as
    # accurate; a transition time not compared (None) counts against the engine either side
    row = {**ok, "runs_beyond_tol": 0, "derr_run_quantiles": {"50": 1e-9, "99": 2e-9},
           "max_dt_transition": 1e-6}
    assert make_report.as_accurate(row, row)
    nan_z = {**row, "max_derr": {"x": 1e-9, "z": float("nan"), "theta": 0.0}}
    assert not make_report.as_accurate(nan_z, row)
    assert not make_report.as_accurate(row, nan_z)  # nor on the peer's: no verdict either way
    assert not make_report.as_accurate({**row, "max_dt_transition": None}, row)
    assert not make_report.as_accurate(row, {**row, "max_dt_transition": None})
    none = {**row, "max_dt_transition": None}
    assert make_report.as_accurate(none, none)  # compared on neither side: equal


def test_the_scipy_reference_takes_the_guard_tolerance_of_the_precision_it_checks():
    # The take-off's F_τ − 64 eps m g ℓ rises like c t³ from t = 0 (θ* starts with a C⁴ ramp),
    # so the first foot lifts at t = (64 eps m g ℓ / c)^(1/3): float32's tolerance moves it by
    # (eps32 / eps64)^(1/3) = 2^(29/3) ≈ 813 against float64's. The cubic holds near t = 0
    # only (F_τ grows faster than t³ by 11 ms: the ramp's next terms), so 10 % of slack.
    import peer_numpy

    n = 20  # 20 ms at dt = 1 ms: past both lift-offs
    inp = {"lam_x": np.array([0.5]), "lam_z": np.array([0.5]), "lam_h": np.array([8.0]),
           "beta": np.array([1.0]), "noise": np.zeros((1, n))}
    t = {}
    for name, eps in (("f64", None), ("f32", float(np.finfo(np.float32).eps))):
        ref = peer_numpy.run_scipy(inp, 1e-3, n, guard_eps=eps)
        assert tuple(ref["seq"][0][:1]) == ((0, 1),), ref["seq"]  # LL -> TL
        t[name] = ref["t"][0][0]
    # each lift-off inside the 20 ms horizon, float64's within the first 1 ms step
    assert 0 < t["f64"] < 1e-3 and t["f32"] < n * 1e-3
    assert t["f32"] / t["f64"] == pytest.approx(2 ** (29 / 3), rel=0.1)


def test_the_numpy_ports_ll_rules_are_the_engines():
    # peer_numpy re-implements the guards: on landed states under random rotor forces (both
    # signs of F1 − F2, some above the weight) its three LL surfaces and its instant rules
    # (target and status: lift-off, LL -> TL, tipping onto P1) must be the engine's, the same
    # arithmetic in float64 (1e-12 N, N m: a few roundings of O(10) terms).
    import peer_numpy
    from quadhybrid import integrate

    P64 = paper_params(jnp.float64)
    rng = np.random.default_rng(0)
    n = 400
    u = rng.uniform(0.0, 9.0, (n, 2))
    xi = np.zeros((n, 6))
    xi[:, 2] = 1.0 + float(P64.vehicle.ell) * np.sin(float(P64.vehicle.gamma))
    P = peer_numpy.Params(1.0, 1.0, 10.0, 1.0)
    mode = np.zeros(n, int)
    want_s = np.asarray(jax.vmap(lambda x, uu: integrate._surfaces(0, x, uu, P64))(
        jnp.asarray(xi), jnp.asarray(u)))
    want_t, want_st = (np.asarray(a) for a in jax.vmap(
        lambda x, uu: integrate._instant(0, x, uu, P64))(jnp.asarray(xi), jnp.asarray(u)))
    got_s = peer_numpy._surfaces(mode, xi.T, u.T, P).T
    got_t, got_st = peer_numpy._instant(mode, xi.T, u.T, P)
    np.testing.assert_allclose(got_s, want_s, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got_t, want_t)
    np.testing.assert_array_equal(got_st, want_st)
    # the draw reaches every LL outcome: stays, lifts off, tips onto P2 and onto P1
    assert set(want_t) == {0, 1, 2} and {0, 2} <= set(want_st)


def test_the_numpy_port_takes_the_engines_event_iterations_and_slope():
    # peer_numpy's loc="engine" copies the engine's event search; its iteration count is a
    # constant of its own, so a change of the engine's default must show here.
    import peer_numpy

    from quadhybrid.integrate import DIFF_FRACTION, SimConfig

    assert peer_numpy.ENGINE_EVENT_ITERS == SimConfig._field_defaults["event_iters"]
    # and the share of the final bracket its Newton slope's difference quotient spans
    assert peer_numpy.ENGINE_DIFF_FRACTION == DIFF_FRACTION


def test_runners_in_turns_share_each_rounds_machine_speed(monkeypatch):
    # A machine that slows down 3× after the first round: timed one after the other, the
    # engine (3 fast calls) against numpy (3 slow ones) would read 3× too fast; in turns each
    # round's two calls see the same speed, so every round's ratio is the true one, 10.
    import make_report

    clock = [0.0]
    order = []

    def runner(name, cost):
        def call():
            order.append(name)
            slow = 3.0 if len(order) > 4 else 1.0  # rounds after warm-up and the first
            clock[0] += cost * slow
            return name
        return call

    monkeypatch.setattr(_common.time, "perf_counter", lambda: clock[0])
    got = _common.in_turns({"engine": runner("engine", 1.0), "numpy": runner("numpy", 10.0)},
                           repeats=3, warmup=1)
    # one untimed round, then three rounds, each starting one name later than the last
    assert order == ["engine", "numpy", "engine", "numpy", "numpy", "engine", "engine", "numpy"]
    assert got["engine"] == ([1.0, 3.0, 3.0], "engine")
    assert got["numpy"] == ([10.0, 30.0, 30.0], "numpy")
    r = _common.paired_ratios(got["engine"][0], 64, got["numpy"][0], 64)
    assert r == pytest.approx([10.0, 10.0, 10.0], rel=1e-15)
    # runs/s scale the ratio: 64 engine runs against 16 diffrax runs in the same time is 4×
    assert _common.paired_ratios([2.0], 64, [2.0], 16) == [4.0]
    with pytest.raises(ValueError, match="2 rounds against 1"):
        _common.paired_ratios([1.0, 1.0], 1, [1.0], 1)
    # the report takes the paired median where the row has it, else the runs/s ratio
    rows = [{"runner": "engine", "runs_per_s": 64.0},
            {"runner": "numpy", "runs_per_s": 3.2, "speedup_paired_median": 10.0}]
    assert make_report.speedup(rows, "numpy") == 10.0
    del rows[1]["speedup_paired_median"]
    assert make_report.speedup(rows, "numpy") == 20.0  # 64 / 3.2


def test_the_report_verdicts_follow_the_targets_of_issue_5():
    # Synthetic JSON lines; each expected verdict is the issue's target worked by hand.
    import make_report

    def peers(runner, runs_per_s, runs=64, dev=1):
        return {"bench": "peers", "runner": runner, "runs_per_s": runs_per_s, "runs": runs,
                "devices": dev}

    def agreement(runner, ok=True):
        return {"bench": "agreement", "runner": runner, "ok": ok}

    def tp(prec, batch, rate, compile_s, floor=None):
        return {"bench": "throughput", "precision": prec, "batch": batch,
                "run_steps_per_s": rate, "runs_per_s": rate / 2000, "compile_s": compile_s,
                "engine_over_floor": floor}

    data = {
        "peers_f64": [peers("engine", 299.0, 1024), peers("scipy", 0.1, 2),
                      peers("numpy", 88.0, 1024), peers("diffrax", 93.4), agreement("scipy"),
                      agreement("numpy"), agreement("diffrax")],
        "peers_f32": [peers("engine", 360.0, 1024), peers("diffrax", 100.0),
                      agreement("diffrax", ok=False)],
        "peers2_f32": [peers("engine", 740.0, 2048, 2), peers("numpy", 100.0, 2048),
                       agreement("numpy")],
        "peers2_f64": [peers("engine", 600.0, 2048, 2), peers("numpy", 100.0, 2048),
                       agreement("numpy")],
        "throughput_1dev": [tp("float32", 256, 1.4e6, 18.0, floor=16.0),
                            tp("float32", 1024, 1.8e6, 19.0, floor=11.5),
                            tp("float64", 1024, 1.2e6, 19.5, floor=2.5)],
        "throughput_2dev": [tp("float32", 4096, 4e6, 25.0), tp("float32", 1024, 3.8e6, 22.0)],
        "scaling_1m": [{"bench": "scaling_runs", "runs": 1_000_000, "peak_rss_mib": 1600},
                       {"bench": "scaling_prediction", "runs": 1_000_000, "wall_s": 560.0,
                        "fixed_s": 15.0, "ratio": 1.3}],
    }

    def get(name, bench):
        return [r for r in data.get(name, []) if r["bench"] == bench]

    def verdicts():
        return [v for _, _, v in make_report.targets(get)]

    assert verdicts() == [
        "met",                                        # 299 / 0.1 = 2990 ≥ 1000
        "missed by 1.35×",                            # 740 / 100 = 7.4; 10 / 7.4 = 1.351
        "met",                                        # 600 / 100 = 6.0 ≥ 5
        "met",                                        # float64 diffrax 299 / 93.4 = 3.2 > 1
        "not settled: diffrax's metrics differ from the engine's beyond the tolerance "
        "(the notes say why)",                        # float32 agreement failed
        # each precision apart: float32's median(16, 11.5) = 13.75, / 3 = 4.583; float64's
        # 2.5 ≤ 3 (a median over both, 11.5, would miss by 3.83×)
        "missed by 4.58× (float32), met (float64)",
        "missed by 7.5×",                             # best float32 rate: 30 M / 4 M
        "not measured",                               # no float64 two-device rows
        # 245 chunks of 4096 at 4e6 / 2000 = 2000 runs/s: 15 + 501.76 s, and 560 s is
        # 1.08 of it (within ±20 %); 1600 MiB < 2 GiB
        "met",
        "missed by 1.25× (the slowest; 3 of 5 under 20 s)"]  # 25 / 20; 18, 19, 19.5 pass
    # The scipy loop's own-work bound qualifies the pass: its 2 runs spent 1.6 s of solve_ivp's
    # own work (inside it, less the callbacks), a rate of 1.25 runs/s, so the engine's 299 runs/s
    # is 239.2× that bound, against 2990× the loop.
    data["peers_f64"][1]["solve_ivp_own_s"] = 1.6
    assert verdicts()[0] == ("met against this loop, not against every one: with its own code "
                             "free, solve_ivp's work alone would put it at 239×")
    data["peers_f64"][1]["solve_ivp_own_s"] = 7.0  # 299 × 7 / 2 = 1046.5× ≥ 1000: a plain pass
    assert verdicts()[0] == "met"
    # A float32 peer that differs from the engine is judged against the float64 solution: a
    # speed-up counts where the engine is at least as accurate there by every measure (runs
    # that differ, the per-run Δ's median, 99th percentile and largest, the transition
    # times), on the same runs; else, or on other runs, or without the measures, no verdict.
    def truth(runner, beyond, d, runs=64, q50=1e-6, q99=1e-5, dt_tr=2e-3):
        return {"bench": "accuracy_f64", "runner": runner, "runs": runs, "tolerance": 1e-4,
                "runs_beyond_tol": beyond, "max_derr": {"x": d / 2, "z": d, "theta": 0.0},
                "derr_run_quantiles": {"50": q50, "99": q99}, "max_dt_transition": dt_tr}

    data["peers_f32"] += [truth("engine", 1, 8e-4), truth("diffrax", 2, 9e-4)]
    assert verdicts()[4] == "met"                    # 360 / 100 = 3.6 > 1, engine 1 ≤ 2 runs
    less = "not settled: the engine is less accurate than diffrax against the float64 solution"
    for worse in (dict(beyond=3), dict(d=9.5e-4), dict(q50=2e-6), dict(q99=2e-5),
                  dict(dt_tr=3e-3)):  # worse by one measure alone: no verdict
        data["peers_f32"][-2] = truth("engine", **{"beyond": 1, "d": 8e-4, **worse})
        assert verdicts()[4] == less, worse
    data["peers_f32"][-2] = {k: v for k, v in truth("engine", 1, 8e-4).items()
                             if k != "derr_run_quantiles"}  # a row without the quantiles
    assert verdicts()[4] == less
    data["peers_f32"][-2] = truth("engine", 0, 1e-6, runs=1024)  # not diffrax's runs
    assert verdicts()[4].startswith("not settled: diffrax's metrics differ")
    # A ratio just under its target is a miss, not rounded into a pass: 996 / 100 = 9.96.
    data["peers2_f32"][0]["runs_per_s"] = 996.0
    assert verdicts()[1] == "missed by 1×"
    # A peer without a recorded agreement check gets no verdict.
    data["peers2_f64"] = data["peers2_f64"][:2]
    assert verdicts()[2] == "not settled: the agreement check is not recorded"
    # The time check fails outside ±20 %: 700 s is 1.35 of the 516.8 s predicted ...
    data["scaling_1m"][1]["wall_s"] = 700.0
    assert verdicts()[8] == "missed: time"
    # ... and, without the throughput's rate, is not measured rather than missed.
    data["throughput_2dev"] = [tp("float32", 1024, 3.8e6, 19.0)]
    assert verdicts()[8] == "not measured: time"
    # With the sweep's rate timed just before and just after it, those predict it instead:
    # 245 chunks of 4096 runs at 3000 runs/s (334.5 s) and at 1500 runs/s (669.0 s), 15 s
    # fixed; their mean 516.8 s is the time at the harmonic mean of the rates, 2000 runs/s.
    # 700 s is 1.35 of it: missed; 560 s is 1.08: met, whatever the throughput table says.
    data["throughput_1m_before"] = [tp("float32", 4096, 6e6, 25.0)]
    data["throughput_1m_after"] = [tp("float32", 4096, 3e6, 25.0)]
    m = make_report.million_prediction(data["scaling_1m"][1], get)
    assert m["rates"] == (3000.0, 1500.0)
    assert m["pred"] == pytest.approx(15 + 1003520 / 2000, abs=0.05)
    assert verdicts()[8] == "missed: time"
    data["scaling_1m"][1]["wall_s"] = 560.0
    assert verdicts()[8] == "met"
    del data["throughput_1m_before"], data["throughput_1m_after"]
    # The compile target is strict: exactly 20 s is not under 20 s.
    data["throughput_2dev"] = [tp("float32", 1024, 3.8e6, 20.0)]
    assert verdicts()[9] == "missed by 1× (the slowest; 3 of 4 under 20 s)"
    # both precisions within 3× of the floor: one "met"
    data["throughput_1dev"][:2] = [tp("float32", 256, 1.4e6, 18.0, floor=2.9)]
    assert verdicts()[5] == "met"


def test_the_report_says_when_each_benchmark_wrote_its_lines(tmp_path, monkeypatch):
    # A section rerun on its own (`--only`) shows by its file's time: two files stamped
    # 2026-12-17 18:35 and 21:05 UTC (1797532500 and 1797541500 s since the epoch, worked from
    # 2026-12-17 00:00 UTC = 1797465600 s), one on the next day, one benchmark never run.
    import make_report

    monkeypatch.setattr(make_report, "RESULTS", str(tmp_path))
    for name, t in (("a", 1797465600 + 18 * 3600 + 35 * 60),
                    ("b", 1797465600 + 21 * 3600 + 5 * 60), ("c", 1797465600 + 86400 + 60)):
        p = tmp_path / f"{name}.jsonl"
        p.write_text("{}\n")
        os.utime(p, (t, t))
    assert make_report.written_line(["b", "a", "missing", "c"]) == (
        "- each benchmark's JSON lines written (UTC, at its end): 2026-12-17: b 21:05, a 18:35; "
        "2026-12-18: c 00:01")


def test_the_option_sets_parse_to_the_types_xlas_option_parser_takes():
    # compare_flags passes each SET to Lowered.compile(compiler_options=...), whose parser
    # wants a bool for a bool option, an int for an int one and the enum's name as a string;
    # "-" is the baseline (no options), and a malformed item is refused by name.
    import compare_flags

    assert compare_flags.parse_set("-") == {}
    assert compare_flags.parse_set(
        "xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_RUNTIME, xla_cpu_use_fusion_emitters=False,"
        "xla_cpu_parallel_codegen_split_count=4") == {
            "xla_cpu_opt_preset": "CPU_OPT_PRESET_FAST_RUNTIME",
            "xla_cpu_use_fusion_emitters": False,
            "xla_cpu_parallel_codegen_split_count": 4}
    for bad in ("xla_cpu_opt_preset", "opt_preset=FAST", "--xla_cpu_ftz=true"):
        with pytest.raises(SystemExit, match=re.escape(repr(bad))):
            compare_flags.parse_set(bad)


def test_compare_revisions_refuses_a_bad_config_before_it_exports(tmp_path):
    # A missing or invalid --config, one it cannot time (quasi-random sampling), or one given
    # with the precision or end time it fixes (abbreviated too), is an error that names it,
    # before any revision is traced.
    import subprocess

    repo = REPO
    script = os.path.join(repo, "benchmarks", "compare_revisions.py")
    good = os.path.join(repo, "sweeps", "landing_ground_height.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nmaneuver = "takeoff"\nruns = 4\nbogus = 1\n')
    sobol = tmp_path / "sobol.toml"
    with open(good, encoding="utf-8") as f:
        sobol.write_text(f.read().replace("worst = 2", 'worst = 2\nsampling = "sobol"'),
                         encoding="utf-8")
    cases = ((["--config", str(tmp_path / "none.toml")], "none.toml"),
             (["--config", str(bad)], "bogus"),
             (["--config", str(sobol)], "sobol"),
             (["--config", good, "--precision", "float64"], "--precision"),
             (["--config", good, "--prec", "float64"], "--prec"))
    env = dict(os.environ, PYTHONPATH=repo)  # the checkout's quadhybrid, installed or not
    for extra, named in cases:
        r = subprocess.run([sys.executable, script, "HEAD", ".", *extra], capture_output=True,
                           text=True, timeout=120, env=env)
        assert r.returncode != 0 and named in r.stderr, (extra, r.stderr)
        assert '"bench": "revision"' not in r.stdout


def test_profile_step_refuses_a_trace_start_outside_the_call():
    import subprocess

    repo = REPO
    script = os.path.join(repo, "benchmarks", "profile_step.py")
    for share in ("1.5", "-0.1", "nan"):
        r = subprocess.run([sys.executable, script, "--from-share", share], capture_output=True,
                           text=True, timeout=120, env=dict(os.environ, PYTHONPATH=repo))
        assert r.returncode != 0 and f"got {share}" in r.stderr, r.stderr
        assert '"bench"' not in r.stdout


def test_throughput_refuses_device_counts_it_cannot_compare():
    import subprocess

    script = os.path.join(REPO, "benchmarks", "throughput.py")
    for args, said in ((["--devices", "2", "--also-devices", "2"], "got [2]"),
                       (["--devices", "4", "--also-devices", "1"], "got [1]"),
                       (["--devices", "1", "--one-device-too"], "got --devices 1")):
        r = subprocess.run([sys.executable, script, *args], capture_output=True, text=True,
                           timeout=120, env=dict(os.environ, PYTHONPATH=REPO))
        assert r.returncode != 0 and said in r.stderr, r.stderr
        assert '"bench"' not in r.stdout  # refused before the machine line


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="checks the refusal on a CPU")
def test_throughput_refuses_to_time_the_gpu_section_on_a_cpu():
    import subprocess

    r = subprocess.run([sys.executable, os.path.join(REPO, "benchmarks", "throughput.py"),
                        "--require-gpu", "--batches", "8"], capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, PYTHONPATH=REPO))
    assert r.returncode != 0 and "backend here is 'cpu'" in r.stderr, r.stderr
    assert '"bench"' not in r.stdout  # not even the machine line: nothing to mistake for rows


def test_the_report_tables_the_gpu_rows_under_their_device(tmp_path, monkeypatch):
    # without rows: the section says how to measure it
    assert "--gpu --only throughput_gpu` on a machine with one" in _render({}, tmp_path,
                                                                            monkeypatch)
    machine = {"bench": "machine", "device_kind": "NVIDIA H100 80GB HBM3", "platform": "gpu",
               "jax": "0.11.2", "python": "3.12.3", "cpu": "x86_64", "cpu_count": 16,
               "trig": "by precision"}
    row = {**_THROUGHPUT_ROW, "batch": 65536, "compile_s": 61.2, "run_s_median": 0.5,
           "run_s_min": 0.45, "run_s_max": 0.6, "run_steps_per_s": 262144000,
           "runs_per_s": 131072.0, "floor_run_steps_per_s": 1310720000,
           "engine_over_floor": 5.2}
    text = _render({("throughput_gpu", "machine"): [machine],
                    ("throughput_gpu", "throughput"): [row]}, tmp_path, monkeypatch)
    gpu = text[text.index("## On a GPU"):]
    assert "on NVIDIA H100 80GB HBM3 (gpu; JAX 0.11.2" in gpu
    assert ("| float32 | 65536 | 61.2 | 0.5 (0.45–0.6) | 262,144,000 | 131072.0 | 1310720000 "
            "| 5.2 |") in gpu
    # and not among the CPU's throughput rows
    assert "| float32 | 65536 | 1 |" not in text[:text.index("## On a GPU")]


@pytest.mark.parametrize("script, args, said", [
    ("probe_subset.py", ["--rounds", "0"], "got [1, 2, 4], 4096, 0, 3"),
    ("probe_subset.py", ["--process-devices", "1", "-2"], "got [1, -2]"),
    ("probe_trig.py", ["--batch", "0"], "--batch 0"),
    ("probe_trig.py", ["--t-final", "nan"], "--t-final nan"),
    ("probe_trig.py", ["--choices", "poly", "poly"], "names one twice"),
])
def test_the_probes_refuse_bad_counts_before_any_result(script, args, said):
    import subprocess

    r = subprocess.run([sys.executable, os.path.join(REPO, "benchmarks", script), *args],
                       capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=REPO))
    assert r.returncode != 0 and said in r.stderr, r.stderr
    assert '"bench"' not in r.stdout

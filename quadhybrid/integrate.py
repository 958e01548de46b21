"""Event-accurate fixed-step integration of the hybrid automaton.

Scheme (one step of length dt from t_k = k dt):

1. *Sample.* The controller's discrete state is updated and its output computed (every step for
   the continuous law; every `hold` steps with zero-order hold).
2. *Settle.* If a guard holds at t_k (a controller switch can make one hold), jumps are taken at
   that instant, each followed by the new mode's guards, up to `max_jumps` (then JUMP_CAP).
3. *Flow.* One classical RK4 step in the current mode; the controller is evaluated at every stage.
4. *Events.* If at the end of the step some guard surface of the mode has been crossed, the
   crossing is localised: Illinois (bracketing regula falsi) iterations on the RK4 dense output
   ξ(τ) = RK4(ξ_k, τ), then one Newton step written in differentiable form, so the event time
   carries its derivative with respect to the parameters (implicit function theorem). The reset
   is applied there, jumps are settled, and the rest of the step is integrated in the new mode;
   up to `max_events` events per step (then EVENT_CAP).

Steps 2 and 4 are expensive and rare. They run under a *batch-level* `lax.cond` (the predicate
is "any run of the batch needs it"), so a batch pays for them only on the steps where some run
crosses a guard, and inside the branch only the runs that cross are computed: they are
gathered into groups of `settle_group` / `event_group` rows, each group vmapped, and
scattered back (`_on_runs`), and an event round that no run of a group needs is skipped
(`_event_steps`). (A `lax.cond` with a batched predicate would become a select and cost
every run both branches every step; computing the whole batch on such a step cost the
take-off sweep a third of its time, its lift-offs falling on a tenth of the steps, a few
runs each, and its one event step, where every run tilts at once, ran a third round of
localisation that none needed.)

A law is evaluated at the sample, at the four RK4 stages and at the step's end (for the
guards there). Where the controller's output does not read F̂_Z (`Controller.
output_reads_force`: the take-off's and the landing's laws read the state), the sample's
output is the previous step's end point's (the same law at the same time and state, unless
the update changed what the output reads, `Controller.output_state`, or the step ended in an
event), and the first stage's is the sample's (unless a jump at the sample moved the state):
the law runs four times a step instead of six, with the bits of evaluating it afresh (without
FMA contraction, as the CLI compiles; `SimConfig.carry_output`).

The controller's laws get the same treatment (`by_law`): a hybrid controller's output selects
among its phases' laws, and the main path evaluates, law by law under batch-level conditions,
only the laws some run of the batch is in: one law on most steps, where the whole batch is in
the same phase (the take-off's three laws, all evaluated per run, were half the step's cost).
The flow of the main path goes mode by mode the same way (`_by_mode`: TL's flow costs six times
FF's), as do the projection onto the contact, the guard surfaces at the step's end and the
guard screen below; the monitor's reading is taken in the flow's law branch, where its
reference is the first stage's. The every-step guard check is screened: it leaves out the
accelerations, which decide only at the ground's rounding scale, and runs the full check only
on the steps where some run is there. The sensor's randomness is drawn `DRAW_BLOCK` samples at
a time per run (`draw_batch`: knowing the batch, a noise source that no run uses is not drawn),
and the controller's update goes through its `update_batch` (the take-off's anchors and the
landing's touchdown record, most of an update's cost, computed only on the steps where some run
switches).

Guard surfaces used for localisation, per mode (the event when a value becomes >= 0):
  LL: F_Z (-> FF), F_τ (-> TL), the torque about P1 (tipping onto P1, not modelled: the run
      ends with MIRROR_CONTACT);
  TL: F_Z (-> FF), −θ (-> LL: the other foot touches down), θ − (π/2 − γ) (overturn);
  FF: −(height of the lowest foot) (-> LL if |θ| <= level_tol, TL if θ > 0, else the mirror
      contact on P1, which is not modelled and ends the run with MIRROR_CONTACT).
The ground is never passed through: a contact is an impact whatever the sign of F_Z; with
F_Z >= 0 the next guard check lifts off at once (a touch-and-go, recorded like any transition).
Guard priority at one instant (MODEL_NOTES): from LL, FF before TL; from TL, FF before LL; from
FF, LL before TL. A guard is evaluated with the input of the mode being left.

Why not diffrax: its event handling under `vmap` stops or localises every run at the pace of
the slowest, and a hybrid restart loop re-enters `diffeqsolve` per event; the batch-level
`lax.cond` above, a fixed step count and no trajectory storage are what make a sweep fast.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from . import model, trig
from .model import (FF, LL, TL, flow_ff, foot_heights, force_z, ll_state, theta_max,
                    tl_accelerations, tl_state, to_com, torque_contact)
from .model import flow_fused as flow
from .model import reset_fused as reset
from .params import Params
from .signals import Controller, PerfectSensor

__all__ = [
    "Status", "STATUS_NAMES", "SimConfig", "Transitions", "Trajectory", "RunState",
    "simulate", "simulate_batch", "make_config",
]


class Status:
    """Per-run status codes (diffrax-style `RESULTS`): a run never raises inside a batch."""

    FINISHED = 0        #: reached t_final
    OVERTURNED = 1      #: θ reached π/2 − γ in TL (the edge of D(TL))
    MIRROR_CONTACT = 2  #: on P1 alone (not modelled): landed at θ < −level_tol, or tipped from LL
    JUMP_CAP = 3        #: guards kept firing at one instant beyond max_jumps
    EVENT_CAP = 4       #: more than max_events localised events within one step
    NONFINITE = 5       #: the state became NaN or inf; the last finite state is kept


STATUS_NAMES = ("finished", "overturned", "mirror_contact", "jump_cap", "event_cap", "nonfinite")


class SimConfig(NamedTuple):
    """Static configuration (hashable; a change recompiles). Times in s."""

    dt: float
    n_steps: int
    max_transitions: int = 16   #: transitions kept per run (later ones are counted, not kept)
    max_jumps: int = 6          #: jumps at one instant before JUMP_CAP
    max_events: int = 3         #: localised events per step before EVENT_CAP
    event_iters: int = 12       #: safeguarded Illinois iterations before the final Newton step
    hold: int = 1               #: controller sample period in steps
    zoh: bool = False           #: hold u between samples (else evaluate the law at each stage)
    save: bool = True           #: keep the trajectory
    unroll: int = 1             #: lax.scan unroll factor (a benchmark knob; 1 is fastest here)
    settle_group: int = 16      #: runs gathered per group for the jumps at a step's start
    event_group: int = 128      #: runs gathered per group for event localisation
    carry_output: bool = True   #: take a sample's output from the previous step's end point
                                #: where the controller allows it (`_run`); False evaluates the
                                #: law afresh at every sample (the same bits, FMA contraction off)


def make_config(t_final: float, dt: float, **kw) -> SimConfig:
    """A `SimConfig` for t in [0, t_final] with step dt (t_final rounded to a whole step)."""
    if not (dt > 0 and t_final > 0):
        raise ValueError(f"dt and t_final must be > 0, got dt={dt!r}, t_final={t_final!r}")
    n = int(round(t_final / dt))
    if n < 1:
        raise ValueError(f"t_final={t_final!r} is shorter than one step dt={dt!r}")
    return SimConfig(dt=float(dt), n_steps=n, **kw)


class Transitions(NamedTuple):
    """The first `max_transitions` mode transitions: time [s], from, to; `count` counts all."""

    t: jax.Array
    q_from: jax.Array
    q_to: jax.Array
    count: jax.Array


class RunState(NamedTuple):
    """One run's state between steps (the scan carry, per run)."""

    mode: jax.Array      # () int32, the true mode
    xi: jax.Array        # (6,) in the mode's coordinates
    u: jax.Array         # (2,) the input applied since the last sample [N]
    cstate: Any          # the controller's state
    status: jax.Array    # () int32, a Status code
    t_stop: jax.Array    # () time the status was set [s]
    transitions: Transitions


class Trajectory(NamedTuple):
    """A simulated run. Per-sample arrays have n_steps + 1 rows (t = k dt, k = 0..n_steps),
    holding the state at the start of each step after the jumps of that instant.

    t (n+1,) [s]; mode (n+1,) int32; xi (n+1, 6) mode coordinates; x_com (n+1, 6) centre of mass
    (x, ẋ, z, ż, θ, θ̇); u (n+1, 2) applied rotor forces [N]; status () Status code; t_stop () [s];
    cstate: the controller state per sample (a PyTree, leading axis n+1); transitions; final:
    the final RunState.
    """

    t: jax.Array
    mode: jax.Array
    xi: jax.Array
    x_com: jax.Array
    u: jax.Array
    cstate: Any
    status: jax.Array
    t_stop: jax.Array
    transitions: Transitions
    final: RunState


class _Ctx(NamedTuple):
    """What a run's step functions read: parameters, controller, sensor, this sample's draw."""

    params: Params
    controller: Any
    sensor: Any
    draw: Any  # the sample's randomness (see DRAW_BLOCK)


# --- Controller and sensor evaluation ------------------------------------------------------

def _clip(u, params):
    v = params.vehicle
    return jnp.clip(u, v.f_min, v.f_max)


# The functions the engine calls at many sites (every RK4 stage, every law branch, every mode)
# are jitted, so that JAX traces each once per signature and the calls share it; XLA inlines
# the calls before it optimises, so the runs' results are the same bits (its fusion may differ
# by a few kernels) and only tracing is shorter (by a third or more, benchmarks/HISTORY.md).
# trig.jit, not jax.jit: a trace is kept per trigonometry choice (trig.use_library).

@trig.jit
def _sense(ctx, t, mode, xi, u_prev):
    return ctx.sensor(ctx.draw, t, mode, xi, u_prev, ctx.params)


def _laws(controller) -> int:
    """How many laws the controller's output selects among (signals.Controller.laws)."""
    return int(getattr(type(controller), "laws", 1))


@trig.jit(static_argnames="law")
def _control(ctx, t, md, meas, cstate, law=None):
    """The controller's output, clipped; law (a static int) evaluates that law alone."""
    c = ctx.controller
    u = c.output(t, md, meas, cstate, ctx.params) if law is None else c.output(
        t, md, meas, cstate, ctx.params, law=law)
    return _clip(u, ctx.params)


def _output(ctx, t, mode, xi, u_prev, cstate, law=None):
    md, meas = _sense(ctx, t, mode, xi, u_prev)
    return _control(ctx, t, md, meas, cstate, law)


def _sample(ctx, t, mode, xi, u_prev, cstate):
    """Controller update then output at a sample instant: (u, cstate)."""
    md, meas = _sense(ctx, t, mode, xi, u_prev)
    cstate = ctx.controller.update(t, md, meas, cstate, ctx.params)
    return _control(ctx, t, md, meas, cstate), cstate


@trig.jit(static_argnums=(0, 1))
def _observe(monitor, law, t, ctrl, run, params):
    """monitor.observe(law, t, ctrl, run, params) (sweep.Metrics), traced once per law."""
    return monitor.observe(law, t, ctrl, run, params)


def _update_batch(controller, t, mode, meas, cstate, params):
    """The controller update of a batch (every argument batched but t): through the
    controller's `update_batch` where it has one (signals.Controller), else vmapped."""
    fn = getattr(type(controller), "update_batch", Controller.update_batch)
    return fn(controller, t, mode, meas, cstate, params)


def by_law(controller, cstate, live, fn, *args):
    """fn(law, *args) evaluated law by law: fn(k, *args) for each law k that some live run of
    the batch is in (a batch-level condition, so absent laws cost nothing), each run taking
    the result of its own law, controller.law(cstate). controller and cstate are batched (B,),
    live (B,) bool; fn returns batched (B, ...) leaves. A one-law controller: fn(None, *args).

    Under vmap a per-run switch would run every law for every run; here a step runs one law
    when the whole batch agrees, which is most steps. A run's result does not depend on which
    other laws ran beside it: its law is always computed by the same branch (the same compiled
    code, FMA contraction or not) and then only selected. Non-live runs in an absent law get
    zeros.
    """
    n = _laws(controller)
    if n == 1:
        return fn(None, *args)
    law = jax.vmap(lambda c, cs: c.law(cs))(controller, cstate)
    branches = [lambda *a, k=k: fn(k, *a) for k in range(n)]
    shapes = jax.eval_shape(lambda *a: fn(0, *a), *args)
    init = jax.tree_util.tree_map(lambda sd: jnp.zeros(sd.shape, sd.dtype), shapes)

    def body(k, acc):
        def run(acc):
            return _select_runs(law == k, lax.switch(k, branches, *args), acc)

        return lax.cond(jnp.any(live & (law == k)), run, lambda acc: acc, acc)

    return lax.fori_loop(0, n, body, init)


# --- Flow -------------------------------------------------------------------------------------

@trig.jit
def _project_ll(xi, params):
    return ll_state(xi[0], xi[1], params)


@trig.jit
def _project_tl(xi, params):
    return tl_state(xi[0], xi[1], xi[4], xi[5], params)


def _project(mode, xi, params):
    """Put (z, ż) back on the contact constraint in TL and LL (removes RK4 drift)."""
    return jnp.where(mode == TL, _project_tl(xi, params),
                     jnp.where(mode == LL, _project_ll(xi, params), xi))


def _by_mode(modes, live, fns, args, fill):
    """Per-run functions of a batch, mode by mode under batch-level conditions (as `by_law`
    goes law by law): fns[m] (or None: the run keeps `fill`) vmapped over args (a tuple of
    batched PyTrees) for the runs in mode m, only on a step where some live run is in m.

    modes, live (B,); fill: the batched result of the runs in a mode with no function, and of
    non-live runs in an absent mode. Each mode's function always runs through the same branch,
    so a run's result does not depend on its batch-mates' modes; a mode no live run is in
    costs nothing (where the per-run form computes every mode's value for every run)."""
    out = fill
    for m, fm in enumerate(fns):
        if fm is None:
            continue
        sel = modes == m

        def run(out, sel=sel, fm=fm):
            return _select_runs(sel, jax.vmap(fm)(*args), out)

        out = lax.cond(jnp.any(sel & live), run, lambda out: out, out)
    return out


def _project_batch(modes, live, xi, params):
    """`_project` of a batch (xi (B, 6)), mode by mode (`_by_mode`): FF states are kept."""
    return _by_mode(modes, live, (_project_ll, _project_tl, None), (xi, params), xi)


def _rk4_dense(cfg, ctx, mode, t, xi, h, u, cstate, start=False):
    """One classical RK4 step of length h in `mode` (the dense output ξ(h) of the step from
    (t, xi)) and the input at its end, (t + h, ξ(h)): (ξ(h) (6,), u_end (2,)). u is the held
    input (ZOH) or the input the sensor reads (continuous law). start (a traced bool): give
    (xi, its input at t) instead, xi as it is (the dense output at h = 0 is xi projected).

    The event path's form: the four stages and the end point's input run in one loop, so the
    controller is traced once instead of five times (the event path evaluates the dense output
    in a loop of its own, and compile time scales with program size); the hot path's RK4 is
    unrolled (`_rk4_batch`).
    """
    p = ctx.params
    c = jnp.asarray([0.0, 0.5, 0.5, 1.0, 1.0], xi.dtype)
    b = jnp.asarray([1.0, 2.0, 2.0, 1.0, 0.0], xi.dtype) / 6

    def stage(i, carry):  # i = 4: the end point, where only the input is wanted
        k, acc, _ = carry
        end = jnp.where(start, xi, _project(mode, xi + h * acc, p))
        x = jnp.where(i == 4, end, xi + (c[i] * h) * k)
        uu = u if cfg.zoh else _output(ctx, t + c[i] * h, mode, x, u, cstate)
        k = flow(mode, x, uu, p)
        return k, jnp.where(i == 4, acc, acc + b[i] * k), uu

    zeros = jnp.zeros_like(xi)
    _, acc, u_end = lax.fori_loop(0, 5, stage, (zeros, zeros, jnp.zeros_like(u)))
    return jnp.where(start, xi, _project(mode, xi + h * acc, p)), u_end


def _rk4_stages(f, t, xi, h, k1=None):
    """The classical RK4 combination of four unrolled stages of ξ̇ = f(t, ξ) (any batch shape
    of ξ, t and h scalars); k1: the first stage's rate f(t, ξ), when the caller has it."""
    k1 = f(t, xi) if k1 is None else k1
    k2 = f(t + h / 2, xi + (h / 2) * k1)
    k3 = f(t + h / 2, xi + (h / 2) * k2)
    k4 = f(t + h, xi + h * k3)
    return xi + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


_FLOWS = tuple(map(trig.jit, model.FLOWS))  #: model.FLOWS, each traced once (see `_sense`)


def _flow_by_mode(modes, live, xi, u, params):
    """The flow of a batch (xi (B, 6), u (B, 2), modes and live (B,)), mode by mode
    (`_by_mode`; the fused flow computes all three for every run, and TL's is six times
    FF's). Non-live runs in an absent mode get zeros."""
    return _by_mode(modes, live, _FLOWS, (xi, u, params), jnp.zeros_like(xi))


def _rk4_batch(cfg, ctx, modes, live, t, xi, h, u, cstate, law, u1=None):
    """`_rk4` of a whole batch (every argument with a leading axis B but t, h), the flow by
    `_flow_by_mode`: the main path's step. live (B,) bool as in `by_law`. u1 (B, 2), optional:
    the law's output at (t, xi), which the first stage then does not evaluate again."""
    def f(tt, x):
        uu = u if cfg.zoh else jax.vmap(
            lambda c, m, x, u, cs: _output(c, tt, m, x, u, cs, law),
            in_axes=(_CTX_AXES, 0, 0, 0, 0))(ctx, modes, x, u, cstate)
        return _flow_by_mode(modes, live, x, uu, ctx.params)

    k1 = None if u1 is None else _flow_by_mode(modes, live, xi, u1, ctx.params)
    return _project_batch(modes, live, _rk4_stages(f, t, xi, h, k1), ctx.params)


def _input_at(cfg, ctx, t, mode, xi, u, cstate, law=None):
    return u if cfg.zoh else _output(ctx, t, mode, xi, u, cstate, law)


# --- Guards as the engine applies them ---------------------------------------------------------

def _lowest_foot(xi, params):
    """Height [m], rate and acceleration-side data of the lower foot of an FF state."""
    (h1, h1d), (h2, h2d) = foot_heights(xi, params)
    p2 = (h2 < h1) | ((h2 == h1) & (h2d <= h1d))
    return jnp.where(p2, h2, h1), jnp.where(p2, h2d, h1d), p2


def _torque_tol(xi, params):
    """Rounding scale of F_τ [N m]: a torque within it is zero and does not lift a foot."""
    v = params.vehicle
    return 64 * jnp.finfo(xi.dtype).eps * v.m * v.g * v.ell


@trig.jit
def _surfaces_ll(xi, u, params):  # F_Z (-> FF), F_τ beyond rounding (-> TL), its mirror
    th = xi[4]
    tol = _torque_tol(xi, params)
    fz = force_z(th, u, params)
    ft = torque_contact(th, u, params) - tol
    return jnp.stack([fz, ft, _torque_p1(th, u, params) - tol])


def _torque_p1(theta, u, params):
    """F_τ's mirror image, the torque about P1 that would lift P2 [N m]: `torque_contact` with
    the rotors swapped and θ negated (the vehicle is symmetric about its body axis)."""
    return torque_contact(-theta, u[::-1], params)


@trig.jit
def _surfaces_tl(xi, u, params):  # F_Z (-> FF), −θ (-> LL), θ − θ_max (overturn)
    th = xi[4]
    return jnp.stack([force_z(th, u, params), -th, th - theta_max(params.vehicle)])


@trig.jit
def _surfaces_ff(xi, u, params):  # −(height of the lowest foot) (contact)
    low, _, _ = _lowest_foot(xi, params)
    none = -jnp.ones_like(low)
    return jnp.stack([-low, none, none])


_SURFACES = (_surfaces_ll, _surfaces_tl, _surfaces_ff)  #: by mode (LL, TL, FF)


def _surfaces(mode, xi, u, params):
    """Guard surface values (3,) of `mode`; the event is a value becoming >= 0."""
    ll, tl, ff = (f(xi, u, params) for f in _SURFACES)
    return jnp.where(mode == LL, ll, jnp.where(mode == TL, tl, ff))


def _surfaces_batch(modes, live, xi, u, params):
    """`_surfaces` of a batch (xi (B, 6), u (B, 2)), mode by mode (`_by_mode`); −1 (no event)
    for the non-live runs of an absent mode."""
    fill = -jnp.ones(xi.shape[:1] + (3,), xi.dtype)
    return _by_mode(modes, live, _SURFACES, (xi, u, params), fill)


def _ff_contact_target(xi, params):
    """Mode after a touchdown from FF, or a status: level -> LL; θ > 0 -> TL; else mirror."""
    th = xi[4]
    level = jnp.abs(th) <= params.vehicle.level_tol
    target = jnp.where(level, LL, TL).astype(jnp.int32)
    status = jnp.where(~level & (th < 0), Status.MIRROR_CONTACT, Status.FINISHED)
    return target, status.astype(jnp.int32)


def _instant(mode, xi, u, params, screen=False):
    """(target mode, status) of the guards that hold at this instant, with the priorities.

    In LL and TL these are the paper's guards G (Sec. II-B.5: `model`'s `_g_*`, which
    `model.guard` dispatches to; LL -> TL with the torque read beyond rounding) plus the
    ground rules of MODEL_NOTES: θ <= 0 in TL with the foot P1 moving down is an impact into
    LL. In FF the contact rule replaces `model.guard`'s G(FF, TL) and G(FF, LL), which read
    P2's height only: the *lower* foot at the ground moving (or accelerating) into it is an
    impact whatever F_Z is, into LL when level, TL on P2, or the MIRROR_CONTACT status on P1
    (`_ff_contact_target`), never a run with a foot below the ground.

    screen=True: the main path's every-step check, without the accelerations (θ̈ in TL, the
    lower foot's in FF; a TL flow's worth of work). They decide only when the velocity is at
    the ground's rounding scale, and the result has a third entry, `undecided`, that says so:
    where it is False the (target, status) are those of the full check.
    """
    parts = [f(xi, u, params, screen) for f in _INSTANT]
    target, status, undecided = (
        jnp.where(mode == LL, ll, jnp.where(mode == TL, tl, ff)) for ll, tl, ff in zip(*parts))
    return (target, status, undecided) if screen else (target, status)


def _instant_ll(xi, u, params, screen=False):
    """LL's rules of `_instant`: (target, status, undecided)."""
    th = xi[4]
    # FF before TL. LL -> TL as G(LL, TL), with F_τ >= 0 read beyond rounding (a held zero
    # torque, e.g. a sampled law at t = 0, must not chatter LL <-> TL on round-off).
    tol = _torque_tol(xi, params)
    ll_tl = (torque_contact(th, u, params) > tol) | (th > 0)
    target = jnp.where(model._g_ll_ff(xi, u, params), FF, jnp.where(ll_tl, TL, LL))
    # G(LL, TL)'s mirror image: a torque about P1 (rotors swapped, θ negated) that lifts P2
    # would pivot the vehicle on P1, outside the model (MODEL_NOTES): flagged, never held in
    # LL. TL first where both hold; with ℓ cos γ = ℓ_g (ℓ derived, params.vehicle_fields) they
    # cannot: at θ = 0 the two torques sum to 2 ℓ_g (F1 + F2 − m g), < 0 below G(LL, FF).
    mirror = (target == LL) & (_torque_p1(th, u, params) > tol)
    status = jnp.where(mirror, Status.MIRROR_CONTACT, Status.FINISHED)
    return (target.astype(jnp.int32), status.astype(jnp.int32), jnp.zeros(th.shape, bool))


def _instant_tl(xi, u, params, screen=False):
    """TL's rules of `_instant`: (target, status, undecided)."""
    th = xi[4]
    # FF before LL; the impact of P1 also when F_τ >= 0 (then LL -> TL follows).
    thdd = jnp.zeros_like(th) if screen else tl_accelerations(xi, u, params)[1]
    p1_down = (xi[5] < 0) | ((xi[5] <= 0) & (thdd < 0))
    tl_to_ll = model._g_tl_ll(xi, u, params) | ((th <= 0) & p1_down)
    target = jnp.where(model._g_tl_ff(xi, u, params), FF, jnp.where(tl_to_ll, LL, TL))
    status = jnp.where((target == TL) & (th >= theta_max(params.vehicle)), Status.OVERTURNED,
                       Status.FINISHED)
    # θ̈ decides where θ <= 0 with θ̇ = 0
    return target.astype(jnp.int32), status.astype(jnp.int32), (th <= 0) & (xi[5] == 0)


def _instant_ff(xi, u, params, screen=False):
    """FF's rules of `_instant`: (target, status, undecided)."""
    v = params.vehicle
    # Contact of the lower foot moving into the ground (LL before TL by the level test).
    low, low_d, p2 = _lowest_foot(xi, params)
    if screen:
        low_dd = jnp.zeros_like(low)
    else:
        (_, _, h1dd), (_, _, h2dd) = foot_heights(xi, params, flow_ff(xi, u, params))
        low_dd = jnp.where(p2, h2dd, h1dd)
    # Tolerances at rounding scale: right after a jump into FF the foot is on the ground with
    # zero vertical velocity in exact arithmetic, and rounding must not read as an impact.
    eps = 64 * jnp.finfo(xi.dtype).eps
    tol = eps * (1 + jnp.abs(params.env.beta) + v.ell)
    v_tol = eps * (1 + jnp.abs(xi[3]) + v.ell * jnp.abs(xi[5]))
    into = (low <= tol) & ((low_d < -v_tol) | ((low_d <= v_tol) & (low_dd < 0)))
    c_target, c_status = _ff_contact_target(xi, params)
    target = jnp.where(into & (c_status == Status.FINISHED), c_target, FF)
    status = jnp.where(into, c_status, Status.FINISHED)
    # the foot's acceleration decides where it is at the ground with |ḣ| within v_tol
    return (target.astype(jnp.int32), status.astype(jnp.int32),
            (low <= tol) & (jnp.abs(low_d) <= v_tol))


_INSTANT = (_instant_ll, _instant_tl, _instant_ff)  #: `_instant`'s rules by mode (LL, TL, FF)


def _event_target(mode, idx, xi, params):
    """(target, status) for the surface `idx` of `mode` crossed at a localised event."""
    i32 = lambda a: jnp.asarray(a, jnp.int32)  # noqa: E731
    c_target, c_status = _ff_contact_target(xi, params)
    ll_t = jnp.where(idx == 0, FF, jnp.where(idx == 1, TL, LL))
    ll_s = jnp.where(idx == 2, Status.MIRROR_CONTACT, Status.FINISHED)
    tl_t = jnp.where(idx == 0, FF, jnp.where(idx == 1, LL, TL))
    tl_s = jnp.where(idx == 2, Status.OVERTURNED, Status.FINISHED)
    target = jnp.where(mode == LL, ll_t, jnp.where(mode == TL, tl_t,
                                                   jnp.where(c_status == 0, c_target, FF)))
    status = jnp.where(mode == TL, tl_s, jnp.where(mode == FF, c_status, ll_s))
    return i32(target), i32(status)


# --- Jumps ----------------------------------------------------------------------------------

def _record(tr: Transitions, t, q_from, q_to, do):
    n = tr.count
    cap = tr.t.shape[0]
    keep = do & (n < cap)
    i = jnp.minimum(n, cap - 1)
    return Transitions(
        t=tr.t.at[i].set(jnp.where(keep, t, tr.t[i])),
        q_from=tr.q_from.at[i].set(jnp.where(keep, q_from, tr.q_from[i])),
        q_to=tr.q_to.at[i].set(jnp.where(keep, q_to, tr.q_to[i])),
        count=n + do.astype(n.dtype),
    )


def _select(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _apply(cfg, ctx, run: RunState, t, xi, target, status, active):
    """Take the jump to `target` (if it differs and the run is active) or set `status`."""
    move = active & (target != run.mode) & (status == Status.FINISHED)
    stop = active & (status != Status.FINISHED)
    xi_new = reset(run.mode, target, xi, run.u, ctx.params)
    xi_out = jnp.where(move, xi_new, xi)
    mode = jnp.where(move, target, run.mode)
    tr = _record(run.transitions, t, run.mode, target, move)
    if cfg.zoh:
        u, cstate = run.u, run.cstate
    else:
        u, cstate = _sample(ctx, t, mode, xi_out, run.u, run.cstate)
        u, cstate = _select(move, (u, cstate), (run.u, run.cstate))
    run = run._replace(
        mode=mode, u=u, cstate=cstate, transitions=tr,
        status=jnp.where(stop, status, run.status),
        t_stop=jnp.where(stop, t, run.t_stop),
    )
    return run, xi_out


def _settle(cfg, ctx, run: RunState, t, xi, first=None):
    """Take the jumps that hold at instant t, with priorities, up to max_jumps.

    first=(target, status, active): a jump decided before them (an event's reset, `_apply`'s
    arguments), taken as the loop's first iteration, so the event path traces one `_apply`.
    """
    def body(i, carry):
        run, xi = carry
        target, status = _instant(run.mode, xi, run.u, ctx.params)
        active = run.status == Status.FINISHED
        if first is not None:
            target, status, active = (jnp.where(i == 0, a, b) for a, b in
                                       zip(first, (target, status, active)))
        return _apply(cfg, ctx, run, t, xi, target, status, active)

    n = cfg.max_jumps + (first is not None)
    run, xi = lax.fori_loop(0, n, body, (run, xi))
    target, status = _instant(run.mode, xi, run.u, ctx.params)
    pending = (run.status == Status.FINISHED) & ((target != run.mode) | (status != 0))
    run = run._replace(status=jnp.where(pending, Status.JUMP_CAP, run.status),
                       t_stop=jnp.where(pending, t, run.t_stop))
    return run, xi


def _screen_batch(runs: RunState, params):
    """`_needs_settle(run, run.xi, params, screen=True)` of a batch, mode by mode (`_by_mode`):
    (need, undecided) (B,) bool."""
    def rule(m, f):
        def screen(xi, u, p):
            target, status, undecided = f(xi, u, p, True)
            return (target != m) | (status != Status.FINISHED), undecided
        return screen

    live = runs.status == Status.FINISHED
    no = jnp.zeros(live.shape, bool)
    need, undecided = _by_mode(runs.mode, live, tuple(rule(m, f) for m, f in enumerate(_INSTANT)),
                               (runs.xi, runs.u, params), (no, no))
    return live & need, live & undecided


def _needs_settle(run: RunState, xi, params, screen=False):
    """Whether a guard holds for the run at this instant (screen: `_instant`'s, with the
    `undecided` flag as a second result)."""
    target, status, *undecided = _instant(run.mode, xi, run.u, params, screen)
    live = run.status == Status.FINISHED
    need = live & ((target != run.mode) | (status != 0))
    return (need, live & undecided[0]) if screen else need


# --- Event localisation ---------------------------------------------------------------------

#: The Newton slope's difference quotient spans 1/DIFF_FRACTION of the final bracket.
DIFF_FRACTION = 8


def _localize(cfg, ctx, run: RunState, t, xi, h):
    """The rest of a run's step, [t, t + h], from ξ = xi in run.mode, and its first event.

    Returns (cand, s, τ, idx, xe): cand = RK4(ξ, h), the state at the end if no surface is
    crossed, and s (3,) its surfaces; τ in [0, h], the earliest crossing of a surface of
    run.mode (meaningful where some s >= 0), idx that surface, xe = RK4(ξ, τ) the state there.

    Every evaluation is of one function of τ, the RK4 dense output ξ(τ) = RK4(ξ, τ) and its
    surfaces, in one loop (the program traces that function once: compile time scales with
    program size): τ = 0 (ξ itself: a surface that already holds gives τ = 0), τ = h, then
    `event_iters` safeguarded Illinois iterations, the bracket's right end b with one Newton
    step on the first surface that holds there, and the Newton point (`event_iters` + 5
    evaluations). The Newton step moves by less than the bracket width. Its slope's value is
    the surface's difference quotient over the bracket's last eighth, [b − (b − a)/8, b] (one
    evaluation more, at b − (b − a)/8), and its derivative is the implicit function
    theorem's at the Newton point, dτ/dp = −(∂g/∂p)/ġ, with ġ = dg/dτ of the dense output
    exact (`_newton_point`: jvps that only a differentiating program traces; the flow's rate
    at ξ(τ) instead is off by the derivative of RK4's local error, which is not small where
    the flow is singular, as TL's is at θ_max). Until session 29 the step's value took that
    exact slope too: a jvp of the dense output in every program, an eighth of a sweep's
    compiled program. The
    difference quotient lands as close to the dense output's crossing or closer: the level
    drop's touchdown (benchmarks/accuracy.py) at every dt and iteration count, and the
    take-off's flat LL -> TL root (F_τ rising like t³), 2.6e-7 s from it against 5.8e-7 s.
    """
    mode, u, cs = run.mode, run.u, run.cstate
    K = cfg.event_iters
    sg = lax.stop_gradient
    zero = jnp.zeros_like(h)
    h_sg = sg(h)

    args = (ctx, mode, t, xi, u, cs)

    def dense(tau, start=False):  # ξ(τ) and its surfaces (3,); start: ξ itself (τ = 0)
        return _dense(cfg, args, tau, start)

    def body(i, c):
        a, b, fa, fb, side, w_prev, start, cand, s_h, tau, idx, xe, s_m = c
        b_fin = jnp.where(start, zero, b)
        a_fin = jnp.where(start, zero, a)
        width = b_fin - a_fin
        b_m = b_fin - width / DIFF_FRACTION  # the slope's second point, below b
        # the Illinois point of [a, b]
        denom = fb - fa
        c_rf = jnp.where(denom > 0, (a * fb - b * fa) / jnp.where(denom > 0, denom, 1),
                         0.5 * (a + b))
        # Safeguard: bisect when the last iteration did not halve the bracket (a flat root,
        # e.g. F_τ rising like t³ from a take-off's start, stalls regula falsi at one end).
        inside = (c_rf > a) & (c_rf < b) & (b - a <= 0.5 * w_prev)
        cc = jnp.where(inside, c_rf, 0.5 * (a + b))
        at = jnp.where(i == 0, zero, jnp.where(i == 1, h, jnp.where(
            i == K + 2, b_m, jnp.where(i == K + 3, b_fin, jnp.where(i == K + 4, tau, cc)))))
        x, sv = dense(at, i == 0)
        fc = jnp.max(sg(sv))
        # τ = 0 and τ = h: the bracket's end values
        fa = jnp.where(i == 0, fc, fa)
        start = jnp.where(i == 0, fc >= 0, start)
        fb = jnp.where(i == 1, fc, fb)
        cand = jnp.where(i == 1, x, cand)
        s_h = jnp.where(i == 1, sv, s_h)
        s_m = jnp.where(i == K + 2, sg(sv), s_m)
        # Illinois: halve the value kept at the end that did not move twice in a row.
        ill = (i >= 2) & (i < K + 2)
        right = fc >= 0
        fa_i = jnp.where(right, jnp.where(side == 1, fa / 2, fa), fc)
        fb_i = jnp.where(right, fc, jnp.where(side == -1, fb / 2, fb))
        a_i, b_i = jnp.where(right, a, cc), jnp.where(right, cc, b)
        side_i = jnp.where(right, 1, -1).astype(jnp.int32)
        a, b, fa, fb, side, w_prev = (jnp.where(ill, new, old) for new, old in zip(
            (a_i, b_i, fa_i, fb_i, side_i, b - a), (a, b, fa, fb, side, w_prev)))
        # At b: one Newton step on every surface at once; keep the first that holds at b.
        newton = i == K + 3
        idx_n = jnp.argmax(sg(sv) >= 0).astype(jnp.int32)  # the first that holds (priority)
        gi = sv[idx_n]
        # its slope's value: the difference quotient of that surface over [b_m, b]; none
        # (the step's value is b) where the bracket is within an ulp or so of b
        d = b_fin - b_m
        gdot = (sg(gi) - s_m[idx_n]) / jnp.where(d > 0, d, 1)
        good = jnp.isfinite(gdot) & (jnp.abs(gdot) > 0) & (d > 0)
        lo, hi = a_fin - width, b_fin + width  # where the Newton point is kept
        tau_n = _newton_point(cfg, newton, b_fin, gi, jnp.where(good, gdot, jnp.inf), idx_n,
                              args, sg(lo), sg(hi))
        use = (tau_n >= lo) & (tau_n <= hi) & ~start
        tau_n = jnp.clip(jnp.where(use, tau_n, b_fin + 0 * gi), zero, h_sg)
        tau = jnp.where(newton, tau_n, tau)
        idx = jnp.where(newton, idx_n, idx)
        xe = jnp.where(i == K + 4, x, xe)
        return a, b, fa, fb, side, w_prev, start, cand, s_h, tau, idx, xe, s_m

    f0 = jnp.zeros_like(h)
    s0 = jnp.zeros((3,), xi.dtype)
    init = (zero, h_sg, f0, f0, jnp.zeros((), jnp.int32), 4 * h_sg, jnp.zeros((), bool), xi,
            s0, zero, jnp.zeros((), jnp.int32), xi, s0)
    c = lax.fori_loop(0, K + 5, body, init)
    cand, s_h, tau, idx, xe = c[7:12]
    return cand, s_h, tau, idx, xe


def _dense(cfg, args, tau, start=False):
    """The event path's dense output ξ(τ) = RK4(ξ, τ) of the step from (t, ξ) (args = (ctx,
    mode, t, ξ, u, cstate)) and its guard surfaces (3,); start: ξ itself and its surfaces."""
    ctx, mode, t, xi, u, cs = args
    x, u_x = _rk4_dense(cfg, ctx, mode, t, xi, tau, u, cs, start)
    return x, _surfaces(mode, x, u_x, ctx.params)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _newton_point(cfg, newton, b, gi, gdot, k, args, lo, hi):
    """The Newton point b − g_k(b)/ġ on the event's surface k: gi its value at b, gdot the
    slope's value (`_localize`'s difference quotient; inf: no step, the value is b), args
    `_dense`'s, [lo, hi] where the caller keeps the point. Its derivative is the implicit
    function theorem's at the Newton point τ, dτ/dp = −(∂g_k/∂p)/ġ_k, both of the dense output
    at τ (jvps, under `newton`, the Newton iteration; zero where that rate is zero or not
    finite; until session 35 at b, off by O(b − τ)). A point outside [lo, hi] (not kept: on a
    step with no crossing it can lie far outside the step) takes them at b instead, so that no
    linearisation is taken where the dense output may overflow. Only a
    program that differentiates traces that rate: a sweep's does not hold the dense output's
    jvp (an eighth of its program)."""
    return b - gi / lax.stop_gradient(gdot)


@_newton_point.defjvp
def _newton_point_jvp(cfg, primals, tangents):
    newton, b, gi, gdot, k, args, lo, hi = primals
    dgi, dargs = tangents[2], tangents[5]
    tau = b - gi / gdot
    # The implicit function theorem at the Newton point τ, not at b: g_k's partial derivative
    # and rate there (both jvps of the dense output). At b they would be off by O(b − τ),
    # g's curvature times that distance (the level drop's dt_c/dλz: 7.6e-6 relative under JAX
    # 0.12.1 at 12 iterations, 1.9e-3 at 2); at τ, within O((b − τ)²) of the crossing, about
    # as far off as τ itself.
    at = jnp.where(jnp.isfinite(tau) & (tau >= lo) & (tau <= hi), tau, b)  # gdot = inf: b

    def derivatives():
        def g(tt, a):
            return _dense(cfg, a, tt)[1][k]
        rate = jax.jvp(lambda tt: g(tt, args), (at,), (jnp.ones_like(at),))[1]
        partial = jax.jvp(lambda a: g(at, a), (args,), (dargs,))[1]
        return rate, partial

    r, dg = lax.cond(newton, derivatives, lambda: (jnp.ones_like(b), 0 * dgi))
    ok = jnp.isfinite(r) & (jnp.abs(r) > 0)
    # b carries no derivative: the bracket is found on stop_gradient values
    return tau, jnp.where(ok, -dg / jnp.where(ok, r, 1), 0 * dgi)


class _EventCarry(NamedTuple):
    run: Any          #: RunState
    t: Any            #: start of the rest of the step [s]
    xi: Any           #: state there
    h: Any            #: length of the rest of the step [s]
    done: Any         #: the step is complete (or the run stopped)
    xi_end: Any       #: state at the step's end, once done


def _event_round(cfg, ctx, c: _EventCarry) -> _EventCarry:
    """One event round of a run's step: integrate the rest of the step; if a surface is
    crossed, localise the event, take its reset and the jumps that follow. A run that is done
    (or stopped) is left exactly as it is."""
    run, t_s, xi_s, h = c.run, c.t, c.xi, c.h
    active = (~c.done) & (run.status == Status.FINISHED)
    cand, s, tau, idx, xe = _localize(cfg, ctx, run, t_s, xi_s, h)
    hit = active & jnp.any(s >= 0)
    finish = active & ~hit
    te = t_s + tau
    target, status = _event_target(run.mode, idx, xe, ctx.params)
    run_e, xe = _settle(cfg, ctx, run, te, xe, first=(target, status, hit))
    run = _select(hit, run_e, run)
    stopped = hit & (run.status != Status.FINISHED)
    xi_end = jnp.where(finish, cand, jnp.where(stopped, xe, c.xi_end))
    return _EventCarry(run, jnp.where(hit, te, t_s), jnp.where(hit, xe, xi_s),
                       jnp.where(hit, h - tau, h), c.done | finish | stopped, xi_end)


def _event_steps(cfg, ctx, runs: RunState, t, xi):
    """The full step from (t, xi) with event handling, for a batch of runs (every leaf of ctx,
    runs and xi with a leading axis); returns (runs, xi at t + dt).

    Up to max_events rounds, each under a batch-level condition: a round in which every run
    is done is skipped, which leaves them as the round would (`_event_round`). A run's step
    with one event takes two rounds (to the event, then the rest of the step), so the third
    is skipped on most event steps.
    """
    vm = jax.vmap
    dt = jnp.asarray(cfg.dt, xi.dtype)
    c = _EventCarry(runs, jnp.broadcast_to(t, runs.status.shape).astype(xi.dtype), xi,
                    jnp.broadcast_to(dt, runs.status.shape), runs.status != Status.FINISHED, xi)

    def round_(c, _):
        active = (~c.done) & (c.run.status == Status.FINISHED)
        return lax.cond(jnp.any(active), vm(lambda cx, c: _event_round(cfg, cx, c)),
                        lambda cx, c: c, ctx, c), None

    c, _ = lax.scan(round_, c, None, length=cfg.max_events)
    cap = (~c.done) & (c.run.status == Status.FINISHED)
    runs = c.run._replace(status=jnp.where(cap, Status.EVENT_CAP, c.run.status),
                          t_stop=jnp.where(cap, t + dt, c.run.t_stop))
    return runs, jnp.where(cap[:, None], c.xi, c.xi_end)


# --- The batched scan -----------------------------------------------------------------------

_CTX_AXES = _Ctx(params=0, controller=0, sensor=0, draw=0)


#: Samples per block of sensor randomness: sample k's draw is entry k % DRAW_BLOCK of
#: sensor.draw(fold_in(run key, k // DRAW_BLOCK), dtype, DRAW_BLOCK). Drawing a block at once
#: costs a fraction of a PRNG call per sample instead of several (threefry is a loop on the
#: CPU); the stream depends on this constant, so changing it changes every noisy dataset.
DRAW_BLOCK = 64


def _block(sensor, key, b, dtype):
    """The sensor's randomness for block b of a run: leaves with a leading axis DRAW_BLOCK."""
    return sensor.draw(jax.random.fold_in(key, b), dtype, DRAW_BLOCK)


def _block_batch(sensor, keys, b, dtype):
    """`_block` for every run of a batch (sensor leaves and keys (B,)): through the sensor's
    `draw_batch(keys, dtype, n)` where it has one (the same numbers, drawn knowing the whole
    batch), else vmapped."""
    if hasattr(type(sensor), "draw_batch"):
        keys_b = jax.vmap(lambda key: jax.random.fold_in(key, b))(keys)
        return sensor.draw_batch(keys_b, dtype, DRAW_BLOCK)
    return jax.vmap(lambda s, key: _block(s, key, b, dtype))(sensor, keys)


def _draw(sensor, key, k, dtype):
    """The sensor's randomness for sample k of a run (k a scalar)."""
    block = _block(sensor, key, k // DRAW_BLOCK, dtype)
    return jax.tree_util.tree_map(lambda a: a[k % DRAW_BLOCK], block)


def sensor_draws(sensor, key, n: int, dtype):
    """The sensor's randomness for samples 0..n−1 of a run, as the engine draws it (leaves with
    a leading axis n): what an independent implementation needs to reproduce a noisy run."""
    nb = -(-n // DRAW_BLOCK)
    blocks = jax.vmap(lambda b: _block(sensor, key, b, dtype))(jnp.arange(nb))
    return jax.tree_util.tree_map(lambda a: a.reshape((nb * DRAW_BLOCK,) + a.shape[2:])[:n],
                                  blocks)


def _output_changed(controller, old, new, n):
    """(n,) bool: the part of each run's controller state that its output reads
    (`Controller.output_state`) differs between two batched states, bit for bit."""
    def bits(x):
        x = x.reshape(x.shape[0], -1)
        if jnp.issubdtype(x.dtype, jnp.floating):
            x = lax.bitcast_convert_type(x, jnp.int64 if x.dtype == jnp.float64 else jnp.int32)
        return x

    pair = [jax.vmap(lambda c, s: c.output_state(s))(controller, cs) for cs in (old, new)]
    diff = [any_last(bits(a) != bits(b))
            for a, b in zip(*(jax.tree_util.tree_leaves(p) for p in pair))]
    return functools.reduce(jnp.logical_or, diff, jnp.zeros((n,), bool))


#: The longest last axis `any_last` and `max_last` unroll (the engine's are 2 to 9 long).
_UNROLLED = 16


def any_last(x):
    """jnp.any(x, axis=-1), for a short last axis as elementwise ors of its entries: XLA's CPU
    backend runs a reduction over a short minor axis as a kernel of its own (tens of µs a step
    at 2048 runs), where the ors fuse into the loop that computes x. A last axis longer than
    `_UNROLLED` keeps the reduction (the program would grow with it)."""
    if x.shape[-1] > _UNROLLED:
        return jnp.any(x, axis=-1)
    return functools.reduce(jnp.logical_or, [x[..., i] for i in range(x.shape[-1])],
                            jnp.zeros(x.shape[:-1], bool))


def max_last(x):
    """jnp.max(x, axis=-1) of a non-empty last axis, as elementwise maxima where it is short
    (as `any_last`; the same value, NaN included)."""
    if x.shape[-1] > _UNROLLED:
        return jnp.max(x, axis=-1)
    return functools.reduce(jnp.maximum, [x[..., i] for i in range(x.shape[-1])])


def _select_runs(pred_b, a, b):
    """Per-run select between two batched PyTrees (pred_b has shape (B,))."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(pred_b.reshape(pred_b.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _batch_cond(pred_b, true_fn, false_fn, *args):
    """lax.cond on "any run needs it": a real branch, not a select, outside the vmap."""
    return lax.cond(jnp.any(pred_b), true_fn, false_fn, *args)


def _on_runs(pred_b, fn, args, out, group):
    """`out` with fn's result in the rows where pred_b holds: fn runs on those rows only,
    gathered `group` at a time, so a step where a few runs of the batch cross a guard
    computes those runs' jumps, not the whole batch's.

    pred_b (B,) bool; args and out PyTrees with a leading axis B; fn maps G rows of args to
    G rows of out, a row's result not depending on the other rows (a vmapped per-run
    function, or one whose batch-level conditions only skip work that would leave the rows
    unchanged). Each group runs under a batch-level condition (no group runs on a step where
    pred_b holds nowhere), in scans of fixed length, so reverse mode still differentiates
    through it. Filler rows repeat the last row and are dropped by the scatter that writes
    the results back.
    """
    B = pred_b.shape[0]
    G = min(group, B)
    n_groups = -(-B // G)
    # The groups in a scan of scans, S groups to an outer iteration, each level under its own
    # condition: a step where one group holds all its rows runs n_groups / S + S conditions,
    # not n_groups (128 for the settle's groups of 16 in a chunk of 2048; about 1.7 µs each).
    S = math.isqrt(n_groups - 1) + 1 if n_groups > 1 else 1  # ⌈√n_groups⌉
    n_outer = -(-n_groups // S)
    count = jnp.sum(pred_b, dtype=jnp.int32)
    tmap = jax.tree_util.tree_map

    def groups(out):
        order = jnp.nonzero(pred_b, size=n_outer * S * G, fill_value=B)[0]  # rows, then B

        def body(out, g):
            def run(out):
                idx = lax.dynamic_slice_in_dim(order, g * G, G)
                rows = tmap(lambda a: a[jnp.minimum(idx, B - 1)], args)
                res = fn(*rows)
                return tmap(lambda o, r: o.at[idx].set(r, mode="drop"), out, res)

            return lax.cond(g * G < count, run, lambda o: o, out), None

        def outer(out, j):
            def run(out):
                return lax.scan(body, out, j * S + jnp.arange(S, dtype=jnp.int32))[0]

            return lax.cond(j * (S * G) < count, run, lambda o: o, out), None

        return lax.scan(outer, out, jnp.arange(n_outer, dtype=jnp.int32))[0]

    return lax.cond(count > 0, groups, lambda o: o, out)


def _run(cfg: SimConfig, params, mode0, xi0, controller, sensor, keys, monitor=None,
         dxi0=None):
    """Simulate a batch: every leaf of params, controller and sensor, and mode0, xi0, keys
    carry a leading axis B (one entry per run).

    dxi0 (B, 6), optional: an initial error in mode coordinates. The controller is initialised
    at xi0 (its reference anchored there) and the run starts from xi0 + dxi0 (put back on the
    contact constraint in TL and LL)."""
    dtype = xi0.dtype
    M = cfg.max_transitions
    dt = jnp.asarray(cfg.dt, dtype)

    vm = jax.vmap

    def init_run(p, ctrl, sens, mode, xi, key, dxi):
        ctx = _Ctx(p, ctrl, sens, _draw(sens, key, 0, dtype))
        x_com = to_com(mode, xi, p)
        cs = ctrl.init(p, mode, x_com)
        u = _output(ctx, jnp.zeros((), dtype), mode, xi, jnp.zeros((2,), dtype), cs)
        tr = Transitions(t=jnp.zeros((M,), dtype), q_from=jnp.zeros((M,), jnp.int32),
                         q_to=jnp.zeros((M,), jnp.int32), count=jnp.zeros((), jnp.int32))
        return RunState(mode=jnp.asarray(mode, jnp.int32), xi=_project(mode, xi + dxi, p), u=u,
                        cstate=cs, status=jnp.zeros((), jnp.int32),
                        t_stop=jnp.asarray(cfg.n_steps * cfg.dt, dtype), transitions=tr)

    dxi0 = jnp.zeros_like(xi0) if dxi0 is None else dxi0
    runs = vm(init_run)(params, controller, sensor, mode0, xi0, keys, dxi0)

    # The input carried over: a controller whose output does not read F̂_Z has, at step k + 1's
    # sample, the output of step k's end point (the same law, time, state and output state),
    # so the sample takes it from there, and the first RK4 stage takes the sample's, and the
    # monitor's reading at t is the one taken at that end point. Only the runs whose step
    # ended in an event, whose update changed what the output reads, or whose state the
    # settle moved evaluate the law at t again, under batch-level conditions: a step runs the
    # law at its three later stages and its end point, instead of six times.
    # (The sensor must measure the state exactly too, so that the end point and the next
    # sample see the same state and detected mode: signals, `measures_state_exactly`.)
    carry_u = (cfg.carry_output and cfg.hold == 1 and not cfg.zoh
               and not getattr(type(controller), "output_reads_force", True)
               and getattr(type(sensor), "measures_state_exactly", False))
    fin = Status.FINISHED

    def laws_at(ctx, t, r, md, meas, cs, live, with_seen):  # each run's law output at t
        # (and the monitor's reading), law by law for the laws of the runs in `live`
        def fn(law, c, r, md, m, cs):
            u = vm(lambda c, md, m, cs: _control(c, t, md, m, cs, law),
                   in_axes=(_CTX_AXES, 0, 0, 0))(c, md, m, cs)
            seen = None if not with_seen or monitor is None else vm(
                lambda c, r: _observe(monitor, law, t, c.controller, r, c.params),
                in_axes=(_CTX_AXES, 0))(c, r)
            return u, seen

        return by_law(controller, cs, live, fn, ctx, r, md, meas, cs)

    def step(carry, k, draw):
        runs, acc, ahead = carry
        t = k.astype(dtype) * dt
        t_next = (k + 1).astype(dtype) * dt  # the step's end, as the next step's t
        ctx = _Ctx(params, controller, sensor, draw)

        def per_run(fn):  # vmap over runs; ctx's controller and sensor are shared
            return vm(fn, in_axes=(_CTX_AXES, 0))

        # 1. sample: the update for every run, then only the law(s) the batch is in
        def do_sample(r):
            md, meas = per_run(lambda c, r: _sense(c, t, r.mode, r.xi, r.u))(ctx, r)
            cs = _update_batch(controller, t, md, meas, r.cstate, params)
            if not carry_u:
                return laws_at(ctx, t, r, md, meas, cs, r.status == fin, False)[0], cs, None
            u_end, _, ok = ahead
            stale = ~ok | _output_changed(controller, r.cstate, cs, ok.shape[0])
            u = _batch_cond(stale & (r.status == fin), lambda a: _select_runs(
                stale, laws_at(ctx, t, *a, r.status == fin, False)[0], u_end), lambda a: u_end,
                (r, md, meas, cs))
            return u, cs, stale

        with jax.named_scope("sample"):  # the scopes name the step's phases in profiles
            if cfg.hold == 1:
                u, cs, stale = do_sample(runs)
            else:
                u, cs = lax.cond(k % cfg.hold == 0, lambda r: do_sample(r)[:2],
                                 lambda r: (r.u, r.cstate), runs)
        live = runs.status == fin
        runs = runs._replace(u=_select_runs(live, u, runs.u),
                             cstate=_select_runs(live, cs, runs.cstate))
        # 2. settle the jumps of this instant
        with jax.named_scope("settle"):
            need, undecided = _screen_batch(runs, params)
            need = _batch_cond(undecided, lambda r: vm(_needs_settle)(r, r.xi, params),
                               lambda r: need, runs)
            runs, xi = _on_runs(need, vm(lambda c, r: _settle(cfg, c, r, t, r.xi)),
                                (ctx, runs), (runs, runs.xi), cfg.settle_group)
        runs = runs._replace(xi=xi)
        record = (t, runs.mode, runs.xi, runs.u, runs.cstate)
        u1 = seen = None
        if carry_u:  # the first stage's input and the monitor's reading at t, after the jumps
            redo = (stale | need) & live

            def again(r):
                md, meas = per_run(lambda c, r: _sense(c, t, r.mode, r.xi, r.u))(ctx, r)
                # `live` from before the settle: a run the settle stops still takes its step
                return _select_runs(redo, laws_at(ctx, t, r, md, meas, r.cstate, live, True),
                                    (r.u, ahead[1]))

            u1, seen = _batch_cond(redo, again, lambda r: (r.u, ahead[1]), runs)
        # 3. flow, with the law(s) of the runs whose step is kept (live before the settle)

        def flow_all(law, c, r):
            # a mode's flow runs where some live run of this law is in it: a batch mixing two
            # laws in two modes (the take-off's lift-offs) computes each mode's flow once
            mine = live if law is None else live & (laws == law)
            cand = _rk4_batch(cfg, c, r.mode, mine, t, r.xi, dt, r.u, r.cstate, law, u1)
            u_end = vm(lambda c, r, x: _input_at(cfg, c, t_next, r.mode, x, r.u, r.cstate, law),
                       in_axes=(_CTX_AXES, 0, 0))(c, r, cand)
            # the monitor's reading in the same branch: at t, where the first stage computed
            # its reference; or (the input carried over) at the end point for the next step
            at, seen_r = (t_next, r._replace(xi=cand, u=u_end)) if carry_u else (t, r)
            look = None if monitor is None else per_run(
                lambda c, r: _observe(monitor, law, at, c.controller, r, c.params))(c, seen_r)
            return cand, _surfaces_batch(r.mode, mine, cand, u_end, c.params), look, (
                u_end if carry_u else None)

        with jax.named_scope("flow"):
            laws = None if _laws(controller) == 1 else vm(lambda c, cs: c.law(cs))(
                controller, runs.cstate)
            cand, s, look, u_end = by_law(controller, runs.cstate, live, flow_all, ctx, runs)
        seen = look if not carry_u else seen
        event = any_last(s >= 0) & (runs.status == fin)
        # 4. events
        # Runs without an event keep exactly the main path's result (bit for bit), so a run
        # never depends on whether another run of its chunk crossed a guard.
        with jax.named_scope("events"):
            new_runs, xi_new = _on_runs(event, lambda c, r: _event_steps(cfg, c, r, t, r.xi),
                                        (ctx, runs), (runs, cand), cfg.event_group)
        xi_new = jnp.where(live[:, None], xi_new, runs.xi)
        finite = ~any_last(~jnp.isfinite(xi_new))
        bad = (~finite) & (new_runs.status == fin)
        new_runs = new_runs._replace(
            xi=jnp.where(finite[:, None], xi_new, runs.xi),
            status=jnp.where(bad, Status.NONFINITE, new_runs.status),
            t_stop=jnp.where(bad, t + dt, new_runs.t_stop),
        )
        if monitor is not None:
            with jax.named_scope("monitor"):
                acc = monitor.update(acc, k, t, runs, new_runs, params, seen)
        if carry_u:  # a run whose step ended at `cand` without an event carries its end point
            ahead = (u_end, look, live & ~event & (new_runs.status == fin))
        out = record if cfg.save else None
        return (new_runs, acc, ahead), out

    def skip(carry, k):  # a step past n_steps in the last block: nothing happens
        runs = carry[0]
        out = (k.astype(dtype) * dt, runs.mode, runs.xi, runs.u, runs.cstate)
        return carry, out if cfg.save else None

    def block(carry, b):  # one block of steps with its sensor randomness, drawn at once
        with jax.named_scope("draw"):
            draws = _block_batch(sensor, keys, b, dtype)

        def inner(carry, j):
            k = b * DRAW_BLOCK + j
            draw = jax.tree_util.tree_map(lambda a: a[:, j], draws)
            if cfg.n_steps % DRAW_BLOCK == 0:
                return step(carry, k, draw)
            return lax.cond(k < cfg.n_steps, lambda c: step(c, k, draw), lambda c: skip(c, k),
                            carry)

        return lax.scan(inner, carry, jnp.arange(DRAW_BLOCK, dtype=jnp.int32),
                        unroll=cfg.unroll)

    acc0 = monitor.init(runs, params) if monitor is not None else None
    ahead0 = None
    if carry_u:  # nothing carried into step 0: its sample evaluates the law
        zeros = lambda sd: jnp.zeros(sd.shape, sd.dtype)  # noqa: E731
        look0 = None if monitor is None else jax.tree_util.tree_map(zeros, jax.eval_shape(
            lambda r: vm(lambda c, r, p: _observe(monitor, None, jnp.zeros((), dtype), c, r, p))(
                controller, r, params), runs))
        ahead0 = (jnp.zeros_like(runs.u), look0, jnp.zeros(runs.status.shape, bool))
    n_blocks = -(-cfg.n_steps // DRAW_BLOCK)
    (runs, acc, _), rec = lax.scan(block, (runs, acc0, ahead0),
                                   jnp.arange(n_blocks, dtype=jnp.int32))
    if cfg.save:  # (n_blocks, DRAW_BLOCK, B, ...) -> (n_steps, B, ...)
        rec = jax.tree_util.tree_map(
            lambda a: a.reshape((n_blocks * DRAW_BLOCK,) + a.shape[2:])[:cfg.n_steps], rec)
    return runs, acc, rec


def _finish_trajectory(cfg, params, runs, rec, controller, sensor, keys):
    """Append the final sample and build Trajectory (batched)."""
    dtype = runs.xi.dtype
    t_end = jnp.asarray(cfg.n_steps * cfg.dt, dtype)

    def last_u(p, ctrl, sens, r, key):
        ctx = _Ctx(p, ctrl, sens, _draw(sens, key, cfg.n_steps, dtype))
        return _input_at(cfg, ctx, t_end, r.mode, r.xi, r.u, r.cstate)

    u_end = jax.vmap(last_u)(params, controller, sensor, runs, keys)
    t, mode, xi, u, cs = rec  # (n, B, ...)
    B = runs.xi.shape[0]
    t = jnp.concatenate([t, t_end[None]])
    t = jnp.broadcast_to(t[None, :], (B, t.shape[0]))
    mode = jnp.concatenate([mode, runs.mode[None]]).swapaxes(0, 1)
    xi = jnp.concatenate([xi, runs.xi[None]]).swapaxes(0, 1)
    u = jnp.concatenate([u, u_end[None]]).swapaxes(0, 1)
    cs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]).swapaxes(0, 1),
                                cs, runs.cstate)
    x_com = jax.vmap(jax.vmap(to_com, in_axes=(0, 0, None)))(mode, xi, params)
    return Trajectory(t=t, mode=mode, xi=xi, x_com=x_com, u=u, cstate=cs, status=runs.status,
                      t_stop=runs.t_stop, transitions=runs.transitions, final=runs)


def _simulate_batch_impl(cfg, params, mode0, xi0, controller, sensor, keys, dxi0):
    runs, _, rec = _run(cfg, params, mode0, xi0, controller, sensor, keys, dxi0=dxi0)
    return _finish_trajectory(cfg, params, runs, rec, controller, sensor, keys)


_simulate_batch_jit = trig.jit(_simulate_batch_impl, static_argnums=0)


def batch_tree(tree, batch, dtype):
    """Give every leaf of a shared PyTree (a controller, a sensor) a leading axis `batch`;
    floating leaves (Python floats included) take the simulation's dtype."""
    def leaf(a):
        a = jnp.asarray(a)
        if jnp.issubdtype(a.dtype, jnp.floating):
            a = a.astype(dtype)
        return jnp.broadcast_to(a, (batch,) + a.shape)

    return jax.tree_util.tree_map(leaf, tree)


def _broadcast(params, mode0, xi0, keys, batch):
    params = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,)), params)
    dtype = params.vehicle.m.dtype
    xi0 = jnp.broadcast_to(jnp.asarray(xi0, dtype), (batch, 6))
    mode0 = jnp.broadcast_to(jnp.asarray(mode0, jnp.int32), (batch,))
    return params, mode0, xi0, keys


def _batch_size(params, mode0, xi0, keys):
    sizes = {a.shape[0] for a in jax.tree_util.tree_leaves(params) if jnp.ndim(a) == 1}
    if jnp.ndim(xi0) == 2:
        sizes.add(jnp.shape(xi0)[0])
    if jnp.ndim(mode0) == 1:
        sizes.add(jnp.shape(mode0)[0])
    if keys is not None:
        sizes.add(keys.shape[0])
    if len(sizes) > 1:
        raise ValueError(f"inconsistent batch sizes {sorted(sizes)}")
    return sizes.pop() if sizes else 1


def simulate_batch(params: Params, mode0, xi0, controller, t_final: float, dt: float, *,
                   sensor=None, keys=None, jit: bool = True, dxi0=None,
                   **options) -> Trajectory:
    """Simulate a batch of runs in one compiled call.

    Leaves of `params` are scalars (shared) or shape (B,); `mode0` is () or (B,); `xi0` (6,) or
    (B, 6) in mode0's coordinates; `keys` (B,) PRNG keys (default: fold_in(key(0), i)). The
    controller and sensor are shared by the batch. `dxi0` (6,) or (B, 6): an initial error
    (the controller is initialised at xi0, the run starts at xi0 + dxi0). `options` are
    `SimConfig` fields. Every output has a leading axis B.
    """
    cfg = make_config(t_final, dt, **options)
    batch = _batch_size(params, mode0, xi0, keys)
    if keys is None:
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(batch))
    params, mode0, xi0, keys = _broadcast(params, mode0, xi0, keys, batch)
    sensor = PerfectSensor() if sensor is None else sensor
    fn = _simulate_batch_jit if jit else _simulate_batch_impl
    dtype = params.vehicle.m.dtype
    dxi0 = jnp.zeros_like(xi0) if dxi0 is None else jnp.broadcast_to(
        jnp.asarray(dxi0, dtype), xi0.shape)
    return fn(cfg, params, mode0, xi0, batch_tree(controller, batch, dtype),
              batch_tree(sensor, batch, dtype), keys, dxi0)


def simulate(params: Params, mode0, xi0, controller, t_final: float, dt: float, *,
             sensor=None, key=None, jit: bool = True, dxi0=None, **options) -> Trajectory:
    """Simulate one run of the hybrid automaton from (mode0, xi0) under `controller`.

    `xi0` (6,) is in mode0's coordinates; t_final and dt in s. Returns a `Trajectory` with no
    batch axis. `jax.vmap` over it works (every guard branch then runs for every run);
    `simulate_batch` is the faster way to run many.
    """
    keys = None if key is None else jnp.asarray(key)[None]
    if any(jnp.ndim(a) != 0 for a in jax.tree_util.tree_leaves(params)) or jnp.ndim(xi0) != 1:
        raise ValueError("simulate takes one run: use simulate_batch for batched inputs")
    traj = simulate_batch(params, mode0, xi0, controller, t_final, dt, sensor=sensor,
                          keys=keys, jit=jit, dxi0=dxi0, **options)
    return jax.tree_util.tree_map(lambda a: a[0], traj)

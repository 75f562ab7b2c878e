"""Strategy ``horizon``: M-GA (or M-PSO) over the whole descent, the product's planner.

Encoding. The specific force ``u = F / m - g e_z`` is planned in a path frame (along the horizontal line to the
target, across it, up) as trapezoidal pulses: two per axis whose levels are solved (below), two *boosts* (thrust
beyond level flight along the tilted thrust axis, early in the speed-up and late in the braking: the
time-optimal shape) and, with keep-out zones near the straight line, a four-pulse lateral *detour* (out, stop,
back, stop: no net motion). The chromosome holds control knots as fractions of what the envelope allows:
along-track acceleration and braking, cruise speed; across-track acceleration; descent speed, downward and
upward acceleration; when the descent starts within the slack the horizontal leg leaves; how early the
horizontal leg ends inside the flare (or, negative, how early the flare ends inside the braking); a stretch of
the final time; the climb while speeding up and the lift while braking (vertical thrust that the tilt bound
turns into horizontal acceleration; negative, a sink: a vehicle whose thrust cannot hold level flight at the
tilt bound reaches it at full thrust by letting the speed-up and the braking sink, the braking after the flare);
the two boosts; the *lag* of the speed-up behind the drop into the descent (when the descent is critical); and
the detour's offset, centre and span. The knots fix every pulse width and the final time (the shortest the knots
allow, times ``1 + stretch``). Horizontal pulses ramp as fast as the turn-rate bound allows at their level.

The six free pulse *levels* are then solved, not searched: with eq. (4)'s drag fed forward the vehicle flies
drag-free kinematics, which are linear in the levels, so for every individual they follow in closed form from
the six terminal conditions (position = target, velocity = straight down at the touchdown speed) once the
fixed-level pulses are taken off. Every flight ends exactly at the target, pulses end at zero so the touchdown
is level at hover thrust, and the GA/PSO searches for the fastest (or eq. (23)-cheapest) knots that keep every
bound: thrust in [u_min, u_max], tilt, tilt rate, speeds, ground, keep-out zones. The initial members are the
full-thrust bang-coast-bang computed from the tilt and thrust limits, its variants and the all-out corners.

The search evaluates the population in continuous time, in one batched call per generation: states on a grid
of ``search_steps`` intervals, the force at every pulse corner (the force is piecewise linear, so thrust and
tilt peak there) and the turn rate of the thrust axis at both ends of every ramp (with the slope inside the
ramp), all against slightly tightened bounds; zones on a position grid of their own. The result is resampled
at the plan's sample period (final time rounded up to a whole sample, forces held over each sample, levels
re-solved on that grid with the exact zero-order-hold map of :mod:`companion.planner.zoh`) and checked against
the real bounds.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from companion.planner import costs
from companion.planner.constraints import PlanBounds, check_trajectory, measure, penalty
from companion.planner.optimizers import make_optimizer
from companion.planner.plan import Trajectory
from companion.planner.problem import Deadline, Problem, Progress, SearchResult
from companion.planner.trajectory import build_from_thrust_vectors
from companion.planner.zoh import decay_rates, terminal_map
from companion.planner.zones import footprint_polygon

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

# genes: accel, brake, cruise, across, descent, down, up, delay, early, stretch, climb, lift, boost at the start,
# boost at the end, lag; with zones in the way also the lateral detour's offset, centre and span
_LO = np.array([0.2, 0.2, 0.2, 0.2, 0.2, 0.05, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
_HI = np.array([1.5, 1.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0])
_DETOUR_LO = np.array([-1.0, 0.05, 0.2])
_DETOUR_HI = np.array([1.0, 0.95, 1.0])
_DELAY, _EARLY, _STRETCH, _CLIMB, _LIFT, _BOOST_START, _BOOST_END, _LAG = 7, 8, 9, 10, 11, 12, 13, 14
_DROP = 4  # the pulse that drops into the descent
_ACROSS = 3  # the across-track acceleration knot
_OFFSET, _CENTRE, _SPAN = 15, 16, 17
_N_BOOST = 2  # fixed-level pulses along the tilted thrust axis: speeding up, and braking into the flare
_MAX_LIFT = 0.5  # upward acceleration per unit of braking at the lift gene's 1 (the flare frees braking thrust)
_N_SOLVED = 6  # pulses whose levels the terminal conditions fix (then the boosts, then the detour)
_DETOUR = np.array([1.0, -1.0, -1.0, 1.0])  # the detour's four pulses: out, stop, back, stop (no net motion)
_MAX_DOWN_G = 0.6  # downward acceleration knots are fractions of this much of g (thrust well above idle) ...
_DROP_G = 0.95  # ... or of this much when the descent is critical (the speed-up then waits: see the lag gene)
_MIN_SHARE = 0.5  # a speed-up that shares the drop keeps at least this much of its acceleration knot
_SINK_BRAKE_TOUCHDOWNS = 2.0  # a braking sink after the flare: at most this many touchdown speeds (stays above ground)
_BLOCKING_M = 10.0  # a zone this close to the straight line (beyond its margin) gets the detour genes
_DETOUR_ROOM = 1.5  # the detour's offset gene spans this many times the widest zone's lateral extent
_ZONE_GRID_S = 0.4  # with zones, positions are checked at least this often (plus half a step's travel of room)
_VERTICAL_VARIANTS = ((1.0, 1.0), (0.8, 0.25), (0.25, 0.2))  # (down, up) knots of the seeds: all out to gentle
_CRITICAL_VARIANTS = ((0.12, 0.3), (0.1, 0.35))  # ... and those of seeds that brake into the flare, critical
_CRITICAL_DELAY = 0.4  # their drop's delay knot
_SEED_SCALES = (1.0, 0.95, 0.9)  # the analytic seeds' horizontal knots, all out and a little gentler
_N_BOOSTED = 2  # the boosted seeds brake at the first this many of those scales
_DETOUR_CRUISE = (1.0, 0.9, 0.8)  # cruise knots of the detour seeds ...
_DETOUR_SLOWER = (0, 2)  # ... all of them for these seeds (all out, gentle vertical), the first for the others
_HORIZONTAL_LEAD = 1.25  # couplings are searched only when the horizontal leg is this much longer than the descent
_ONE_SIDED_S = 1e-9  # the turn rate at a ramp's end is its slope this far inside the ramp (a one-sided limit)
_RAMP_ROOM = 1.05  # horizontal pulses ramp this much slower than the turn-rate bound allows at their knot
_DESIGN_MARGIN = 0.999  # knots at 1 design a hair inside the bounds: the sampled pulses overshoot the design slightly
_PENALTY_WEIGHT = 1.0  # in units of the cost scale; soft enough for the GA to walk along the bounds
_POLISH_STEP = 0.05  # the compass search's first step, a fraction of each gene's range ...
_POLISH_SCALES = np.array([1.0, 0.5])  # ... tried at these scales at once
_RIDGE = 1e-10  # keeps the level solve defined when two pulses coincide (the result is then penalized)


@dataclass(frozen=True, eq=False)
class Encoding:
    """The problem in the path frame and the limits the knots are fractions of."""

    directions: FloatArray  # (K, 3) world direction of each pulse: along, along, across, across, up, up, the two
    # boosts, the detour's four; the climb and lift genes tilt the first two (see :func:`directions`)
    along_m: float
    along_v0_mps: float
    across_v0_mps: float
    descent_m: float
    descent_v0_mps: float  # downward speed at the start
    touchdown_mps: float  # downward speed at touchdown
    accel_h_mps2: float  # horizontal acceleration in level flight at the search's tilt and thrust, at full speed
    accel_down_mps2: float
    accel_up_mps2: float
    speed_h_mps: float
    speed_down_mps: float
    climb_ratio: float  # climb speed per along-track speed gained at the climb gene's 1
    boost_mps2: float  # horizontal acceleration a boost adds at its gene's 1 (thrust beyond level flight at max tilt)
    boost_slope: float  # its vertical acceleration per horizontal: 1 / tan(max tilt), along the tilted thrust axis
    climb_budget_mps: float  # how much climb speed a starting boost may build up
    stop_budget_mps: float  # how much descent speed a final boost may take off
    ramp_s: float  # shortest ramp (vertical pulses, the detour)
    gravity_mps2: float
    turn_rate_radps: float  # the search's bound on the thrust axis' turn rate
    lo: FloatArray
    hi: FloatArray
    detour_max_m: float  # lateral offset at the offset gene's +-1; 0: no detour genes
    drop_share: float  # critical descents: the speed-up's acceleration knot scales by 1 - this * down knot
    seeds: FloatArray  # initial members besides the random ones

    @property
    def detour(self) -> bool:
        return self.detour_max_m > 0.0


def _path_frame(problem: Problem) -> FloatArray:
    d = problem.target[:2] - problem.p0[:2]
    if float(np.hypot(*d)) < 1e-6:  # straight down: orient the frame by the start velocity, if any
        d = -problem.v0[:2]
    norm = float(np.hypot(*d))
    along = d / norm if norm > 1e-6 else np.array([1.0, 0.0])
    return np.array([[along[0], along[1], 0.0], [-along[1], along[0], 0.0], [0.0, 0.0, 1.0]])


def search_bounds(problem: Problem) -> PlanBounds:
    """The real bounds tightened for the coarse search."""
    cfg = problem.tuning.horizon
    return PlanBounds.for_problem(
        problem.vehicle, problem.envelope, problem.request, problem.tuning, cfg.search_margin, cfg.rate_margin,
        cfg.speed_margin,
    )


def _detour_room(problem: Problem, frame: FloatArray) -> tuple[float, list[tuple[float, float]]]:
    """The detour's lateral range, and (offset, centre) seeds that clear each zone near the straight line."""
    a, b = problem.p0[:2], problem.target[:2]
    length = float(np.hypot(*(b - a)))
    widest, seeds = 0.0, []
    for zone in problem.request.keep_out:
        poly = footprint_polygon(zone, zone.margin_m + _BLOCKING_M)
        rel = poly - a
        along, across = rel @ frame[0, :2], rel @ frame[1, :2]
        if not (np.max(across) > 0.0 > np.min(across) and np.max(along) > 0.0 and np.min(along) < length):
            continue  # the grown footprint does not reach the straight line between start and target
        centre = float(np.clip(np.mean(along) / max(length, 1e-6), 0.1, 0.9))
        inner = footprint_polygon(zone, zone.margin_m + 1.0)
        off = (inner - a) @ frame[1, :2]
        left, right = float(np.max(off)), float(np.min(off))
        widest = max(widest, abs(left), abs(right))
        seeds += [(left, centre), (right, centre)]
    return _DETOUR_ROOM * widest, seeds


def _seeds(
    bounds: PlanBounds,
    tilt_rad: float,
    weight_n: float,
    g: float,
    accel_h: float,
    climb_ratio: float,
    touchdown_mps: float,
    coupled: bool,
) -> list[list[float]]:
    """Initial members: the bang-coast-bang at full thrust and tilt, and the all-out corners.

    ``tilt_rad`` is the tilt the encoding flies level at: the bound's, or less when the thrust cannot hold level
    flight there (a weak vehicle: the seeds at the bound's tilt overloaded it). At that tilt a thrust vector with
    vertical acceleration ``k a`` per horizontal ``a`` gives
    ``a = g tan(tilt) / (1 - k tan(tilt))``; all of the usable thrust is spent when
    ``k = (1 - W / (T cos(tilt))) / tan(tilt)``. That coupling is the climb gene while speeding up (up to the
    climb limit at cruise speed) and the lift gene while braking (up to what stops the descent at touchdown
    speed); the knots follow, then a few less aggressive copies. Without the couplings (``coupled`` False: the
    descent is critical) the bang-coast-bang flies at the tilt limit at hover thrust, and there are no boosts.
    """
    tan_tilt = math.tan(tilt_rad)
    k_full = max(0.0, (1.0 - weight_n / (bounds.thrust_max_n * math.cos(tilt_rad))) / tan_tilt)
    k_full = k_full if coupled else 0.0
    stop_descent = (bounds.descent_speed_max_mps - touchdown_mps) / max(bounds.horizontal_speed_max_mps, 1e-6)
    k_climb, k_lift = min(k_full, climb_ratio), min(k_full, _MAX_LIFT, max(stop_descent, 0.0))
    accel = min(_HI[0], g * tan_tilt / (1.0 - k_climb * tan_tilt) / accel_h)
    brake = min(_HI[1], g * tan_tilt / (1.0 - k_lift * tan_tilt) / accel_h)
    climb = k_climb / max(climb_ratio, 1e-9)
    lift = k_lift / _MAX_LIFT
    # with little thrust beyond level flight the vertical pulses must be gentle, or they overload it when tilted
    analytic = [
        [accel * f, brake * f, 1.0, 1.0, 1.0, down, up, 0.5, 0.0, 0.0, climb * f, lift * f, 0.0, 0.0, 0.0]
        for f in _SEED_SCALES
        for down, up in _VERTICAL_VARIANTS
    ]
    # the speed-up's climb front-loaded as a boost (full thrust first, level flight after), braking as above
    boosted = [
        [1.0, a[1] * f, *a[2:10], 0.0, a[11], 1.0, 0.0, 0.0]
        for f in _SEED_SCALES[:_N_BOOSTED]
        for a in analytic[: len(_VERTICAL_VARIANTS)]
        if coupled
    ]
    corners = [
        [*([1.0] * 7), delay, early, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] for delay in (0.5, 0.0, 1.0) for early in (0.0, 1.0)
    ]
    return analytic + boosted + corners


def _descent_critical(problem: Problem, bounds: PlanBounds, frame: FloatArray, accel_h: float) -> bool:
    """Whether the descent takes nearly as long as the horizontal leg or longer, both flown all out."""
    d, v0 = problem.target - problem.p0, frame @ problem.v0
    m, g = problem.vehicle.mass_kg, problem.vehicle.gravity_mps2
    ramp = np.asarray(problem.tuning.horizon.ramp_s)
    accel, down = np.asarray(accel_h), np.asarray(max(min(_MAX_DOWN_G * g, g - bounds.thrust_min_n / m), 0.2))
    up = np.asarray(max((bounds.thrust_max_n - m * g) / m, 0.2))
    speed_h, speed_down = np.asarray(bounds.horizontal_speed_max_mps), np.asarray(bounds.descent_speed_max_mps)
    t_h = _leg(np.asarray(float(frame[0] @ d)), float(v0[0]), speed_h, 0.0, accel, accel, ramp, ramp)[2]
    touchdown = float(-problem.touchdown_velocity_mps[2])
    t_v = _leg(np.asarray(-float(d[2])), -float(v0[2]), speed_down, touchdown, down, up, ramp, ramp)[2]
    return bool(t_v * _HORIZONTAL_LEAD >= t_h)


def encoding(problem: Problem, bounds: PlanBounds) -> Encoding:
    frame = _path_frame(problem)
    d = problem.target - problem.p0
    v0 = frame @ problem.v0
    m, g = problem.vehicle.mass_kg, problem.vehicle.gravity_mps2
    weight = m * g
    tilt = min(bounds.tilt_max_rad, math.acos(min(1.0, weight / bounds.thrust_max_n)))
    drag_h = float(decay_rates(problem.vehicle)[0]) * bounds.horizontal_speed_max_mps  # held at full speed
    room, detours = _detour_room(problem, frame)
    accel_h = max(g * math.tan(tilt) - drag_h, 0.2)
    climb_ratio = bounds.climb_speed_max_mps / max(bounds.horizontal_speed_max_mps, 1e-6)
    touchdown = float(-problem.touchdown_velocity_mps[2])
    critical = _descent_critical(problem, bounds, frame, accel_h)
    accel_down = max(min((_DROP_G if critical else _MAX_DOWN_G) * g, g - bounds.thrust_min_n / m), 0.2)
    corners = _seeds(bounds, tilt, weight, g, accel_h, climb_ratio, touchdown, not critical)
    lo, hi = _LO, _HI.copy()
    analytic = len(_VERTICAL_VARIANTS) * len(_SEED_SCALES)
    sinking: list[list[float]] = []
    # A speed-up during the drop into the descent shares the tilt with it: at the tilt bound the horizontal
    # acceleration scales with the vertical thrust, by 1 - a_down / g (the seeds at hover thrust over-tilt there).
    sharing = [[c[0] * (1.0 - c[5] * accel_down / g), *c[1:]] for c in corners[:analytic]]
    if critical:
        # Climbing, lifting and boosting trade descent for horizontal acceleration: unless the horizontal leg is
        # clearly the longer one they only cost time (and mislead the search), so they are switched off. Instead
        # the speed-up may wait for the descent to gain its speed: a tilt-limited speed-up is fastest at hover
        # thrust, which a vehicle dropping into its descent does not have (the direct optimum drops first). Without
        # the wait it shares the drop (there is no slack to put the drop in): the encoding scales its acceleration
        # knot by the sharing factor (see ``drop_share``), so that the knot's 1 is the tilt limit at every down
        # knot (as a fixed scale the limit was a thin ridge between the two knots, where the search stalled).
        # Braking likewise shares the flare's thrust, (1 + a_up / g): seeds with a gentle drop and a firmer flare.
        hi[_CLIMB : _BOOST_END + 1] = 0.0
        up_g = max((bounds.thrust_max_n - weight) / m, 0.2) / g
        flaring = [
            [c[0], c[1] * (1.0 + up * up_g), *c[2:5], down, up, _CRITICAL_DELAY, *c[8:]]
            for c in corners[: analytic : len(_VERTICAL_VARIANTS)]
            for down, up in _CRITICAL_VARIANTS
        ]
        corners = [*corners[:analytic], *([*c[:_LAG], 1.0] for c in corners), *flaring]
    else:
        hi[_LAG] = 0.0
        corners = corners + sharing  # the drop shares the speed-up when the slack is short
        if tilt < bounds.tilt_max_rad:  # thrust-limited: full thrust meets the tilt bound only while sinking
            sinking = _sink_seeds(bounds, weight, g, accel_h, climb_ratio, touchdown, corners[0])
            lo = lo.copy()
            lo[_EARLY], lo[_CLIMB], lo[_LIFT] = -1.0, sinking[0][_CLIMB], sinking[0][_CLIMB] * climb_ratio / _MAX_LIFT
            corners = corners + sinking
    if float(v0[1]) == 0.0 and room == 0.0:
        lo = lo.copy()  # without an across-track speed to take off the across pulses stay at zero: the knot is idle
        lo[_ACROSS] = hi[_ACROSS]
    if room > 0.0:
        lo, hi = np.concatenate([_LO, _DETOUR_LO]), np.concatenate([hi, _DETOUR_HI])
        # going around: the lateral speed adds to the along-track speed, so slower cruises are seeded too
        corners = [
            [*c[:2], cruise, *c[3:], off / room, centre, 1.0]
            for off, centre in detours
            for k, c in enumerate(corners[:4])
            for cruise in (_DETOUR_CRUISE if k in _DETOUR_SLOWER else _DETOUR_CRUISE[:1])
        ]
    slope = 1.0 / math.tan(max(tilt, 1e-3))
    boosts = np.array([[*frame[0, :2], slope], [*-frame[0, :2], slope]])
    detour = np.repeat(frame[1:2], _DETOUR.shape[0] if room > 0.0 else 0, axis=0)
    enc = Encoding(
        directions=np.concatenate([np.repeat(frame, 2, axis=0), boosts, detour]),
        along_m=float(frame[0] @ d),
        along_v0_mps=float(v0[0]),
        across_v0_mps=float(v0[1]),
        descent_m=-float(d[2]),
        descent_v0_mps=-float(v0[2]),
        touchdown_mps=touchdown,
        accel_h_mps2=accel_h,
        accel_down_mps2=accel_down,
        accel_up_mps2=max((bounds.thrust_max_n - weight) / m, 0.2),
        speed_h_mps=_DESIGN_MARGIN * bounds.horizontal_speed_max_mps,
        speed_down_mps=_DESIGN_MARGIN * bounds.descent_speed_max_mps,
        climb_ratio=climb_ratio,
        boost_mps2=max(bounds.thrust_max_n - weight / math.cos(tilt), 0.0) * math.sin(tilt) / m,
        boost_slope=slope,
        climb_budget_mps=max(_DESIGN_MARGIN * bounds.climb_speed_max_mps - float(v0[2]), 0.0),
        stop_budget_mps=max(_DESIGN_MARGIN * bounds.descent_speed_max_mps - touchdown, 0.0),
        ramp_s=problem.tuning.horizon.ramp_s,
        gravity_mps2=g,
        turn_rate_radps=bounds.body_rate_max_radps,
        lo=lo,
        hi=hi,
        detour_max_m=room,
        drop_share=accel_down / g if critical else 0.0,
        seeds=np.asarray(corners, dtype=np.float64),
    )
    if critical or enc.detour:
        return enc
    timed = [_drop_after_speed_up(enc, enc.seeds[: analytic + _N_BOOSTED * len(_VERTICAL_VARIANTS)])]
    if sinking:
        timed.append(_drop_after_speed_up(enc, enc.seeds[len(enc.seeds) - len(sinking) :]))
    return replace(enc, seeds=np.concatenate([enc.seeds, *timed]))


def _sink_seeds(
    bounds: PlanBounds,
    weight_n: float,
    g: float,
    accel_h: float,
    climb_ratio: float,
    touchdown_mps: float,
    analytic: list[float],
) -> list[list[float]]:
    """Seeds of a thrust-limited vehicle (it cannot hold level flight at the tilt bound) that reach the bound at
    full thrust by sinking: vertical acceleration ``k a`` per horizontal ``a`` with
    ``k = (T cos(tilt) - W) / (T sin(tilt)) < 0`` (the direct optimum does this). The speed-up sinks; the braking
    either flies level as ``analytic`` does (sharing the thrust with the flare) or, after the flare, sinks too
    (the flare ends early by the braking's width), by no more than a few touchdown speeds."""
    tilt = bounds.tilt_max_rad
    k = (bounds.thrust_max_n * math.cos(tilt) - weight_n) / (bounds.thrust_max_n * math.sin(tilt))
    accel = min(_HI[0], g * math.tan(tilt) / (1.0 - k * math.tan(tilt)) / accel_h)
    sink_lift = max(k, -_SINK_BRAKE_TOUCHDOWNS * touchdown_mps / bounds.horizontal_speed_max_mps) / _MAX_LIFT
    climb = k / max(climb_ratio, 1e-9)
    level = [(analytic[1], 0.0, analytic[_LIFT]), (accel, -1.0, sink_lift)]
    return [
        [accel * f, brake * f, 1.0, 1.0, 1.0, down, up, 0.5, early, 0.0, climb, lift, 0.0, 0.0, 0.0]
        for brake, early, lift in level
        for f in _SEED_SCALES
        for down, up in _VERTICAL_VARIANTS
    ]


def _drop_after_speed_up(enc: Encoding, seeds: FloatArray) -> FloatArray:
    """``seeds`` with the drop into the descent timed to start as the along-track speed-up ends.

    With slack to place the drop in, the direct optimum drops right then; the seeds' fixed delay knot put the drop
    inside a full-tilt speed-up (over-tilted: infeasible seeds, and a search that started from gentler ones).
    """
    latest = seeds.copy()
    latest[:, _DELAY] = 1.0
    p = pulses(enc, latest)
    slack = p.start[:, _DROP]
    out = seeds.copy()
    out[:, _DELAY] = np.clip((p.fall[:, 0] + p.ramp[:, 0]) / np.maximum(slack, 1e-9), 0.0, 1.0)
    return out


def _leg(
    dist: FloatArray,
    v_start: float | FloatArray,
    v_cruise: FloatArray,
    v_end: float | FloatArray,
    a1: FloatArray,
    a2: FloatArray,
    ramp1: float | FloatArray,
    ramp2: float | FloatArray,
    boost1: tuple[FloatArray, FloatArray] | None = None,
    boost2: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Pulse widths and duration of a speed-up / cruise / slow-down leg (a symmetric pulse averages its speeds).

    ``boost1``, ``boost2``: speed change and width of a boost at the very start / end of the leg. It shortens the
    pulse by its speed change, and covers ``dv (w - w_boost) / 2`` more distance than a symmetric pulse would
    (the speed changes early while speeding up, late while braking).
    """
    w1, w2 = np.abs(v_cruise - v_start) / a1 + ramp1, np.abs(v_cruise - v_end) / a2 + ramp2
    extra: FloatArray | float = 0.0
    if boost1 is not None and boost2 is not None:
        (dv1, wb1), (dv2, wb2) = boost1, boost2
        w1, w2 = np.maximum(w1 - dv1 / a1, ramp1), np.maximum(w2 - dv2 / a2, ramp2)
        extra = 0.5 * (dv1 * np.maximum(w1 - wb1, 0.0) + dv2 * np.maximum(w2 - wb2, 0.0))
    coast = np.maximum(dist - 0.5 * (v_start + v_cruise) * w1 - 0.5 * (v_cruise + v_end) * w2 - extra, 0.0) / v_cruise
    return w1, w2, w1 + coast + w2


@dataclass(frozen=True, eq=False)
class Pulses:
    """K trapezoids (P, K): rise from ``start`` over ``ramp``, fall from ``fall`` over ``ramp``.

    A trapezoid is a unit ramp rising at ``start`` minus one rising at ``fall``: 2K rising *edges* (starts, then
    falls). With ``a = max(t - edge, 0)`` and ``b = max(a - ramp, 0)`` an edge's ramp is ``(a - b) / ramp``, its
    integral ``(a^2 - b^2) / (2 ramp)`` and its double integral ``(a^3 - b^3) / (6 ramp)``. Times are (P, 1, E)
    and everything per edge or pulse (P, 2K, E) or (P, K, E); sums over pulses are component-major (P, 3, E).
    """

    t_f: FloatArray  # (P,)
    start: FloatArray
    fall: FloatArray
    ramp: FloatArray

    def corners(self) -> FloatArray:
        """(P, 4 K) every kink of the piecewise-linear force: where ramps begin (rises, falls), then where they end."""
        return np.concatenate([self.start, self.fall, self.start + self.ramp, self.fall + self.ramp], axis=1)

    def slopes(self, corners: FloatArray) -> FloatArray:
        """(P, 2K, 4K) each edge's slope times its ramp (0 or 1) just after the corners where ramps begin and just
        before those where they end: the force's one-sided change into each ramp, where the thrust axis turns."""
        k2 = 2 * self.start.shape[1]
        inside = np.concatenate([np.full(k2, _ONE_SIDED_S), np.full(k2, -_ONE_SIDED_S)])
        d = (corners + inside)[:, None, :] - np.concatenate([self.start, self.fall], axis=1)[..., None]
        ramp = np.concatenate([self.ramp, self.ramp], axis=1)[..., None]
        inner: FloatArray = ((d > 0.0) & (d < ramp)).astype(np.float64)
        return inner

    def edges(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``a`` and ``b`` (P, 2K, E) of every edge at times t (P, 1, E)."""
        ramp = np.concatenate([self.ramp, self.ramp], axis=1)[..., None]
        a = t - np.concatenate([self.start, self.fall], axis=1)[..., None]
        b = a - ramp
        return np.maximum(a, 0.0, out=a), np.maximum(b, 0.0, out=b)

    def per_pulse(self, edge: FloatArray, denominator: float = 1.0) -> FloatArray:
        """Edge terms (P, 2K, E) to pulse values (P, K, E): rise minus fall, over ``denominator`` times the ramp."""
        k = self.start.shape[1]
        out: FloatArray = (edge[:, :k] - edge[:, k:]) / (denominator * self.ramp[..., None])
        return out

    def weights(self, levels: FloatArray, dirs: FloatArray) -> FloatArray:
        """(P, 3, 2K) what each edge adds to the force per unit of its ramp term ``a - b``: level times direction
        over the ramp, negated on the falling edges. Times an edge term (P, 2K, E) it sums the pulses (P, 3, E)."""
        w = np.swapaxes(dirs, 1, 2) * (levels / self.ramp)[:, None, :]
        return np.concatenate([w, -w], axis=2)

    def double_integral(self, t: FloatArray) -> FloatArray:
        """The double integral (P, K, E) of every pulse at times t (P, 1, E): position per unit level."""
        a, b = self.edges(t)
        return self.per_pulse(a * a * a - b * b * b, 6.0)


def pulses(enc: Encoding, genes: FloatArray, t_final: float | None = None) -> Pulses:
    """The pulses of each individual (P, G): six with solved levels, the two boosts, then the detour's four if any.

    ``t_final`` overrides the final time (the fine resample).
    """
    g = genes.T
    ramp = enc.ramp_s
    cruise = g[2] * enc.speed_h_mps
    share = np.maximum(1.0 - (1.0 - g[_LAG]) * g[5] * enc.drop_share, _MIN_SHARE)
    a1, a2, a_c = g[0] * share * enc.accel_h_mps2, g[1] * enc.accel_h_mps2, g[3] * enc.accel_h_mps2
    # horizontal pulses tilt the thrust axis: they ramp slowly enough for the turn-rate bound (small-angle rate)
    # Boosts: thrust beyond level flight along the tilted axis, first while speeding up (until the climb speed is
    # spent) and last while braking (until the descent is stopped); they give the along-track speed changes a
    # head start, so the pulses of the leg are that much shorter.
    b1, b2 = g[_BOOST_START] * enc.boost_mps2, g[_BOOST_END] * enc.boost_mps2
    r1, r2, r_c = (
        np.maximum(ramp, _RAMP_ROOM * a / (enc.gravity_mps2 * enc.turn_rate_radps)) for a in (a1 + b1, a2 + b2, a_c)
    )
    dv_b1 = np.minimum(enc.climb_budget_mps / enc.boost_slope, b1 * np.abs(cruise - enc.along_v0_mps) / a1)
    dv_b2 = np.minimum(enc.stop_budget_mps / enc.boost_slope, b2 * cruise / a2)
    wb1 = r1 + dv_b1 / np.maximum(b1, 1e-9)
    wb2 = r2 + dv_b2 / np.maximum(b2, 1e-9)
    w1, w2, t_h = _leg(
        np.asarray(enc.along_m), enc.along_v0_mps, cruise, 0.0, a1, a2, r1, r2, (dv_b1, wb1), (dv_b2, wb2)
    )
    # climbing while speeding up (the tilt bound then allows more thrust): the descent starts that much higher
    climb = g[_CLIMB] * enc.climb_ratio * np.maximum(cruise - enc.along_v0_mps, 0.0) + enc.boost_slope * dv_b1
    # and braking with an upward push: the flare has that much less to do
    lift = g[_LIFT] * _MAX_LIFT * cruise + enc.boost_slope * dv_b2
    # the flare may end before the braking does (negative early gene), which then sinks the rest of the way
    late = np.maximum(-g[_EARLY], 0.0) * w2
    w1z, w2z, t_v = _leg(
        enc.descent_m + 0.5 * climb * w1 - late * (enc.touchdown_mps + 0.5 * np.minimum(lift, 0.0)),
        enc.descent_v0_mps - climb,
        g[4] * enc.speed_down_mps,
        enc.touchdown_mps + lift,
        g[5] * enc.accel_down_mps2,
        g[6] * enc.accel_up_mps2,
        ramp,
        ramp,
    )
    # the horizontal leg may end early, inside the flare, so that braking and flaring do not share the thrust
    early = np.maximum(g[_EARLY], 0.0) * w2z
    lag = g[_LAG] * w1z  # the speed-up waits this long for the descent's acceleration
    t_f = np.maximum(lag + t_h + early, t_v + late) * (1.0 + g[_STRETCH])
    t_f = t_f if t_final is None else np.full(genes.shape[0], t_final)
    w_c = np.abs(enc.across_v0_mps) / a_c + 2.0 * r_c
    flared = t_f - late  # where the vertical leg ends
    delay = g[_DELAY] * np.maximum(flared - t_v, 0.0)
    zero = np.zeros_like(t_f)
    starts = [lag, t_f - early - w2, zero, t_f - w_c, delay, flared - w2z, lag, t_f - early - np.minimum(wb2, w2)]
    ends = [lag + w1, t_f - early, w_c, t_f, delay + w1z, flared, lag + np.minimum(wb1, w1), t_f - early]
    if enc.detour:
        centre = g[_CENTRE] * t_f
        quarter = 0.5 * g[_SPAN] * np.minimum(centre, t_f - centre)
        for k in range(_DETOUR.shape[0]):
            starts.append(centre + (k - 2) * quarter)
            ends.append(centre + (k - 1) * quarter)
    # along, across and the boosts ramp as the turn-rate bound allows; vertical pulses and the detour: the shortest
    shortest = np.full_like(t_f, ramp)
    detour = [shortest] * (len(starts) - _N_SOLVED - _N_BOOST)
    ramps = np.stack([r1, r2, r_c, r_c, shortest, shortest, r1, r2, *detour], axis=-1)
    start = np.minimum(np.maximum(np.stack(starts, axis=-1), 0.0), t_f[:, None])
    end = np.minimum(np.maximum(np.stack(ends, axis=-1), 0.0), t_f[:, None])
    width = np.maximum(end - start, 2e-6)
    r = np.minimum(ramps, 0.5 * width)
    return Pulses(t_f=t_f, start=start, fall=start + width - r, ramp=r)


def directions(enc: Encoding, genes: FloatArray) -> FloatArray:
    """(P, K, 3) world direction of each pulse; the speed-up pulse climbs by the climb gene, the braking pulse
    (a negative level) pushes up by the lift gene."""
    dirs = np.empty((genes.shape[0], *enc.directions.shape))
    dirs[:] = enc.directions
    dirs[:, 0, 2] = genes[:, _CLIMB] * enc.climb_ratio
    dirs[:, 1, 2] = genes[:, _LIFT] * -_MAX_LIFT
    return dirs


def fixed_levels(enc: Encoding, genes: FloatArray, p: Pulses) -> FloatArray:
    """(P, B) levels of the pulses that are not solved: the boosts, and the detour scaled to peak at its offset."""
    boosts = genes[:, [_BOOST_START, _BOOST_END]] * enc.boost_mps2
    if not enc.detour:
        return boosts
    first = _N_SOLVED + _N_BOOST
    centre = p.start[:, first + 2, None, None]  # (P, 1, 1): where the detour turns back
    peak = p.double_integral(centre)[:, first:, 0] @ _DETOUR  # per unit level
    level = genes[:, _OFFSET] * enc.detour_max_m / np.maximum(peak, 1e-6)
    return np.concatenate([boosts, level[:, None] * _DETOUR], axis=1)


def _solve_levels(m: FloatArray, rhs: FloatArray, fixed: FloatArray) -> FloatArray:
    """All levels (P, K): the solved six from ``m`` (P, 6, K) and ``rhs`` (P, 6), then the fixed ones."""
    rhs = rhs - np.einsum("pik,pk->pi", m[:, :, _N_SOLVED:], fixed)
    sq = m[:, :, :_N_SOLVED]
    scale = np.abs(sq).max(axis=(1, 2), keepdims=True)
    solved = np.linalg.solve(sq + _RIDGE * scale * np.eye(_N_SOLVED), rhs[..., None])[..., 0]
    return np.concatenate([solved, fixed], axis=1)


def _specific_force(problem: Problem, accel: FloatArray, integral: FloatArray, weights: FloatArray) -> FloatArray:
    """``u = a + c v_nd`` (P, 3, E) from the pulses' acceleration ``a`` (P, 3, E) and the edges' ramp integrals
    (P, 2K, E) ``a^2 - b^2``.

    With the drag ``c v`` compensated on the drag-free velocity ``v_nd = v0 + integral(a)``, the vehicle flies
    the drag-free profile exactly, and ``u`` stays linear in the levels.
    """
    decay = decay_rates(problem.vehicle)[:, None]
    u: FloatArray = accel + (weights * (0.5 * decay)) @ integral + decay * problem.v0[:, None]
    return u


def _to_force(problem: Problem, u: FloatArray) -> FloatArray:
    """Thrust vectors (P, 3, E) from specific forces (P, 3, E)."""
    force: FloatArray = problem.vehicle.mass_kg * (u + np.array([[0.0], [0.0], [problem.vehicle.gravity_mps2]]))
    return force


@dataclass(frozen=True, eq=False)
class Flight:
    """A population's flights in continuous time, sampled where the constraints can peak."""

    t_f: FloatArray  # (P,)
    force_n: FloatArray  # (P, E, 3) at every corner, and (last) over the plan's last sample
    turn_rate_radps: FloatArray  # (P, 4K) of the thrust axis at both ends of every ramp, inside the ramp
    position_m: FloatArray  # (P, N + 1, 3) on the grid
    velocity_mps: FloatArray  # (P, N + 1, 3)
    zone_position_m: FloatArray | None = None  # (P, Z + 1, 3) on the zone grid, with keep-out zones


def fly(problem: Problem, enc: Encoding, genes: FloatArray, n_grid: int, n_zone: int = 0) -> Flight:
    """Every individual's flight, levels solved in closed form from the terminal conditions (drag-free kinematics)."""
    pop = genes.shape[0]
    p = pulses(enc, genes)
    dirs = directions(enc, genes)
    t_f = p.t_f[:, None, None]
    # States on the grid (its last point is t_f: the terminal map); forces where they can peak: every corner (the
    # force is piecewise linear, so its magnitude and tilt peak at corners, and the thrust axis turns fastest at
    # one end of a ramp: the turn rate is taken there, with the slope inside the ramp) and the midpoint of the
    # plan's last sample (the touchdown attitude, last so that the terminal check sees it). All of them in one
    # evaluation of the edges.
    n = n_grid + 1
    grid = t_f * (np.arange(n) / n_grid)  # (P, 1, N + 1)
    corners = p.corners()
    k = corners.shape[1]
    last = p.t_f[:, None] - 0.5 * problem.tuning.sample_period_s
    a, b = p.edges(np.concatenate([grid[:, 0], corners, last], axis=1)[:, None, :])
    a2, b2 = a * a, b * b
    integral = a2 - b2
    double = a2[..., :n] * a[..., :n] - b2[..., :n] * b[..., :n]
    area, moment = p.per_pulse(integral[..., n - 1 : n], 2.0), p.per_pulse(double[..., n - 1 :], 6.0)  # at t_f
    across = np.swapaxes(dirs, 1, 2)  # (P, 3, K)
    m = np.concatenate([np.swapaxes(moment, 1, 2) * across, np.swapaxes(area, 1, 2) * across], axis=1)
    rhs = np.concatenate(
        [
            np.broadcast_to(problem.target - problem.p0, (pop, 3)) - problem.v0 * p.t_f[:, None],
            np.broadcast_to(problem.touchdown_velocity_mps - problem.v0, (pop, 3)),
        ],
        axis=1,
    )
    w = p.weights(_solve_levels(m, rhs, fixed_levels(enc, genes, p)), dirs)

    accel = w @ (a[..., n:] - b[..., n:])
    force = _to_force(problem, _specific_force(problem, accel, integral[..., n:], w))
    df = problem.vehicle.mass_kg * (w @ p.slopes(corners) + decay_rates(problem.vehicle)[:, None] * accel[..., :k])
    f_turn = force[..., :k]
    thrust = np.sqrt(np.sum(f_turn * f_turn, axis=1))
    along = np.sum(df * f_turn, axis=1) / thrust  # the change along the thrust axis
    turn = np.sqrt(np.maximum(np.sum(df * df, axis=1) - along * along, 0.0)) / thrust

    vel = problem.v0[:, None] + (0.5 * w) @ integral[..., :n]
    pos = problem.p0[:, None] + problem.v0[:, None] * grid + (w / 6.0) @ double
    zone_pos = None
    if n_zone:
        zone_grid = t_f * (np.arange(n_zone + 1) / n_zone)
        za, zb = p.edges(zone_grid)
        zone_pos = np.swapaxes(
            problem.p0[:, None] + problem.v0[:, None] * zone_grid + (w / 6.0) @ (za * za * za - zb * zb * zb), 1, 2
        )
    return Flight(
        t_f=p.t_f,
        force_n=np.swapaxes(force, 1, 2),
        turn_rate_radps=turn,
        position_m=np.swapaxes(pos, 1, 2),
        velocity_mps=np.swapaxes(vel, 1, 2),
        zone_position_m=zone_pos,
    )


def score(problem: Problem, flight: Flight, bounds: PlanBounds) -> tuple[FloatArray, FloatArray]:
    """Cost (min-time: landing time; min-distance: eq. 23) and constraint penalty (P,) of a population."""
    f = flight.force_n
    horizontal = f[..., 0] * f[..., 0] + f[..., 1] * f[..., 1]  # squared
    n = flight.position_m.shape[1] - 1
    slack = None
    if flight.zone_position_m is not None:
        # between grid points the vehicle is within half a step of one of them: zones need that much more room
        speed = np.max(np.linalg.norm(flight.velocity_mps, axis=-1), axis=-1)
        slack = 0.5 * speed * flight.t_f / (flight.zone_position_m.shape[1] - 1)
    measures = measure(
        bounds,
        thrust_n=np.sqrt(horizontal + f[..., 2] * f[..., 2]),
        tilt_rad=np.arctan2(np.sqrt(horizontal), f[..., 2]),  # the touchdown attitude is last
        body_rate_radps=flight.turn_rate_radps,  # sqrt(p^2 + q^2) >= max(|p|, |q|)
        yaw_rate_radps=None,
        position_m=flight.position_m,
        velocity_mps=flight.velocity_mps,
        keep_out_slack_m=slack,
        keep_out_position_m=flight.zone_position_m,
    )
    if problem.request.cost == "min-time":
        cost = flight.t_f
    else:
        cost = costs.distance_integral(flight.position_m, problem.target, flight.t_f / n)
    return cost, penalty(measures)


def cost_scale(problem: Problem, enc: Encoding) -> float:
    """The cost of the all-out knots (every fraction 1): what the penalty weight is measured in."""
    t_ref = float(pulses(enc, np.minimum(enc.hi, 1.0)[None]).t_f[0])
    if problem.request.cost == "min-time":
        return t_ref
    return 0.5 * t_ref * float(np.sum(np.abs(problem.target - problem.p0))) + 1.0


@dataclass
class Evaluator:
    """Scores populations on the search grid and remembers the best feasible member seen."""

    problem: Problem
    enc: Encoding
    bounds: PlanBounds
    weight: float
    n_grid: int
    n_zone: int
    evaluations: int = 0
    best_x: FloatArray | None = None
    best_cost: float = math.inf

    def __call__(self, genes: FloatArray) -> FloatArray:
        flight = fly(self.problem, self.enc, genes, self.n_grid, self.n_zone)
        cost, pen = score(self.problem, flight, self.bounds)
        self.evaluations += genes.shape[0]
        ok = np.flatnonzero(pen == 0.0)
        if ok.size:
            i = ok[np.argmin(cost[ok])]
            if cost[i] < self.best_cost:
                self.best_cost, self.best_x = float(cost[i]), genes[i].copy()
        return np.asarray(cost + self.weight * pen, dtype=np.float64)


def prepare(problem: Problem) -> tuple[Encoding, Evaluator]:
    """The encoding of a problem and a fresh evaluator of its populations."""
    bounds = search_bounds(problem)
    enc = encoding(problem, bounds)
    scale = cost_scale(problem, enc)
    n_zone = 0
    if problem.request.keep_out:  # a zone grid fine enough that the extra room (half a step's travel) stays small
        t_ref = float(pulses(enc, np.minimum(enc.hi, 1.0)[None]).t_f[0])
        n_zone = math.ceil(t_ref * (1.0 + _HI[_STRETCH]) / _ZONE_GRID_S)
    return enc, Evaluator(problem, enc, bounds, _PENALTY_WEIGHT * scale, problem.tuning.horizon.search_steps, n_zone)


def _polish(evaluate: Evaluator, enc: Encoding, x: FloatArray, fx: float, rounds: int, deadline: Deadline) -> bool:
    """Batched compass search around ``x`` (whose penalized cost is ``fx``): every free coordinate +-step and
    +-step / 2 in one call; the step follows the best move, and is quartered when none improves. Returns whether
    the deadline cut it short."""
    step = _POLISH_STEP * (enc.hi - enc.lo)
    eye = np.eye(x.shape[0])[enc.hi > enc.lo]
    scales = np.repeat(_POLISH_SCALES, 2 * eye.shape[0])
    moves = np.concatenate([eye, -eye] * len(_POLISH_SCALES)) * scales[:, None]
    for _ in range(rounds):
        if deadline.expired():
            return True
        cand = np.clip(x + moves * step, enc.lo, enc.hi)
        f = evaluate(cand)
        i = int(np.argmin(f))
        if f[i] < fx:
            x, fx, step = cand[i], float(f[i]), step * scales[i]
        else:
            step = step * _POLISH_SCALES[-1] ** 2
    return False


def samples(problem: Problem, enc: Encoding, genes: FloatArray) -> tuple[list[int], list[int]]:
    """How many samples the final times of individuals (M, G) take: rounded up, and to the nearest sample."""
    t_f = (pulses(enc, genes).t_f / problem.tuning.sample_period_s).tolist()
    return [max(2, math.ceil(t - 1e-9)) for t in t_f], [max(2, round(t)) for t in t_f]


def finalize(problem: Problem, enc: Encoding, genes: FloatArray, n: int | None = None) -> Trajectory:
    """Resample one individual at the plan's sample period: final time a whole number ``n`` of samples (default:
    rounded up), forces held over each sample (taken at its midpoint) and levels re-solved on that grid, so the
    plan ends exactly."""
    dt = problem.tuning.sample_period_s
    x = genes[None]
    n = samples(problem, enc, x)[0][0] if n is None else n
    p = pulses(enc, x, t_final=n * dt)
    dirs = directions(enc, x)
    t_mid = ((np.arange(n, dtype=np.float64) + 0.5) * dt)[None, None, :]
    a, b = p.edges(t_mid)
    value, integral = a - b, a * a - b * b
    decay = decay_rates(problem.vehicle)
    pf, vf, wp, wv = terminal_map(problem.p0[None], problem.v0[None], np.array([dt]), n, decay)
    # the terminal state per unit level (P, 3, K): the held forces' map is exact
    held = p.per_pulse(value), p.per_pulse(integral, 2.0)
    m_pos, m_vel = (np.swapaxes(dirs * (held[0] @ wt + decay * (held[1] @ wt)), 1, 2) for wt in (wp, wv))
    hold = decay * problem.v0
    rhs = np.concatenate(
        [
            problem.target - pf - np.sum(wp, axis=1) * hold,
            problem.touchdown_velocity_mps - vf - np.sum(wv, axis=1) * hold,
        ],
        axis=1,
    )
    levels = _solve_levels(np.concatenate([m_pos, m_vel], axis=1), rhs, fixed_levels(enc, x, p))
    w = p.weights(levels, dirs)
    force = _to_force(problem, _specific_force(problem, w @ value, integral, w))
    return build_from_thrust_vectors(problem.vehicle, problem.request, force[0].T, dt)


def candidates(best: FloatArray, ranked: FloatArray) -> list[FloatArray]:
    """What to resample, in order, if the best does not survive the fine check: a little slower, then others."""
    out = [best]
    for stretch in (0.01, 0.03):
        slower = best.copy()
        slower[_STRETCH] = min(slower[_STRETCH] + stretch, _HI[_STRETCH])
        out.append(slower)
    out.extend(ranked[1:3])
    return out


def _first_feasible(problem: Problem, enc: Encoding, genes: list[FloatArray]) -> Trajectory:
    """The first candidate whose fine resample meets the real bounds, else the first one (reported as is).

    The best is first tried with its final time rounded to the nearest sample (a hair faster than the search's
    design when it rounds down; the bounds' search margins usually absorb it), then rounded up.
    """
    first: Trajectory | None = None
    up, nearest = samples(problem, enc, np.stack(genes))
    attempts = [(genes[0], nearest[0], False)] if nearest[0] < up[0] else []
    for x, n, rounded_up in [*attempts, *zip(genes, up, [True] * len(genes), strict=True)]:
        traj = finalize(problem, enc, x, n)
        if check_trajectory(problem.bounds, traj, problem.tuning.active_fraction).feasible:
            return traj
        if rounded_up:
            first = first or traj
    assert first is not None
    return first


def search(problem: Problem, deadline: Deadline, rng: np.random.Generator, progress: Progress | None) -> SearchResult:
    cfg = problem.tuning.horizon
    enc, evaluate = prepare(problem)
    # The seeds and random members (enough to fill the population, plus ``scouts`` more) in one batched call; the
    # best of them are the optimizer's initial population, told their known costs.
    n_random = max(cfg.population - enc.seeds.shape[0], 0) + cfg.scouts
    scouts = np.concatenate([enc.seeds, rng.uniform(enc.lo, enc.hi, size=(n_random, enc.lo.shape[0]))])
    scout_cost = evaluate(scouts)
    first = np.argsort(scout_cost, kind="stable")[: cfg.population]
    opt = make_optimizer(
        problem.request.algorithm, enc.lo, enc.hi, cfg.population, cfg.ga, cfg.pso, rng, scouts[first]
    )
    opt.ask()
    opt.tell(scout_cost[first])
    best, stall, stopped = opt.best_cost, 0, deadline.expired()
    # a detour around zones is a real search (the seeds only guess its side and place): it gets more generations;
    # a search that has improved on its initial members may still be walking along a bound: it waits longer
    generations, stall_limit = cfg.max_generations, cfg.stall_generations
    walking_limit = max(stall_limit, cfg.walking_stall_generations)
    if enc.detour:
        generations, stall_limit = cfg.detour_generations, cfg.detour_stall_generations
        walking_limit = stall_limit
    for gen in range(0 if stopped else generations):
        opt.tell(evaluate(opt.ask()))
        if opt.best_cost < best - 1e-3 * min(abs(best), 1e9):
            best, stall, stall_limit = opt.best_cost, 0, walking_limit
        else:
            stall += 1
        if progress is not None:
            progress(min(1.0, (gen + 1) / generations))
        if deadline.expired():
            stopped = True
            break
        if stall >= stall_limit and evaluate.best_x is not None:  # nothing feasible yet: no stall stops the search
            break
    if not stopped:
        if evaluate.best_x is not None:  # the best feasible member: its penalized cost is its cost
            stopped = _polish(evaluate, enc, evaluate.best_x, evaluate.best_cost, cfg.polish_rounds, deadline)
        else:
            stopped = _polish(evaluate, enc, opt.best_x, opt.best_cost, cfg.polish_rounds, deadline)
    search_time = deadline.elapsed_s()
    if progress is not None:
        progress(1.0)
    if evaluate.best_x is None:
        trajectory = finalize(problem, enc, opt.best_x)
    else:
        trajectory = _first_feasible(problem, enc, candidates(evaluate.best_x, opt.ranked()))
    return SearchResult(
        trajectory=trajectory,
        evaluations=evaluate.evaluations,
        generations=opt.generations,
        search_time_s=search_time,
        stopped_by_deadline=stopped,
        notes=() if evaluate.best_x is not None else ("search: no member met every bound on the search grid",),
    )

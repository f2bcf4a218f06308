"""The compiled kernels (nav_core.compiled) against the numpy reference, on random worlds and pair lists.

Field: Phi_i, grad_i, dPhi_i/dq_j, sum_j dPhi_i/dq_j . v_j and the forward-mode rate of grad_i
(field_rate) agree to 1e-12 relative; filter geometry (resolution.nearest_approach): best d2, entry
time and end d2 agree to 1e-12 relative (infinities exactly).  Near zero, a value is compared
against the size of the terms it is a sum of (an absolute floor of 1e-12 x that size): numpy's
SIMD pow/sin/cos differ from the C library's by an ulp now and then, and a sum that cancels keeps
that ulp of its largest term.  The field computes its powers with numpy (compiled.field_forward), so
it is also checked bit for bit, and whole bundled scenarios fly the same trajectories on both kernels.
The parallel variants (NFATC_THREADS > 1) are checked bit for bit against the serial kernels.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("numba", reason="numba is not installed: nav_core.compiled falls back to numpy, nothing to compare")

import numba  # noqa: E402

from nav_core import NFParams, compiled, evaluate_field_pairs, resolution  # noqa: E402
from nav_core import field as nf  # noqa: E402
from nav_core.envelope import RowEnvelope  # noqa: E402
from nav_core.field import field_at_points  # noqa: E402
from nav_core.scenario import build_simulation, bundled_scenarios, load_scenario  # noqa: E402

RTOL = 1e-12
SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def assert_close(got: np.ndarray, ref: np.ndarray, scale: np.ndarray | float, what: str,
                 same_dtype: bool = True) -> None:
    """|got - ref| <= 1e-12 (|ref| + scale) elementwise; inf/nan in the same places."""
    got, ref = np.asarray(got), np.asarray(ref)
    assert got.shape == ref.shape, (what, got.shape, ref.shape)
    assert got.dtype == ref.dtype or not same_dtype, (what, got.dtype, ref.dtype)
    finite = np.isfinite(ref)
    assert np.array_equal(np.isfinite(got), finite), what
    assert np.array_equal(got[~finite], ref[~finite], equal_nan=True), what
    bound = RTOL * (np.abs(ref) + np.broadcast_to(scale, ref.shape))
    err = np.abs(np.where(finite, got, 0.0) - np.where(finite, ref, 0.0))
    bad = finite & ~(err <= bound)
    assert not bad.any(), (what, int(bad.sum()), float(np.max(np.where(finite, err / np.maximum(bound, 1e-300), 0))))


# ---------------------------------------------------------------------------------------------------------
# random worlds for the field
# ---------------------------------------------------------------------------------------------------------

@st.composite
def worlds(draw):
    """Rows and owner-sorted pairs: empty rows, contact (Phi = 1 exactly), overlap, pairs beyond R_s,
    rows in the boundary band and touching the boundary, zero velocities, dist2 given or not."""
    seed = draw(st.integers(0, 2**32 - 1))
    rows = draw(st.integers(0, 40))
    width = draw(st.integers(0, 12))
    k = draw(st.sampled_from([1.0, 2.0, 3.0, 4.0, 2.5, 8.0]))
    buffer = draw(st.sampled_from([0.0, 0.0, 0.3]))
    scale = draw(st.sampled_from([None, 40.0]))
    with_dist2 = draw(st.booleans())
    rng = np.random.default_rng(seed)
    R_w, R_s = 20.0, float(rng.uniform(2.0, 5.0))
    params = NFParams(workspace_radius=R_w, sensing_radius=R_s, k=k, coop_threshold=0.3, coop_max=0.05,
                      separation_buffer=buffer, target_distance_scale=scale)
    radius = rng.uniform(0.2, 0.8, rows)
    rho = np.where(rng.random(rows) < 0.3, rng.uniform(R_w - R_s, R_w - radius), rng.uniform(0, R_w - R_s, rows))
    rho = np.where(rng.random(rows) < 0.05, R_w - radius, rho)                   # touching the boundary
    ang = rng.uniform(-np.pi, np.pi, rows)
    px, py = rho * np.cos(ang), rho * np.sin(ang)
    tx, ty = rng.uniform(-15, 15, (2, rows))
    tx = np.where(rng.random(rows) < 0.05, px, tx)                               # at the target
    counts = rng.integers(0, width + 1, rows) if rows else np.zeros(0, dtype=np.int64)
    counts[rng.random(rows) < 0.3] = 0                                          # rows with no pairs
    owner = np.repeat(np.arange(rows), counts).astype(np.int64)
    P = owner.size
    slot = np.arange(P, dtype=np.int64) - (np.cumsum(counts) - counts).repeat(counts)
    radius_sum = radius[owner] + rng.uniform(0.2, 0.8, P)
    rij = radius_sum + buffer
    kind = rng.random(P)
    dist = np.where(kind < 0.7, rng.uniform(rij, R_s), rng.uniform(R_s, 1.3 * R_s, P))   # beyond R_s too
    dist = np.where(kind > 0.95, rng.uniform(0.5, 1.0, P) * rij, dist)                     # overlap
    theta = rng.uniform(-np.pi, np.pi, P)
    dx, dy = dist * np.cos(theta), dist * np.sin(theta)
    contact = (kind > 0.9) & (kind <= 0.95)
    dx, dy = np.where(contact, rij, dx), np.where(contact, 0.0, dy)                 # |q_i - q_j| = r_ij exactly
    dist2 = dx * dx + dy * dy if with_dist2 else None
    vx, vy = rng.normal(0, 1, (2, rows)) * (rng.random(rows) > 0.1)
    dvx, dvy = rng.normal(0, 1, (2, P)) * (rng.random(P) > 0.1)                     # zero relative velocity
    vjx, vjy = rng.normal(0, 1, (2, P))
    return dict(params=params, args=(px, py, tx, ty, radius, owner, slot, width, dx, dy, radius_sum),
                dist2=dist2, counts=counts, v=(vx, vy), dv=(dvx, dvy), vj=(vjx, vjy))


def both(world):
    args, params = world["args"], world["params"]
    ref = nf.field_kernel_xy_numpy(*args, params, dist2=world["dist2"], counts=world["counts"])
    forward = compiled.field_forward(*args[:7], *args[8:], params, dist2=world["dist2"])
    assert forward is not None
    got = nf.FieldResult(phi=forward["phi"], grad=forward["grad"], obstacle_product=forward["state"][0],
                         boundary=forward["state"][3], primal=nf._CompiledPrimal(forward, args[5]))
    return got, ref


def row_scale(values: np.ndarray) -> np.ndarray:
    """Per row, the size of the row (a component near 0 next to a large one is compared to it)."""
    return np.broadcast_to(np.max(np.abs(values), axis=1, keepdims=True), values.shape)


@SETTINGS
@given(worlds())
def test_field_matches_numpy(world):
    got, ref = both(world)
    assert_close(got.phi, ref.phi, 1e-16, "Phi")
    assert_close(got.obstacle_product, ref.obstacle_product, 1e-16, "G")
    assert_close(got.boundary, ref.boundary, 1e-16, "beta")
    # grad_i = a_N dgamma (q_i - q_di) + a_G grad G + a_beta dbeta q_i: compared with its terms' size
    p = ref.primal
    terms = (np.abs(p.a_N * 2.0 / world["params"].target_scale**2) * np.hypot(p.ox, p.oy)
             + np.abs(p.a_G) * nf._segment_sum(np.abs(p.weight) * np.hypot(p.dx, p.dy), p.owner, p.px.size)
             + np.abs(p.a_beta * p.dbeta_coef) * np.hypot(p.px, p.py))[:, None]
    assert_close(got.grad, ref.grad, np.maximum(row_scale(ref.grad), terms), "grad")
    assert_close(got.grad_other, ref.grad_other, row_scale(ref.grad_other), "dPhi_i/dq_j")
    for name in ("gamma", "G", "beta", "N", "a_G", "a_beta", "a_N", "dGx", "dGy"):
        # (numpy's dGx is int64 zeros when there is no pair at all: bincount of nothing)
        assert_close(getattr(got.primal, name), getattr(ref.primal, name), 1e-16, name, same_dtype=False)
    assert np.array_equal(got.primal.in_band, ref.primal.in_band)
    assert np.array_equal(got.primal.valid, ref.primal.valid)
    # contact or touching the boundary: Phi is exactly 1 in both
    assert np.array_equal(got.phi == 1.0, ref.phi == 1.0)


@SETTINGS
@given(worlds())
def test_rates_match_numpy(world):
    got, ref = both(world)
    params = world["params"]
    vjx, vjy = world["vj"]
    p = ref.primal
    other_terms = np.abs(p.a_G) * nf._segment_sum(np.abs(p.weight) * (np.abs(p.dx * vjx) + np.abs(p.dy * vjy)),
                                                  p.owner, p.px.size)
    assert_close(got.other_rate(vjx, vjy), ref.other_rate(vjx, vjy), other_terms, "sum_j dPhi_i/dq_j . v_j")
    rate_ref = nf.field_rate_numpy(ref, params, *world["v"], *world["dv"])
    rate_got = nf.field_rate(got, params, *world["v"], *world["dv"])
    # the rate is a sum of products of the forward quantities and their rates: compared with the size
    # of the row's rate and of the row's gradient rate-scaled (|grad| |v| / length)
    speed = np.hypot(*world["v"])[:, None] + 1.0
    grad_scale = row_scale(ref.grad) * speed / world["params"].sensing_radius
    assert_close(rate_got, rate_ref, np.maximum(row_scale(rate_ref), grad_scale), "d/dt grad_i")


@SETTINGS
@given(worlds())
def test_field_is_bit_identical_to_numpy(world):
    """The row powers (N^k, D^(-1/k), N^(k-1)) come from numpy, everything else is the reference's
    arithmetic in the reference's order: the compiled field is numpy's bit for bit (k = 1 .. 8,
    integer or not), and so are its rates."""
    got, ref = both(world)
    params = world["params"]
    vjx, vjy = world["vj"]
    pairs = {"Phi": (got.phi, ref.phi), "grad": (got.grad, ref.grad), "dPhi_i/dq_j": (got.grad_other, ref.grad_other),
             "other rate": (got.other_rate(vjx, vjy), ref.other_rate(vjx, vjy)),
             "rate": (nf.field_rate(got, params, *world["v"], *world["dv"]),
                      nf.field_rate_numpy(ref, params, *world["v"], *world["dv"]))}
    for name in ("G", "dGx", "dGy", "beta", "gamma", "f", "df", "N", "A", "D", "D_pow_m1", "a_N", "a_A", "a_G",
                 "a_beta"):
        pairs[name] = (getattr(got.primal, name), np.asarray(getattr(ref.primal, name), dtype=np.float64))
    for name, (g, r) in pairs.items():
        assert np.array_equal(g, r, equal_nan=True), (name, np.flatnonzero(g != r)[:5])


def test_empty_world_and_no_pairs():
    params = NFParams(workspace_radius=20.0, sensing_radius=3.0)
    e = np.zeros(0)
    ei = np.zeros(0, dtype=np.int64)
    for rows in (0, 3):
        px = np.linspace(-5, 5, rows)
        args = (px, px.copy(), px[::-1].copy(), px.copy(), np.full(rows, 0.5), ei, ei, 0, e, e, e)
        ref = nf.field_kernel_xy_numpy(*args, params)
        forward = compiled.field_forward(*args[:7], *args[8:], params)
        assert_close(forward["phi"], ref.phi, 1e-16, "Phi")
        assert_close(forward["grad"], ref.grad, 1e-16, "grad")
        assert np.all(forward["state"][0] == 1.0)                      # G_i = 1 with no close threat
        got = nf.FieldResult(phi=forward["phi"], grad=forward["grad"], obstacle_product=forward["state"][0],
                             boundary=forward["state"][3], primal=nf._CompiledPrimal(forward, ei))
        v = np.ones(rows)
        assert_close(nf.field_rate(got, params, v, v, e, e), nf.field_rate_numpy(ref, params, v, v, e, e), 1e-16,
                     "rate")
        assert_close(got.other_rate(e, e), ref.other_rate(e, e), 1e-16, "other rate")
        assert got.grad_other.shape == (0, 2)


def test_contact_reads_one_exactly():
    """|q_i - q_j| = r_ij (with and without the separation buffer), and a row touching the workspace
    boundary: Phi_i == 1 exactly on both kernels, and the same gradient and rate."""
    for buffer in (0.0, 0.25):
        params = NFParams(workspace_radius=20.0, sensing_radius=3.0, separation_buffer=buffer)
        px = np.array([0.0, 5.0, 19.5, -3.0])
        py = np.array([0.0, 1.0, 0.0, 2.0])
        radius = np.full(4, 0.5)
        owner = np.array([0, 0, 1, 3], dtype=np.int64)
        slot = np.array([0, 1, 0, 0], dtype=np.int64)
        radius_sum = np.full(4, 1.0)
        rij = 1.0 + buffer
        dx = np.array([rij, 2.0, 1.5, 0.0])
        dy = np.array([0.0, 0.5, 0.0, -rij])
        args = (px, py, np.full(4, 7.0), np.full(4, -7.0), radius, owner, slot, 2, dx, dy, radius_sum)
        ref = nf.field_kernel_xy_numpy(*args, params)
        forward = compiled.field_forward(*args[:7], *args[8:], params)
        assert np.array_equal(ref.phi == 1.0, [True, False, True, True])     # row 2: |q| = R_w - r_i
        assert np.array_equal(forward["phi"], ref.phi)
        got = nf.FieldResult(phi=forward["phi"], grad=forward["grad"], obstacle_product=forward["state"][0],
                             boundary=forward["state"][3], primal=nf._CompiledPrimal(forward, owner))
        assert_close(got.grad, ref.grad, row_scale(ref.grad), "grad")
        v, dv = np.array([1.0, -1.0, 0.0, 2.0]), np.array([0.3, 0.0, -1.0, 1.0])
        assert_close(nf.field_rate(got, params, v, v, dv, dv), nf.field_rate_numpy(ref, params, v, v, dv, dv),
                     row_scale(nf.field_rate_numpy(ref, params, v, v, dv, dv)), "rate")


def test_unsorted_pairs_fall_back_to_numpy(monkeypatch):
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    rng = np.random.default_rng(3)
    q = rng.uniform(-8, 8, (30, 2))
    params = NFParams(workspace_radius=20.0, sensing_radius=4.0)
    res = evaluate_field_pairs(q, np.full(30, 0.3), np.ones(30, dtype=np.int64), np.zeros((30, 2)), params)
    pairs = res.pairs
    order = rng.permutation(pairs.size)
    o = pairs.owner[order]
    delta = q[o] - q[pairs.other[order]]
    args = (q[:, 0].copy(), q[:, 1].copy(), np.zeros(30), np.zeros(30), np.full(30, 0.3), o, pairs.slot[order],
            pairs.width, delta[:, 0].copy(), delta[:, 1].copy(), np.full(pairs.size, 0.6), params)
    assert compiled.field_forward(*args[:7], *args[8:-1], params) is None
    with _threads():
        assert compiled.field_forward(*args[:7], *args[8:-1], params, parallel=True) is None
    got = nf.field_kernel_xy(*args)
    assert isinstance(got.primal, nf._Primal)                   # the numpy kernel handled it
    assert_close(got.phi, nf.field_kernel_xy_numpy(*args).phi, 0.0, "Phi")


# ---------------------------------------------------------------------------------------------------------
# the selection and the public entry points
# ---------------------------------------------------------------------------------------------------------

def test_kernel_selection(monkeypatch):
    monkeypatch.delenv(compiled.KERNEL_ENV, raising=False)
    assert compiled.kernel_name() == "numba" and compiled.AVAILABLE
    monkeypatch.setenv(compiled.KERNEL_ENV, "NumPy")
    assert compiled.kernel_name() == "numpy"
    monkeypatch.setenv(compiled.KERNEL_ENV, "fortran")
    with pytest.raises(ValueError, match="NFATC_KERNEL"):
        compiled.kernel_name()
    # numba asked for explicitly but not importable: a clear error; unset: numpy
    monkeypatch.setitem(compiled._numba_status, "tried", True)
    monkeypatch.setitem(compiled._numba_status, "available", False)
    monkeypatch.setitem(compiled._numba_status, "error", "ImportError: No module named 'numba'")
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    with pytest.raises(RuntimeError, match="numba cannot be imported"):
        compiled.kernel_name()
    monkeypatch.delenv(compiled.KERNEL_ENV)
    assert compiled.kernel_name() == "numpy"


def _public(monkeypatch, kernel: str, seed: int):
    monkeypatch.setenv(compiled.KERNEL_ENV, kernel)
    rng = np.random.default_rng(seed)
    n = 60
    q = rng.uniform(-17, 17, (n, 2))
    radius = rng.uniform(0.2, 0.4, n)
    priority = rng.integers(0, 4, n)
    target = rng.uniform(-15, 15, (n, 2))
    params = NFParams(workspace_radius=20.0, sensing_radius=4.0)
    res = evaluate_field_pairs(q, radius, priority, target, params)
    pts = field_at_points(0, rng.uniform(-10, 10, (50, 2)), q, radius, np.full(n, 2), target, params)
    return res, pts


@pytest.mark.parametrize("seed", [1, 2])
def test_public_entry_points_agree_under_both_kernels(monkeypatch, seed):
    a, pa = _public(monkeypatch, "numpy", seed)
    b, pb = _public(monkeypatch, "numba", seed)
    assert isinstance(a.primal, nf._Primal) and isinstance(b.primal, nf._CompiledPrimal)
    assert np.array_equal(a.pairs.owner, b.pairs.owner)
    for x, y in ((a, b), (pa, pb)):
        assert_close(y.phi, x.phi, 1e-16, "Phi")
        assert_close(y.grad, x.grad, row_scale(x.grad), "grad")
        assert_close(y.primal.gamma, x.primal.gamma, 1e-16, "gamma")    # server/figures.py reads it
    with pytest.raises(AttributeError, match="NFATC_KERNEL=numpy"):
        b.primal.loo


def test_extended_precision_stays_on_numpy(monkeypatch):
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    q = np.array([[0.0, 0.0], [1.5, 0.2]], dtype=np.longdouble)
    res = nf.field_kernel(q, np.zeros((2, 2), dtype=np.longdouble), np.full(2, 0.3, dtype=np.longdouble),
                          np.array([0, 1]), np.array([0, 0]), 1, q[[0, 1]] - q[[1, 0]],
                          np.full(2, 0.6, dtype=np.longdouble), NFParams(workspace_radius=20.0, sensing_radius=3.0))
    assert res.phi.dtype == np.longdouble and isinstance(res.primal, nf._Primal)


def test_engine_runs_alike_on_both_kernels(monkeypatch):
    """A short run of a bundled scenario (paper law) flies the same trajectories on both kernels."""
    from nav_core.scenario import build_simulation, load_scenario

    tracks = []
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv(compiled.KERNEL_ENV, kernel)
        sim = build_simulation(load_scenario("stream_crossing"))
        for _ in range(40):
            sim.step()
        tracks.append(sim.world.position.copy())
    scale = np.max(np.abs(tracks[0]))
    assert np.max(np.abs(tracks[0] - tracks[1])) <= 1e-9 * scale


# ---------------------------------------------------------------------------------------------------------
# the filter geometry
# ---------------------------------------------------------------------------------------------------------

@st.composite
def encounters(draw):
    """Own paths from resolution._own_path (horizon 0 for some rows, infinite acceleration limits for
    some), pairs sorted by owner, zero relative velocity, reciprocal pairs, turning threats."""
    seed = draw(st.integers(0, 2**32 - 1))
    R = draw(st.integers(1, 12))
    K = draw(st.integers(1, 9))
    P = draw(st.integers(0, 60))
    use_recip = draw(st.booleans())
    use_turn = draw(st.booleans())
    rng = np.random.default_rng(seed)
    heading = rng.uniform(-np.pi, np.pi, R)
    speed = rng.uniform(100, 250, R)
    unlimited = rng.random(R) < 0.3
    env = RowEnvelope(speed_min=np.full(R, 80.0), speed_max=np.full(R, 300.0),
                      accel=np.where(unlimited, np.inf, rng.uniform(0.5, 2, R)),
                      decel=np.where(unlimited, np.inf, rng.uniform(0.5, 2, R)),
                      bank=np.full(R, np.nan), turn_cap=rng.uniform(0.01, 0.06, R), forward_only=np.ones(R, bool),
                      gravity=None, roll_time=float(rng.choice([0.0, 4.0])))
    horizon = np.where(rng.random(R) < 0.15, 0.0, rng.uniform(20, 300, R))
    cand_heading = heading[:, None] + rng.uniform(-np.pi, np.pi, (R, K))
    cand_heading[:, 0] = heading                                  # keep the heading (no turn)
    cand_speed = np.where(rng.random((R, K)) < 0.3, speed[:, None], rng.uniform(80, 300, (R, K)))
    turn_now = rng.normal(0, 0.01, R)
    own = resolution._own_path(heading, speed, env.turn_cap, cand_heading, cand_speed, env, horizon, np.arange(R),
                               turn_now)
    owner = np.sort(rng.integers(0, R, P))
    dist = rng.uniform(0, 40000, P)
    theta = rng.uniform(-np.pi, np.pi, P)
    dx, dy = dist * np.cos(theta), dist * np.sin(theta)
    vel = (speed * np.cos(heading), speed * np.sin(heading))
    vjx, vjy = rng.normal(0, 200, (2, P))
    same = rng.random(P) < 0.2                                    # zero relative velocity (present motion)
    vjx, vjy = np.where(same, vel[0][owner], vjx), np.where(same, vel[1][owner], vjy)
    need2 = rng.uniform(2000, 10000, P) ** 2
    inside = rng.random(P) < 0.1
    dx = np.where(inside, 0.5 * np.sqrt(need2), dx)              # already inside the margin
    recip = (rng.random(P) < 0.5) if use_recip else None
    threat_turn = None
    if use_turn:
        w = np.where(rng.random(P) < 0.5, 0.0, rng.normal(0, 0.03, P))
        threat_turn = (rng.uniform(-np.pi, np.pi, P), rng.uniform(100, 250, P), w)
    return (own, owner, dx, dy, vjx, vjy, need2, recip, vel if use_recip else None, threat_turn)


@st.composite
def own_path_cases(draw):
    """Rows picked out of a larger set (in any order, some twice), candidates of any heading (beyond
    the 150-deg turn-keeping angle both ways, exactly the present heading) and speed (the present
    one, the band ends, an acceleration limit of 0 or inf), horizons of 0, turns at the cap."""
    seed = draw(st.integers(0, 2**32 - 1))
    M = draw(st.integers(1, 10))
    R = draw(st.integers(1, 12))
    K = draw(st.integers(1, 9))
    rng = np.random.default_rng(seed)
    heading = rng.uniform(-4.0, 4.0, M)
    speed = rng.uniform(-50, 250, M)
    limit = rng.choice([0.0, np.inf, 0.7, 1.5], (2, M), p=[0.1, 0.2, 0.35, 0.35])
    env = RowEnvelope(speed_min=np.full(M, 80.0), speed_max=np.full(M, 300.0), accel=limit[0], decel=limit[1],
                      bank=np.full(M, np.nan), turn_cap=rng.uniform(0.0, 0.06, M), forward_only=np.ones(M, bool),
                      gravity=None, roll_time=float(rng.choice([0.0, 4.0, 7.5])))
    horizon = np.where(rng.random(M) < 0.15, 0.0, rng.uniform(1, 300, M))
    rows = rng.integers(0, M, R)
    cand_heading = heading[rows][:, None] + rng.choice([0.0, np.pi, -np.pi, 2.7, -2.7, 1e-13], (R, K)) \
        + np.where(rng.random((R, K)) < 0.5, rng.uniform(-7, 7, (R, K)), 0.0)
    cand_speed = rng.choice([0, 1, 2], (R, K))
    present, band_end = np.abs(speed[rows])[:, None], rng.choice([80.0, 300.0], (R, K))
    cand_speed = np.select([cand_speed == 0, cand_speed == 1], [present, band_end], rng.uniform(0, 320, (R, K)))
    turn_now = rng.normal(0, 0.01, M) * (rng.random(M) < 0.7)
    if draw(st.booleans()):                                   # one candidate column for every row
        cand_heading, cand_speed = cand_heading[:, :1], cand_speed[:, :1]
    return heading, speed, env.turn_cap, cand_heading, cand_speed, env, horizon, rows, turn_now


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.integers(0, 40), st.sampled_from(["array", "scalar", "none"]))
def test_predicted_offsets_are_bit_identical_to_numpy(seed, P, bias):
    """Pairs closing, opening, at rest (zero relative velocity), a closest approach beyond the
    look-ahead, a direct hit, offsets beyond the sensing edge; the pass-right bias per pair, one for
    all, or none."""
    rng = np.random.default_rng(seed)
    dx, dy = rng.normal(0, 30, (2, P))
    rvx, rvy = rng.normal(0, 0.15, (2, P)) * (rng.random((2, P)) < 0.9)
    hit = rng.random(P) < 0.15                                  # aimed straight at each other
    rvx, rvy = np.where(hit, -dx / 100.0, rvx), np.where(hit, -dy / 100.0, rvy)
    horizon = np.where(rng.random(P) < 0.1, 0.0, rng.uniform(10, 400, P))
    right_bias = {"array": rng.uniform(0, 1, P), "scalar": 0.7, "none": 0.0}[bias]
    case = (dx, dy, rvx, rvy, horizon, float(rng.uniform(5, 60)), right_bias)
    for got, ref in zip(compiled.predicted_offsets(*case), resolution.predicted_offsets(*case)):
        assert got.shape == (P,) and np.array_equal(got, ref)


@SETTINGS
@given(own_path_cases())
def test_own_path_is_bit_identical_to_numpy(case):
    with np.errstate(invalid="ignore", divide="ignore"):         # an acceleration limit of 0: the reference's 0/0
        ref = resolution._own_path(*case)
    got = compiled.own_path(*case)
    flat = lambda path: [path[0], path[1], path[2], *path[3], *path[4], path[5], path[6]]   # noqa: E731
    R, K = case[3].shape
    for name, g, r in zip(("t_mid", "t_end", "T", "mid_x", "mid_y", "end_x", "end_y", "mean_speed", "psi_end"),
                          flat(got), flat(ref)):
        assert g.shape == (R, K) and g.dtype == np.float64, name
        assert np.array_equal(g, np.broadcast_to(r, (R, K)), equal_nan=True), name


@SETTINGS
@given(own_path_cases(), st.integers(0, 2**32 - 1), st.booleans())
def test_command_cost_is_bit_identical_to_numpy(case, seed, with_bearing):
    """The filter's cost of each candidate before its violations (the nominal and the bearing, the
    previous command, the speed terms, turning right, leaving the sector), on the own paths above."""
    heading, speed, turn_cap, cand_heading, cand_speed, env, horizon, rows, turn_now = case
    rng = np.random.default_rng(seed)
    M = heading.shape[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        own = resolution._own_path(*case)
    position = rng.normal(0, 20000, (M, 2))
    inputs = (rows, cand_heading, cand_speed, own, heading, rng.uniform(-7, 7, M), rng.uniform(-4, 4, M),
              rng.uniform(-4, 4, M) if with_bearing else None,
              np.where(rng.random(M) < 0.2, 0.0, rng.uniform(80, 300, M)),
              speed, turn_now, position, np.full(M, 2500.0), float(rng.uniform(10000, 40000)))
    with np.errstate(invalid="ignore"):
        ref = resolution._command_cost(*inputs)
        got = compiled.command_cost(*inputs)
    assert got.shape == np.broadcast_shapes(ref.shape, cand_heading.shape)
    assert np.array_equal(got, np.broadcast_to(ref, got.shape), equal_nan=True)


@SETTINGS
@given(encounters())
def test_nearest_approach_matches_numpy(case):
    ref = resolution.nearest_approach(*case)
    got = compiled.nearest_approach(*case)
    dx, dy, need2 = case[2], case[3], case[6]
    scale = (dx * dx + dy * dy + need2)[:, None]                 # d2 comes out of sums of that size
    for g, r, what in zip(got, ref, ("best d2", "entry", "end d2")):
        assert_close(g, r, scale if what != "entry" else 1e-9, what)


def test_nearest_approach_edge_cases():
    R, K = 2, 3
    env = RowEnvelope(speed_min=np.zeros(R), speed_max=np.full(R, 300.0), accel=np.full(R, np.inf),
                      decel=np.full(R, np.inf), bank=np.full(R, np.nan), turn_cap=np.full(R, 0.03),
                      forward_only=np.ones(R, bool), gravity=None, roll_time=4.0)
    heading = np.zeros(R)
    speed = np.array([150.0, 0.0])
    own = resolution._own_path(heading, speed, env.turn_cap, np.zeros((R, K)), np.tile(speed[:, None], K), env,
                               np.array([0.0, 120.0]), np.arange(R), np.zeros(R))
    owner = np.array([0, 0, 1, 1])
    dx = np.array([5000.0, 100.0, 5000.0, 0.0])
    dy = np.zeros(4)
    vjx = np.array([150.0, 150.0, 0.0, 0.0])                    # zero relative velocity
    vjy = np.zeros(4)
    need2 = np.full(4, 1000.0**2)
    ref = resolution.nearest_approach(own, owner, dx, dy, vjx, vjy, need2)
    got = compiled.nearest_approach(own, owner, dx, dy, vjx, vjy, need2)
    for g, r in zip(got, ref):
        assert np.array_equal(g, r)
    assert np.all(got[1][[0, 2]] == np.inf) and np.all(got[1][[1, 3]] == 0.0)
    empty = np.zeros(0)
    out = compiled.nearest_approach(own, np.zeros(0, dtype=np.int64), empty, empty, empty, empty, empty)
    assert all(a.shape == (0, K) for a in out)


# ---------------------------------------------------------------------------------------------------------
# the filter's fused reduction: compiled.reduce_violations against resolution.reduce_violations
# ---------------------------------------------------------------------------------------------------------

VIOLATION_FIELDS = ("feasible", "conflict_cost", "firm_violated", "end_ratio", "clearance")


class _kernel:
    """NFATC_KERNEL set for a block (hypothesis tests cannot take the function-scoped monkeypatch)."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __enter__(self):
        self.saved = os.environ.get(compiled.KERNEL_ENV)
        os.environ[compiled.KERNEL_ENV] = self.name

    def __exit__(self, *exc):
        if self.saved is None:
            os.environ.pop(compiled.KERNEL_ENV, None)
        else:
            os.environ[compiled.KERNEL_ENV] = self.saved


def _reference(kernel: str, case: tuple):
    """resolution.reduce_violations with its geometry (nearest_approach) on ``kernel``."""
    with _kernel(kernel), np.errstate(invalid="ignore", divide="ignore"):   # horizon 0: the reference's 0/0
        return resolution.reduce_violations(*case)


@st.composite
def violation_cases(draw):
    """Rows of 1..8 owner-sorted pairs, K 1..40 candidates from resolution._own_path (horizon 0 for some
    rows, roll-in delay or none, unlimited acceleration for some), pairs already inside the margin and
    exactly on it, zero relative velocity, firm / reciprocal / threat_turn present or None, turning and
    straight threats."""
    seed = draw(st.integers(0, 2**32 - 1))
    R = draw(st.integers(1, 10))
    K = draw(st.integers(1, 40))
    use_firm = draw(st.booleans())
    use_recip = draw(st.booleans())
    use_turn = draw(st.booleans())
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, 9, R)
    heading = rng.uniform(-np.pi, np.pi, R)
    speed = rng.uniform(100, 250, R)
    unlimited = rng.random(R) < 0.3
    env = RowEnvelope(speed_min=np.full(R, 80.0), speed_max=np.full(R, 300.0),
                      accel=np.where(unlimited, np.inf, rng.uniform(0.5, 2, R)),
                      decel=np.where(unlimited, np.inf, rng.uniform(0.5, 2, R)),
                      bank=np.full(R, np.nan), turn_cap=rng.uniform(0.01, 0.06, R), forward_only=np.ones(R, bool),
                      gravity=None, roll_time=float(rng.choice([0.0, 4.0])))
    horizon_rows = np.where(rng.random(R) < 0.15, 0.0, rng.uniform(20, 300, R))      # horizon 0: every phase empty
    cand_heading = heading[:, None] + rng.uniform(-np.pi, np.pi, (R, K))
    cand_heading[:, 0] = heading                                                    # keep the heading
    cand_speed = np.where(rng.random((R, K)) < 0.3, speed[:, None], rng.uniform(80, 300, (R, K)))
    turn_now = rng.normal(0, 0.01, R)
    own = resolution._own_path(heading, speed, env.turn_cap, cand_heading, cand_speed, env, horizon_rows,
                               np.arange(R), turn_now)
    owner = np.repeat(np.arange(R), counts).astype(np.int64)
    starts = (np.cumsum(counts) - counts).astype(np.int64)
    P = owner.size
    separation = rng.uniform(1500, 9000, P)
    need = separation * (1.0 + rng.choice([0.0, 0.1, 0.5], P))
    dist = np.where(rng.random(P) < 0.5, rng.uniform(0.9, 3.0, P) * need, rng.uniform(0, 40000, P))
    theta = rng.uniform(-np.pi, np.pi, P)
    dx, dy = dist * np.cos(theta), dist * np.sin(theta)
    kind = rng.random(P)
    dx = np.where(kind < 0.12, rng.uniform(0.05, 0.95, P) * need, dx)              # already inside the margin
    dy = np.where(kind < 0.12, 0.0, dy)
    dx, dy = np.where(kind > 0.95, need, dx), np.where(kind > 0.95, 0.0, dy)        # exactly on the margin
    vel = (speed * np.cos(heading), speed * np.sin(heading))
    vjx, vjy = rng.normal(0, 200, (2, P))
    same = rng.random(P) < 0.2                                                      # zero relative velocity
    vjx, vjy = np.where(same, vel[0][owner], vjx), np.where(same, vel[1][owner], vjy)
    horizon = horizon_rows[owner]
    firm = (rng.random(P) < 0.4) if use_firm else None
    recip = (rng.random(P) < 0.5) if use_recip else None
    threat_turn = None
    if use_turn:
        w = np.where(rng.random(P) < 0.5, 0.0, rng.normal(0, 0.03, P))
        threat_turn = (rng.uniform(-np.pi, np.pi, P), rng.uniform(100, 250, P), w)
    return (own, owner, starts, dx, dy, vjx, vjy, need, separation, horizon, firm, recip, vel if use_recip else None,
            threat_turn)


def assert_violations(got, ref, case, exact: bool) -> None:
    """The flags exactly; the costs and minima to 1e-12 (exact: bit for bit, NaN where NaN)."""
    assert type(got) is type(ref)
    for name in VIOLATION_FIELDS:
        g, r = getattr(got, name), getattr(ref, name)
        assert g.shape == r.shape and g.dtype == r.dtype, (name, g.shape, r.shape, g.dtype, r.dtype)
        if exact or r.dtype == np.bool_:
            assert np.array_equal(g, r, equal_nan=True), (name, np.flatnonzero(~((g == r) | (np.isnan(g) & np.isnan(r)))
                                                                           if r.dtype != np.bool_ else g != r))
    if exact:
        return
    need, separation, starts = case[7], case[8], case[2]
    row_sep = np.maximum.reduceat(separation, starts)[:, None]
    assert_close(got.conflict_cost, ref.conflict_cost, 1e-16, "conflict_cost")
    assert_close(got.end_ratio, ref.end_ratio, 1e-16, "end_ratio")
    # nearest approach - r_ij cancels near contact: compared with the size of the distances
    assert_close(got.clearance, ref.clearance, np.maximum.reduceat(need, starts)[:, None] + row_sep, "clearance")


@SETTINGS
@given(violation_cases())
def test_reduce_violations_matches_numpy(case):
    got = compiled.reduce_violations(*case)
    # the reference all on numpy: to 1e-12 (numpy's SIMD sin/cos/pow may differ from libm by an ulp)
    assert_violations(got, _reference("numpy", case), case, exact=False)
    # the reference on the compiled geometry: only the reduction differs, and it is numpy's order
    # (reduceat's first term + pairwise sum of the rest), so bit for bit
    assert_violations(got, _reference("numba", case), case, exact=True)


def test_reduceat_sum_is_numpy_order():
    """np.add.reduceat over axis 0 is not a running sum (numpy 2: first term + the pairwise sum of
    the rest); the kernel's _reduceat_sum reproduces it bit for bit on every run length."""
    rng = np.random.default_rng(11)
    a = rng.standard_normal(600) * 10.0 ** rng.uniform(-8, 8, 600)
    a[::37] = 0.0
    a[5] = -0.0
    for n in range(1, a.size + 1):
        assert compiled._reduceat_sum(a, 0, n) == np.add.reduceat(a[:n, None], [0], axis=0)[0, 0], n
    # a running sum differs: the kernel must not be one
    x = np.array([[1.0], [1e-16], [1e-16]])
    assert np.add.reduceat(x, [0], axis=0)[0, 0] == 1.0 + (1e-16 + 1e-16) != (1.0 + 1e-16) + 1e-16
    assert compiled._reduceat_sum(x[:, 0], 0, 3) == 1.0 + (1e-16 + 1e-16)


def _long_rows_case(rng, counts, K, none_all: bool = False):
    """Hand-built own paths (rows x K) and owner-sorted pairs for edge cases."""
    R = counts.size
    heading = np.zeros(R)
    speed = np.full(R, 150.0)
    env = RowEnvelope(speed_min=np.zeros(R), speed_max=np.full(R, 300.0), accel=np.full(R, 1.0),
                      decel=np.full(R, 1.0), bank=np.full(R, np.nan), turn_cap=np.full(R, 0.03),
                      forward_only=np.ones(R, bool), gravity=None, roll_time=4.0)
    horizon_rows = np.linspace(0.0, 200.0, R)
    own = resolution._own_path(heading, speed, env.turn_cap, rng.uniform(-np.pi, np.pi, (R, K)),
                               np.full((R, K), 150.0), env, horizon_rows, np.arange(R), np.zeros(R))
    owner = np.repeat(np.arange(R), counts).astype(np.int64)
    starts = (np.cumsum(counts) - counts).astype(np.int64)
    P = owner.size
    separation = np.full(P, 5000.0)
    need = separation * 1.1
    dist = rng.uniform(0.3, 4.0, P) * need
    theta = rng.uniform(-np.pi, np.pi, P)
    vjx, vjy = rng.normal(0, 150, (2, P))
    vel = (speed * np.cos(heading), speed * np.sin(heading))
    if none_all:
        return (own, owner, starts, dist * np.cos(theta), dist * np.sin(theta), vjx, vjy, need, separation,
                horizon_rows[owner], None, None, None, None)
    w = np.where(rng.random(P) < 0.5, 0.0, 0.02)
    return (own, owner, starts, dist * np.cos(theta), dist * np.sin(theta), vjx, vjy, need, separation,
            horizon_rows[owner], rng.random(P) < 0.5, rng.random(P) < 0.5, vel,
            (rng.uniform(-np.pi, np.pi, P), np.full(P, 150.0), w))


@pytest.mark.parametrize("none_all", [False, True])
def test_reduce_violations_edge_cases(none_all):
    rng = np.random.default_rng(5)
    # long runs (the pairwise sum's 8-accumulator blocks and its split beyond 128 terms), single pairs
    case = _long_rows_case(rng, np.array([1, 7, 8, 9, 17, 129, 300, 1]), 12, none_all)
    got = compiled.reduce_violations(*case)
    assert_violations(got, _reference("numba", case), case, exact=True)
    assert_violations(got, _reference("numpy", case), case, exact=False)
    assert not got.feasible.all() and got.feasible.any()
    if none_all:
        assert not got.firm_violated.any()
    # own arrays broadcast along the candidates: mean speed (rows, 1) against the (rows, K) turn
    own = list(case[0])
    own[5] = own[5][:, :1].copy()
    case_b = (tuple(own),) + case[1:]
    assert_violations(compiled.reduce_violations(*case_b), _reference("numba", case_b), case_b, exact=True)


def test_reduce_violations_horizon_zero_and_on_the_margin():
    """Horizon 0 and a pair exactly on the margin: the reference's soon = 1 - min(entry, T)/T is 0/0
    there (NaN cost); zero relative velocity; a pair deep inside that holds its distance."""
    R, K = 2, 3
    env = RowEnvelope(speed_min=np.zeros(R), speed_max=np.full(R, 300.0), accel=np.full(R, np.inf),
                      decel=np.full(R, np.inf), bank=np.full(R, np.nan), turn_cap=np.full(R, 0.03),
                      forward_only=np.ones(R, bool), gravity=None, roll_time=4.0)
    heading, speed = np.zeros(R), np.array([150.0, 150.0])
    own = resolution._own_path(heading, speed, env.turn_cap, np.array([[0.0, 1.0, -1.0]] * R),
                               np.tile(speed[:, None], K), env, np.array([0.0, 120.0]), np.arange(R), np.zeros(R))
    owner = np.array([0, 0, 1, 1, 1], dtype=np.int64)
    starts = np.array([0, 2], dtype=np.int64)
    need = np.full(5, 1100.0)
    dx = np.array([1100.0, 5000.0, 1100.0, 300.0, 20000.0])     # on the margin, far; on it, inside, far
    dy = np.zeros(5)
    vjx, vjy = np.full(5, 150.0), np.zeros(5)                   # zero relative velocity (own holds 150 east)
    horizon = np.array([0.0, 0.0, 120.0, 120.0, 120.0])
    case = (own, owner, starts, dx, dy, vjx, vjy, need, need / 1.1, horizon, np.array([1, 0, 0, 1, 0], bool), None,
            None, None)
    got = compiled.reduce_violations(*case)
    ref = _reference("numpy", case)
    assert_violations(got, ref, case, exact=False)
    assert_violations(got, _reference("numba", case), case, exact=True)
    assert np.isnan(ref.conflict_cost[0]).all() and np.isnan(got.conflict_cost[0]).all()   # the reference's 0/0
    assert not got.feasible.any()


def test_reduce_violations_follows_resolution_constants(monkeypatch):
    rng = np.random.default_rng(9)
    case = _long_rows_case(rng, np.array([3, 5, 2]), 6)
    monkeypatch.setattr(resolution, "WORST_WEIGHT", 7.5)
    monkeypatch.setattr(resolution, "FIRM_WEIGHT", 1.25)
    got = compiled.reduce_violations(*case)
    assert_violations(got, _reference("numba", case), case, exact=True)
    base = compiled.reduce_violations(*case)
    monkeypatch.setattr(resolution, "PENALTY_OFFSET", 0.5, raising=False)       # used once resolution names it
    assert not np.array_equal(compiled.reduce_violations(*case).conflict_cost, base.conflict_cost)


def test_reduce_violations_runs_the_kernel_does_not_take():
    """A run that does not advance (np.add.reduceat then takes its first pair) or that mixes owners:
    the kernel reads one owner per run, so the wrapper hands these to the numpy reference."""
    rng = np.random.default_rng(4)
    case = list(_long_rows_case(rng, np.array([2, 3, 2]), 5))
    layouts = {"empty run": (np.array([0, 0, 1, 1, 1, 2, 2]), np.array([0, 2, 2])),
               "mixed owners": (np.array([0, 1, 0, 1, 1, 2, 2]), np.array([0, 2, 5]))}
    for name, (owner, starts) in layouts.items():
        case[1], case[2] = owner.astype(np.int64), starts.astype(np.int64)
        got = compiled.reduce_violations(*case)
        assert_violations(got, _reference("numba", tuple(case)), tuple(case), exact=True)
        assert_violations(got, _reference("numpy", tuple(case)), tuple(case), exact=False)


def test_reduce_violations_bad_runs():
    rng = np.random.default_rng(2)
    case = list(_long_rows_case(rng, np.array([2, 3]), 4))
    case[2] = np.array([0, 5], dtype=np.int64)                  # past the last pair
    for f in (compiled.reduce_violations, resolution.reduce_violations):
        with pytest.raises(IndexError), np.errstate(invalid="ignore", divide="ignore"):
            f(*case)


def _sector_run(monkeypatch, kernel: str, field_kernel: str | None = None, steps: int = 300):
    """Positions after ``steps`` steps of a three-class sector (envelope law) with NFATC_KERNEL=kernel,
    and how often resolution.resolve called the numpy and the compiled reduce_violations;
    field_kernel="numpy" pins the field."""
    from nav_core import generator
    from nav_core.scenario import build_simulation

    monkeypatch.setenv(compiled.KERNEL_ENV, kernel)
    calls = {"compiled": 0, "numpy": 0}

    def counted(name: str, function):
        def wrapper(*args):
            calls[name] += 1
            return function(*args)
        return wrapper

    monkeypatch.setattr(resolution, "reduce_violations", counted("numpy", resolution.reduce_violations))
    monkeypatch.setattr(compiled, "reduce_violations", counted("compiled", compiled.reduce_violations))
    if field_kernel == "numpy":
        monkeypatch.setattr(nf, "_compiled_selected", lambda *arrays: False)
    sim = build_simulation(generator.random_sector(40, seed=1, priorities=(1, 2, 3)))
    assert sim.config.guard.law == "envelope"
    for _ in range(steps):
        sim.step()
    monkeypatch.undo()
    return sim.world.position.copy(), calls


def test_engine_filter_runs_alike_on_both_kernels(monkeypatch):
    """300 steps of a three-class sector, envelope law: the filter on numba (nearest_approach and the
    fused reduce_violations) flies exactly the numpy trajectories.  The field is held on numpy in both
    runs, to check the filter alone (before the compiled field took its powers from numpy, numpy's SIMD
    pow differed from libm's by an ulp in ~5 % of values on AVX-512 machines, and the closed loop
    amplified that ulp of grad Phi to 1e-9 within ~240 steps; test_bundled_scenarios_fly_alike_on_both_kernels
    now flies field and filter together)."""
    a, calls_a = _sector_run(monkeypatch, "numpy", field_kernel="numpy")
    b, calls_b = _sector_run(monkeypatch, "numba", field_kernel="numpy")
    assert calls_a["compiled"] == 0 and calls_a["numpy"] > 100          # the search ran, on numpy
    assert calls_b["numpy"] == 0 and calls_b["compiled"] == calls_a["numpy"]
    assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(a))
    assert np.array_equal(a, b)


# ---------------------------------------------------------------------------------------------------------
# the parallel variants (NFATC_THREADS > 1): bit for bit the serial kernels
# ---------------------------------------------------------------------------------------------------------

PARALLEL_THREADS = min(2, numba.config.NUMBA_NUM_THREADS)   # 1 on a one-core machine: blocks, no threads
# fewer examples than SETTINGS: each parallel call launches threads (slow on a loaded machine), and a
# case only has to reach the block edges, which the tiny blocks of _threads put everywhere
PARALLEL_SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


class _threads:
    """NFATC_THREADS and tiny blocks for a block (hypothesis tests cannot take monkeypatch): a few
    rows or pairs already make many blocks, so the block edges are exercised."""

    def __init__(self, threads: int = PARALLEL_THREADS, rows: int = 3, pairs: int = 5, work: int = 7) -> None:
        self.values = {"BLOCK_ROWS": rows, "BLOCK_PAIRS": pairs, "BLOCK_WORK": work, "PARALLEL_MIN_ROWS": 0}
        self.threads = threads

    def __enter__(self):
        self.saved_env = os.environ.get(compiled.THREADS_ENV)
        self.saved = {name: getattr(compiled, name) for name in self.values}
        os.environ[compiled.THREADS_ENV] = str(self.threads)
        for name, value in self.values.items():
            setattr(compiled, name, value)

    def __exit__(self, *exc):
        for name, value in self.saved.items():
            setattr(compiled, name, value)
        if self.saved_env is None:
            os.environ.pop(compiled.THREADS_ENV, None)
        else:
            os.environ[compiled.THREADS_ENV] = self.saved_env


def test_thread_selection(monkeypatch):
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    limit = numba.config.NUMBA_NUM_THREADS
    for value, expected in (("", 1), ("1", 1), (" 1 ", 1), ("0", limit), ("auto", limit), ("AUTO", limit),
                            (str(limit), limit)):
        monkeypatch.setenv(compiled.THREADS_ENV, value)
        assert compiled.thread_count() == expected, value
    monkeypatch.delenv(compiled.THREADS_ENV)
    assert compiled.thread_count() == 1
    for bad in ("-1", "two", "1.5", "2 threads", str(limit + 1)):
        monkeypatch.setenv(compiled.THREADS_ENV, bad)
        with pytest.raises(ValueError, match="NFATC_THREADS"):
            compiled.thread_count()
        with pytest.raises(ValueError, match="NFATC_THREADS"):
            compiled.use_compiled()              # checked when the compiled kernels are selected
    monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
    assert compiled.use_compiled() is False      # the numpy kernels take no threads


def _variants(call):
    """call(parallel) serial, then with the parallel drivers forced over tiny blocks."""
    serial = call(False)
    with _threads():
        parallel = call(True)
    return serial, parallel


def _assert_identical(a, b, what):
    assert type(a) is type(b), what
    if isinstance(a, dict):
        for key in a:
            if isinstance(a[key], np.ndarray):
                _assert_identical(a[key], b[key], f"{what}[{key}]")
    elif isinstance(a, tuple):
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_identical(x, y, f"{what}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, what
        assert np.array_equal(a, b, equal_nan=True), (what, np.flatnonzero(~((a == b) | (a != a) & (b != b)))[:5])
    else:
        for name in VIOLATION_FIELDS:
            _assert_identical(getattr(a, name), getattr(b, name), f"{what}.{name}")


@PARALLEL_SETTINGS
@given(worlds())
def test_parallel_field_is_bit_identical(world):
    args, params = world["args"], world["params"]
    vjx, vjy = world["vj"]

    def run(parallel):
        forward = compiled.field_forward(*args[:7], *args[8:], params, dist2=world["dist2"], parallel=parallel)
        return (forward, compiled.other_rate(forward, vjx, vjy, parallel=parallel),
                compiled.field_rate(forward, params, *world["v"], *world["dv"], parallel=parallel))

    serial, parallel = _variants(run)
    _assert_identical(serial, parallel, "field")


@PARALLEL_SETTINGS
@given(encounters())
def test_parallel_nearest_approach_is_bit_identical(case):
    serial, parallel = _variants(lambda p: compiled.nearest_approach(*case, parallel=p))
    _assert_identical(serial, parallel, "nearest_approach")


@PARALLEL_SETTINGS
@given(violation_cases())
def test_parallel_reduce_violations_is_bit_identical(case):
    with np.errstate(invalid="ignore", divide="ignore"):
        serial, parallel = _variants(lambda p: compiled.reduce_violations(*case, parallel=p))
    _assert_identical(serial, parallel, "reduce_violations")


def test_parallel_long_runs_and_big_blocks():
    """Rows longer than a block of pairs, and the default block sizes on a world of many blocks."""
    rng = np.random.default_rng(8)
    case = _long_rows_case(rng, np.array([1, 7, 8, 9, 17, 129, 300, 1]), 12)
    with np.errstate(invalid="ignore", divide="ignore"):
        serial, parallel = _variants(lambda p: compiled.reduce_violations(*case, parallel=p))
    _assert_identical(serial, parallel, "reduce_violations")
    q = rng.uniform(-60, 60, (3000, 2))
    params = NFParams(workspace_radius=100.0, sensing_radius=4.0)
    res = evaluate_field_pairs(q, np.full(3000, 0.3), np.ones(3000, dtype=np.int64), np.zeros((3000, 2)), params)
    pairs = res.pairs
    delta = q[pairs.owner] - q[pairs.other]
    args = (q[:, 0].copy(), q[:, 1].copy(), np.zeros(3000), np.zeros(3000), np.full(3000, 0.3), pairs.owner,
            pairs.slot, delta[:, 0].copy(), delta[:, 1].copy(), np.full(pairs.size, 0.6), params)
    assert pairs.size > 4 * compiled.BLOCK_PAIRS and 3000 > 4 * compiled.BLOCK_ROWS
    serial = compiled.field_forward(*args, parallel=False)
    calls = []
    driver = compiled._field_forward_par
    with _threads(rows=compiled.BLOCK_ROWS, pairs=compiled.BLOCK_PAIRS, work=compiled.BLOCK_WORK):
        compiled._field_forward_par = lambda *a: calls.append(1) or driver(*a)
        try:
            compiled.PARALLEL_MIN_ROWS = 3001                    # (_threads restores it)
            compiled.field_forward(*args)                        # 3000 rows: below the minimum, serial
            assert not calls
            compiled.PARALLEL_MIN_ROWS = 3000
            parallel = compiled.field_forward(*args)             # chosen by NFATC_THREADS and the size
            assert calls == [1]
        finally:
            compiled._field_forward_par = driver
    _assert_identical(serial, parallel, "field")


needs_two_threads = pytest.mark.skipif(PARALLEL_THREADS < 2, reason="one core: NFATC_THREADS > 1 is refused")


@needs_two_threads
def test_warm_up_compiles_the_parallel_variant(monkeypatch):
    monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
    monkeypatch.setenv(compiled.THREADS_ENV, str(PARALLEL_THREADS))
    assert compiled.warm_up() > 0.0
    # the drivers the wrappers call (_row_runs_par and _own_velocity_par are linked into them)
    for name in ("_field_forward_par", "_field_finish_par", "_field_rate_par", "_other_rate_par",
                 "_nearest_approach_par", "_reduce_violations_par"):
        assert getattr(compiled, name).signatures, name          # compiled (or loaded from the cache)
    monkeypatch.setenv(compiled.KERNEL_ENV, "numpy")
    assert compiled.warm_up() == 0.0


@needs_two_threads
@pytest.mark.parametrize("law", ["envelope", "paper"])
def test_engine_runs_alike_on_parallel_kernels(monkeypatch, law):
    """A sector of 40 three-class aircraft, 80 steps with NFATC_THREADS > 1 and small blocks: the
    parallel drivers run (the envelope law: field and filter; the paper's law: field and its rates),
    and the trajectories are the serial kernels' bit for bit."""
    from nav_core import generator

    drivers = ("_field_forward_par", "_nearest_approach_par", "_reduce_violations_par") if law == "envelope" else \
        ("_field_forward_par", "_field_rate_par", "_other_rate_par")

    def fly(threads: int):
        monkeypatch.setenv(compiled.KERNEL_ENV, "numba")
        monkeypatch.setenv(compiled.THREADS_ENV, str(threads))
        # compile the drivers before they are wrapped below (run alone, this test would otherwise
        # hand numba the counting wrappers to compile)
        compiled.ensure_compiled(parallel=threads > 1)
        for name, value in (("BLOCK_ROWS", 8), ("BLOCK_PAIRS", 16), ("BLOCK_WORK", 32), ("PARALLEL_MIN_ROWS", 0)):
            monkeypatch.setattr(compiled, name, value)
        calls = dict.fromkeys(drivers, 0)

        def counted(name, function):
            def wrapper(*args):
                calls[name] += 1
                return function(*args)
            return wrapper

        for name in calls:
            monkeypatch.setattr(compiled, name, counted(name, getattr(compiled, name)))
        scenario = generator.random_sector(40, seed=1, priorities=(1, 2, 3))
        scenario = scenario.model_copy(update={"controller": scenario.controller.model_copy(update={"law": law})})
        sim = build_simulation(scenario)
        assert sim.config.guard.law == law
        for _ in range(80):
            sim.step()
        monkeypatch.undo()
        return np.stack([sim.world.position[:, 0], sim.world.position[:, 1], sim.world.heading, sim.world.speed]), calls

    serial, calls_serial = fly(1)
    parallel, calls_parallel = fly(PARALLEL_THREADS)
    assert not any(calls_serial.values())
    assert all(calls_parallel.values()), calls_parallel
    assert np.array_equal(serial, parallel)


@pytest.mark.parametrize("kernel", ["numpy", "numba"])
def test_the_paper_law_flies_alike_in_any_block_size(monkeypatch, kernel):
    """The engine evaluates a law engine.BLOCK_ROWS rows at a time; the trajectories do not depend
    on the block size (the paper's law, 40 three-class aircraft, 40 steps in blocks of 7 rows
    against one block)."""
    from nav_core import engine, generator

    monkeypatch.setenv(compiled.KERNEL_ENV, kernel)
    monkeypatch.setenv(compiled.THREADS_ENV, "1")

    def fly(block_rows: int) -> np.ndarray:
        monkeypatch.setattr(engine, "BLOCK_ROWS", block_rows)
        scenario = generator.random_sector(40, seed=2, priorities=(1, 2, 3))
        scenario = scenario.model_copy(update={"controller": scenario.controller.model_copy(update={"law": "paper"})})
        sim = build_simulation(scenario)
        for _ in range(40):
            sim.step()
        return np.stack([sim.world.position[:, 0], sim.world.position[:, 1], sim.world.heading, sim.world.speed])

    assert np.array_equal(fly(7), fly(4096))


# ---------------------------------------------------------------------------------------------------------
# whole bundled scenarios, numpy against numba
# ---------------------------------------------------------------------------------------------------------

SCENARIO_STEPS = 600
TRAJECTORY_RTOL = 1e-9
# every bundled scenario as written (envelope law for the aircraft, the paper's law for the unicycles),
# and the dense sector and the emergency scene under the paper's law (the chaotic scenes: before the
# field took its powers from numpy they drifted past 1e-9 within 150-300 steps)
SCENARIO_CASES = [(name, None) for name in sorted(bundled_scenarios())] + [("sector_random_50", "paper"),
                                                                           ("emergency_reassign", "paper")]


def _fly_scenario(monkeypatch, kernel: str, name: str, law: str | None, steps: int):
    """Positions, headings, speeds after every step of ``steps`` steps of a bundled scenario flown with
    NFATC_KERNEL=kernel (one thread), the sector size R_w, and how often each field kernel ran."""
    monkeypatch.setenv("NFATC_KERNEL", kernel)
    monkeypatch.delenv("NFATC_THREADS", raising=False)
    calls = {"numpy": 0, "compiled": 0}

    def counted(which, function):
        def wrapper(*args, **kwargs):
            out = function(*args, **kwargs)
            calls[which] += out is not None
            return out
        return wrapper

    monkeypatch.setattr(nf, "field_kernel_xy_numpy", counted("numpy", nf.field_kernel_xy_numpy))
    monkeypatch.setattr(compiled, "field_forward", counted("compiled", compiled.field_forward))
    scenario = load_scenario(name)
    if law is not None:
        scenario = scenario.model_copy(update={"controller": scenario.controller.model_copy(update={"law": law})})
    sim = build_simulation(scenario)
    assert sim.config.guard.law == (law or scenario.controller.law)
    track = []
    for _ in range(steps):
        sim.step()
        w = sim.world
        track.append((w.position.copy(), w.heading.copy(), w.speed.copy()))
    monkeypatch.undo()
    return track, sim.config.params.workspace_radius, calls


@pytest.mark.parametrize("name,law", SCENARIO_CASES, ids=[f"{n}-{law or 'as-written'}" for n, law in SCENARIO_CASES])
def test_bundled_scenarios_fly_alike_on_both_kernels(monkeypatch, name, law):
    """SCENARIO_STEPS steps on numpy and on numba (field and filter): positions within 1e-9 of the
    sector size R_w, headings within 1e-9 rad, speeds within 1e-9 of the largest speed flown, at every
    step (they agree bit for bit on an AVX-512 machine; the tolerance leaves room for a C library whose
    sin/cos differ from numpy's in the filter)."""
    ref, R_w, calls_ref = _fly_scenario(monkeypatch, "numpy", name, law, SCENARIO_STEPS)
    got, _, calls_got = _fly_scenario(monkeypatch, "numba", name, law, SCENARIO_STEPS)
    assert calls_ref["compiled"] == 0 and calls_ref["numpy"] > 0                 # each ran its own field kernel
    assert calls_got["compiled"] > 0 and calls_got["numpy"] == 0
    speed_scale = max(float(np.max(np.abs(s), initial=0.0)) for _, _, s in ref) or 1.0
    for step, ((q0, h0, s0), (q1, h1, s1)) in enumerate(zip(ref, got), start=1):
        assert q0.shape == q1.shape, (step, "the aircraft in flight differ")
        errors = {"position": float(np.max(np.abs(q1 - q0), initial=0.0)) / R_w,
                  "heading": float(np.max(np.abs(np.angle(np.exp(1j * (h1 - h0)))), initial=0.0)),
                  "speed": float(np.max(np.abs(s1 - s0), initial=0.0)) / speed_scale}
        for what, err in errors.items():
            assert err <= TRAJECTORY_RTOL, (f"{name} ({law or 'as written'}): {what} differs by {err:.3g} "
                                            f"(relative) at step {step} of {SCENARIO_STEPS}")

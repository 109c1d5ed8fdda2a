"""Tests of the fixed-structure reduction engine, its baseline and the lpv-reduce command."""

from __future__ import annotations

import json
import subprocess
import sys

import control
import numpy as np
import pytest
import scipy.linalg as sla

from lpv_reduction_ros.core import LFTSystem, mass_spring_damper
from lpv_reduction_ros.core.analysis import certified_l2_bound
from lpv_reduction_ros.core.errors import ConfigError, ModelValidationError, UnstableSystemError
from lpv_reduction_ros.core.interconnections import difference, lower_lft
from lpv_reduction_ros.core.reduction import (ClosedLoopMap, FixedStructureReductor, FixedStructureSynthesis, ReductionSettings,
                                              reduction_generalized_plant,
                                              structure_from_mapping, to_structure, unstructured)
from lpv_reduction_ros.core.linalg import psd_sqrt
from lpv_reduction_ros.core.reduction.optimisers import joint_barrier_terms as jbt
from lpv_reduction_ros.core.reduction.optimisers.hybrid import HybridOptimiser
from lpv_reduction_ros.core.reduction.reductor import _refactor_affine


@pytest.fixture(scope="module")
def small_result():
    """One small unstructured reduction shared by several tests (N = 3, order 2)."""
    G = mass_spring_damper(n_masses=3)
    return G, FixedStructureReductor(G).reduce(2, structure="affine", maxit=8, frozen_points=11)


@pytest.fixture(scope="module")
def small_modal_result():
    G = mass_spring_damper(n_masses=3)
    return G, FixedStructureReductor(G).reduce(2, structure="modal", maxit=8, frozen_points=11)


def _preconditioned_start(n_masses: int, order: int):
    """Engine, map, baseline theta and its bound, with the map preconditioned by that certificate."""
    G = mass_spring_damper(n_masses=n_masses)
    red = FixedStructureReductor(G)
    st = to_structure(red.G, order, "affine")
    K0 = red._start(_refactor_affine(red.baseline(order).reduced), st)
    eng = FixedStructureSynthesis(red.plant, st)
    m = eng.map
    th = eng._theta_of(K0)
    b = certified_l2_bound(m.closed_loop_system(th))
    m.set_preconditioner(np.linalg.inv(psd_sqrt(b.certificate.X)), [psd_sqrt(d) for d in b.certificate.D])
    return st, eng, m, th, b


def _random_lft(rng, nx=3, q=2, nu=1, ny=1):
    from lpv_reduction_ros.core import Block, Parameter
    A = rng.standard_normal((nx, nx)) - 3 * np.eye(nx)
    return LFTSystem(A=A, Bw=0.3 * rng.standard_normal((nx, q)), Bu=rng.standard_normal((nx, nu)),
                     Cv=0.3 * rng.standard_normal((q, nx)), Dvw=np.zeros((q, q)), Dvu=0.2 * rng.standard_normal((q, nu)),
                     Cy=rng.standard_normal((ny, nx)), Dyw=0.2 * rng.standard_normal((ny, q)), Dyu=np.zeros((ny, nu)),
                     parameters=(Parameter("rho_1", -1, 1),), blocks=(Block("rho_1", q),))


def test_generalized_plant_closed_with_K_is_G_minus_K():
    rng = np.random.default_rng(1)
    G = mass_spring_damper(n_masses=3)
    K = _random_lft(rng, nx=2, q=2)
    P = reduction_generalized_plant(G)
    E_lft = lower_lft(P, K, n_meas=G.nu, n_ctrl=G.ny)
    st = unstructured(2, parameters=K.parameters, channels={"rho_1": 2}, parameterization="lft")
    E_map = ClosedLoopMap(P, st.shape).closed_loop_system(K.system_matrix())
    for rho in (-1.0, -0.3, 0.4, 1.0):
        direct = G.freeze([rho]) - K.freeze([rho])
        w = np.logspace(-2, 1, 7)
        ref = np.array([direct(1j * x) for x in w]).ravel()
        for E in (E_lft, E_map):
            Ef = E.freeze([rho])
            got = np.array([Ef(1j * x) for x in w]).ravel()
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_trace_gradients_match_finite_differences():
    """d tr(W F)/d(theta, X, D, G, gamma) of the bound LMI against central differences."""
    rng = np.random.default_rng(2)
    G = mass_spring_damper(n_masses=3)
    P = reduction_generalized_plant(G)
    st = unstructured(2, parameters=G.parameters, channels={"rho_1": 2}, parameterization="lft")
    m = ClosedLoopMap(P, st.shape)
    th = rng.standard_normal(st.shape.theta_shape)
    X = np.eye(m.nx) + 0.1 * rng.standard_normal((m.nx, m.nx)); X = X + X.T
    Dm = np.eye(m.q) + 0.1 * rng.standard_normal((m.q, m.q)); Dm = Dm + Dm.T
    Gm = rng.standard_normal((m.q, m.q)); Gm = Gm - Gm.T
    W = rng.standard_normal((m.lmi_size, m.lmi_size)); W = W + W.T
    gth, gX, gD, gG, gg = m.gradients(W, th, X, Dm, Gm)
    f = lambda t, x, d, g, gam: float(np.sum(W * m.lmi(t, x, d, g, gam)))  # noqa: E731
    h = 1e-6
    for grad, which in ((gth, 0), (gX, 1), (gD, 2), (gG, 3)):
        dirn = rng.standard_normal(grad.shape)
        if which == 1 or which == 2:
            dirn = dirn + dirn.T
        if which == 3:
            dirn = dirn - dirn.T
        args_p = [th, X, Dm, Gm]
        args_m = [th, X, Dm, Gm]
        args_p[which] = args_p[which] + h * dirn
        args_m[which] = args_m[which] - h * dirn
        fd = (f(*args_p, 0.7) - f(*args_m, 0.7)) / (2 * h)
        assert fd == pytest.approx(float(np.sum(grad * dirn)), rel=1e-6, abs=1e-8)
    assert (f(th, X, Dm, Gm, 0.7 + h) - f(th, X, Dm, Gm, 0.7 - h)) / (2 * h) == pytest.approx(gg, rel=1e-6)


@pytest.mark.parametrize("cap", [None, 3.0], ids=["no caps", "trace caps"])
def test_barrier_gradient_matches_finite_differences(cap):
    st, eng, m, th, b = _preconditioned_start(3, 2)
    c = b.certificate
    X, D, Gs = m.to_preconditioned(c.X, list(c.D), list(c.G))
    pk = jbt.Packer(st, m.nx, [blk.size for blk in m.blocks])
    if cap is not None:
        # a tight cap (start: tr X = nx) so that the log(cap - trace) terms carry real weight
        pk.set_caps(cap)
    z = pk.pack(th, X, D, Gs, b.gamma * 1.5)
    # move to a central point first so that finite differences stay feasible
    z, _ = jbt.newton_stage(m, pk, z, 1e-2, b.gamma, maxit=10, fval=lambda zz: jbt.barrier_parts(m, pk, zz, 1e-2, b.gamma)[0])
    f, g, H = jbt.barrier_parts(m, pk, z, 1e-2, b.gamma)
    rng = np.random.default_rng(0)
    d = rng.standard_normal(len(z))
    d /= np.linalg.norm(d)
    # the barrier is steep near the boundary: a small step keeps the difference quotient accurate
    h = 1e-10
    fp = jbt.barrier_parts(m, pk, z + h * d, 1e-2, b.gamma)[0]
    fm = jbt.barrier_parts(m, pk, z - h * d, 1e-2, b.gamma)[0]
    assert (fp - fm) / (2 * h) == pytest.approx(float(g @ d), rel=1e-3)
    # exact Hessian (Gauss-Newton part plus the bilinear curvature) against differences of the gradient
    hg = 1e-8
    gp = jbt.barrier_parts(m, pk, z + hg * d, 1e-2, b.gamma)[1]
    gm = jbt.barrier_parts(m, pk, z - hg * d, 1e-2, b.gamma)[1]
    hd = (gp - gm) / (2 * hg)
    assert np.linalg.norm(hd - H @ d) <= 1e-4 * np.linalg.norm(hd)
    if cap is not None:
        _, Xc, Dc, _, _ = pk.unpack(z)
        assert np.trace(Xc) < cap * m.nx
        # outside the caps the barrier is infinite
        assert not np.isfinite(pk.cap_terms(Xc * 1.01 * cap * m.nx / np.trace(Xc), Dc)[0])
    # the Gauss-Newton part alone is positive semidefinite
    Hgn = jbt.barrier_parts(m, pk, z, 1e-2, b.gamma, exact_hessian=False)[2]
    assert np.linalg.eigvalsh(Hgn)[0] > -1e-8 * np.abs(np.diag(Hgn)).max()


def test_reduction_improves_on_baseline_and_is_certified(small_result):
    G, res = small_result
    assert res.bound.gamma <= res.baseline_bound.gamma * (1 + 1e-9)
    assert res.bound.gamma >= res.frozen_error.max
    # re-certify independently from scratch
    again = certified_l2_bound(difference(G, res.reduced))
    assert again.gamma == pytest.approx(res.bound.gamma, rel=0.05)
    assert again.gamma >= res.frozen_error.max
    # the reduced model is affine: Dvw fixed to zero exactly
    assert np.all(res.reduced.Dvw == 0.0)
    assert len(res.history) >= 1 and all(np.isfinite(r.gamma) for r in res.history)


def test_modal_structure_is_exact_for_every_delta(small_modal_result):
    G, res = small_modal_result
    K = res.reduced
    n = K.nx
    # state channels: Cv = I; feedthrough channels: no state coupling at all
    assert np.array_equal(K.Cv[:n], np.eye(n)) and np.all(K.Cv[n:] == 0.0) and np.all(K.Bw[:, n:] == 0.0)
    assert np.all(K.Dvw == 0.0) and K.nw == n
    for d in np.linspace(-1, 1, 9):
        A = K.frozen_matrices_normalised([d])[0]
        off = A.copy()
        off[:2, :2] = 0.0
        off[2:, 2:] = 0.0
        assert np.all(off == 0.0)
    assert res.bound.gamma >= res.frozen_error.max


def test_fixed_entries_are_respected_by_the_engine():
    G = mass_spring_damper(n_masses=3)
    red = FixedStructureReductor(G)
    st = structure_from_mapping({"order": 2, "blocks": [{"parameter": "rho_1", "size": 3}], "free": {"Dvw": 0, "Dyu": 0}},
                                parameters=red.G.parameters)
    res = red.reduce(2, structure=st, maxit=3, frozen_points=5)
    assert st.violation(res.reduced.system_matrix()) == 0.0


def test_full_order_model_reproduces_G_with_bound_near_zero():
    G = mass_spring_damper(n_masses=2).merged()
    P = reduction_generalized_plant(G)
    st = unstructured(G.nx, parameters=G.parameters, channels={"rho_1": G.nw}, parameterization="affine")
    eng = FixedStructureSynthesis(P, st)
    b = eng.bound(G)
    assert b.gamma < 1e-5


def test_lti_reduction_beats_balanced_truncation_and_respects_hankel_bound():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((6, 6))
    A = A - (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(6)
    B, C = rng.standard_normal((6, 1)), rng.standard_normal((1, 6))
    G = LFTSystem.from_lti(A, B, C, np.zeros((1, 1)))
    red = FixedStructureReductor(G)
    res = red.reduce(2, structure="affine", maxit=10, frozen_points=2)
    hsv = np.sort(control.hsvd(control.ss(A, B, C, 0)))[::-1]
    bt = control.balred(control.ss(A, B, C, 0), 2, method="truncate")
    bt_norm = control.linfnorm(control.ss(A, B, C, 0) - bt)[0]
    assert res.bound.gamma >= hsv[2] * (1 - 1e-6)
    assert res.bound.gamma <= bt_norm * (1 + 1e-3)


def test_bad_input_gives_typed_errors():
    G = mass_spring_damper(n_masses=3)
    red = FixedStructureReductor(G)
    with pytest.raises(ModelValidationError, match="order"):
        red.reduce(6)
    with pytest.raises(ModelValidationError, match="order"):
        red.reduce(0)
    with pytest.raises(ModelValidationError, match="method"):
        red.reduce(2, method="magic")
    with pytest.raises(ConfigError, match="no free entries"):
        structure_from_mapping({"order": 2, "free": {k: 0 for k in ("A", "Bw", "Bu", "Cv", "Dvw", "Dvu", "Cy", "Dyw", "Dyu")}},
                               parameters=red.G.parameters)
    with pytest.raises(ConfigError, match="unknown matrix"):
        structure_from_mapping({"order": 2, "free": {"Q": 0}}, parameters=red.G.parameters)
    unstable = LFTSystem.from_lti([[0.5, 0], [0, -1]], [[1], [1]], [[1, 1]], [[0]])
    with pytest.raises(UnstableSystemError):
        FixedStructureReductor(unstable).reduce(1)
    # barrier settings of the engine are checked before any work
    engine = FixedStructureSynthesis(red.plant, to_structure(G, 2, "affine"))
    start = _refactor_affine(red.baseline(2).reduced)
    for bad in (0.5, float("nan"), True, "100"):
        with pytest.raises(ModelValidationError, match="multiplier_cap"):
            engine.optimise(start, multiplier_cap=bad)
    for bad in (0, 2.5, True):
        with pytest.raises(ModelValidationError, match="first_stage_factor"):
            engine.optimise(start, first_stage_factor=bad)


def test_cli_reduce_writes_complete_folder_and_fails_cleanly(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("model:\n  benchmark: {n_masses: 2}\nreduction:\n  order: 1\n  structure: affine\n  maxit: 3\n  frozen_points: 5\n")
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.reduce", str(cfg), "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert {f.name for f in out.iterdir()} >= {"reduced_model.json", "baseline_model.json", "result.json", "history.csv", "error_sigma.png"}
    res = json.loads((out / "result.json").read_text())
    assert res["summary"]["certified_bound"] >= res["summary"]["frozen_lower_bound"]
    # an order not below the model's: clear error, no folder, no traceback
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  benchmark: {n_masses: 2}\nreduction:\n  order: 4\n")
    out2 = tmp_path / "out2"
    p = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.reduce", str(bad), "--out", str(out2)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "order" in p.stderr and "Traceback" not in p.stderr
    assert not out2.exists() and not [f for f in tmp_path.iterdir() if f.name.startswith(".out2")]
    # existing output folder is refused
    p = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.reduce", str(cfg), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "exists" in p.stderr


def test_multi_start_keeps_the_best_verified_start(small_result):
    G, single = small_result
    multi = FixedStructureReductor(G).reduce(2, structure="affine", maxit=8, frozen_points=11, starts=3, seed=1, perturbation=0.1)
    log = multi.timings["starts"]
    assert len(log) == 3 and log[0]["kind"] == "baseline"
    finals = [e["final_bound"] for e in log if "final_bound" in e]
    assert multi.bound.gamma == pytest.approx(min(finals))
    assert multi.bound.gamma <= single.bound.gamma * (1 + 1e-6)
    with pytest.raises(ModelValidationError, match="starts"):
        FixedStructureReductor(G).reduce(2, starts=0)


def test_dual_based_gradient_matches_finite_differences_of_the_sdp():
    """Envelope theorem: d gamma*/d theta = <Z, dF/dtheta> / tr(Z E) with the LMI's dual Z."""
    st, eng, m, th, b = _preconditioned_start(2, 1)
    gamma, X, D, Gs, Z = HybridOptimiser.sdp_with_dual(eng, th)
    Dm, Gm = sla.block_diag(*D), sla.block_diag(*Gs)
    grads = m.gradients(Z, th, X, Dm, Gm)
    g = st.free_values(grads[0]) / (-grads[4])
    rng = np.random.default_rng(3)
    d = rng.standard_normal(g.shape)
    d /= np.linalg.norm(d)
    h = 1e-4 * np.linalg.norm(st.free_values(th))
    gp = HybridOptimiser.sdp_with_dual(eng, st.theta(st.free_values(th) + h * d))[0]
    gm = HybridOptimiser.sdp_with_dual(eng, st.theta(st.free_values(th) - h * d))[0]
    assert (gp - gm) / (2 * h) == pytest.approx(float(g @ d), rel=2e-2, abs=1e-6 * gamma)


def test_hybrid_method_gives_a_verified_improvement():
    G = mass_spring_damper(n_masses=3)
    res = FixedStructureReductor(G).reduce(2, structure="affine", method="hybrid", maxit=3, frozen_points=5)
    assert res.synthesis.method == "hybrid"
    assert res.bound.gamma <= res.synthesis.initial_gamma * (1 + 1e-9)
    assert res.bound.gamma >= res.frozen_error.max
    assert res.synthesis.n_sdp >= 2


def test_structured_gramians_are_verified_in_numpy():
    from lpv_reduction_ros.core.errors import VerificationError
    from lpv_reduction_ros.core.reduction.balanced import _check_gramian, structured_gramians

    G = mass_spring_damper(n_masses=3, n_rho=2).merged()
    g = structured_gramians(G)
    args = (G.A, G.Bu, G.Cv, G.Dvu, G.Bw, G.Dvw)
    _check_gramian(args, g.P, list(g.Pd), "controllability Gramian")  # the returned one verifies
    with pytest.raises(VerificationError, match="controllability Gramian"):
        _check_gramian(args, 1e-3 * g.P, list(g.Pd), "controllability Gramian")
    with pytest.raises(VerificationError):
        _check_gramian(args, -g.P, list(g.Pd), "controllability Gramian")


def test_further_starts_are_analysed_by_the_riccati_route_unless_sdp_is_asked():
    """Engine revision 11: a start after the first is analysed by the reduction's route (no SDP on the Riccati route)."""
    G = mass_spring_damper(n_masses=3)
    opts = dict(structure="affine", method="riccati", schedule="adaptive", maxit=8, frozen_points=5, starts=2, tv_max_steps=0)
    red = FixedStructureReductor(G)
    new, old = red.reduce(2, **opts), red.reduce(2, starts_analysis="sdp", **opts)
    (first, second), (_, second_old) = new.timings["starts"], old.timings["starts"]
    assert first["kind"] == "baseline" and second["kind"].startswith("frozen balancing")
    assert second["initial_analysis"] == "riccati" and second_old["initial_analysis"] == "engine"
    # the same start, analysed by either route: the same bound to the routes' agreement (0.5 %)
    assert second["initial_bound"] == pytest.approx(second_old["initial_bound"], rel=5e-3)
    assert new.bound.gamma == pytest.approx(min(first["final_bound"], second["final_bound"]))
    with pytest.raises(ModelValidationError, match="starts_analysis"):
        ReductionSettings(starts_analysis="riccati")

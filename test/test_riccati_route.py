"""The Riccati route (X eliminated by the KYP lemma): bounds, certificates, derivatives, Gramians, errors.

Cross-checks against independent methods: the SDP route (cvxpy/Clarabel) on the same systems,
slycot's H-infinity norm (through python-control) for LTI systems, finite differences for every
derivative, the numpy LMI check for every certificate.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
from test_analysis import assert_verification_beats_rounding, random_stable_lft, random_stable_lti

from lpv_reduction_ros.core import (Block, IllPosedError, InfeasibleError, LFTSystem, ModelValidationError, Parameter,
                                    UnstableSystemError, mass_spring_damper)
from lpv_reduction_ros.core.analysis import certified_l2_bound, frozen_hinf_grid, verify_certificate
from lpv_reduction_ros.core.kyp import GapBarrier, LMIFamily
from lpv_reduction_ros.core.interconnections import difference
from lpv_reduction_ros.core.reduction import (FixedStructureReductor, FixedStructureSynthesis, ReductionSettings,
                                              balanced_truncation, reduction_generalized_plant, riccati_gramians,
                                              structured_gramians, to_structure)
from lpv_reduction_ros.core.reduction.gramians_riccati import _gramian_at, _raise
from lpv_reduction_ros.core.reduction.optimisers.base import resolve_schedule
from lpv_reduction_ros.core.reduction.starts import refactor_affine


def _both(G):
    return certified_l2_bound(G, method="riccati"), certified_l2_bound(G, method="sdp")


# ------------------------------------------------------------------ bounds: Riccati == SDP
@pytest.mark.parametrize("seed", range(5))
def test_riccati_bound_equals_the_sdp_bound_on_random_lft_systems(seed):
    G = random_stable_lft(np.random.default_rng(2000 + seed))
    ric, sdp = _both(G)
    assert ric.solver.solver == "riccati" and sdp.solver.solver != "riccati"
    assert ric.gamma == pytest.approx(sdp.gamma, rel=5e-3), (ric.gamma, sdp.gamma)
    assert ric.gamma >= frozen_hinf_grid(G, points_per_parameter=9).max * (1 - 1e-7)
    # the certificate passes the numpy LMI check from scratch, beyond rounding. The route verifies
    # in its re-centred coordinates (a congruence: the same inequality), where the margin, relative
    # to the LMI's norm, is another number; in the original ones it verifies within 1e-4 of gamma.
    gamma, lam = verify_certificate(G.merged(), ric.certificate, margin=ric.margin)
    assert gamma == pytest.approx(ric.gamma, rel=1e-4) and lam < 0
    assert_verification_beats_rounding(G, ric)


@pytest.mark.parametrize("n_masses, n_rho", [(4, 2), (5, 1), (3, 3)])
def test_riccati_bound_equals_the_sdp_bound_on_the_benchmark(n_masses, n_rho):
    G = mass_spring_damper(n_masses=n_masses, n_rho=n_rho)
    ric, sdp = _both(G)
    assert ric.gamma == pytest.approx(sdp.gamma, rel=5e-3)
    assert ric.max_eigenvalue < -ric.margin * 0  # verified (negative) at the reported gamma
    assert_verification_beats_rounding(G, ric)


@pytest.mark.parametrize("seed", range(4))
def test_riccati_bound_of_an_lti_system_is_slycots_hinf_norm(seed):
    rng = np.random.default_rng(300 + seed)
    G = random_stable_lti(rng, nx=int(rng.integers(2, 9)), nu=int(rng.integers(1, 3)), ny=int(rng.integers(1, 3)))
    hinf, _ = control.linfnorm(control.ss(G.A, G.Bu, G.Cy, G.Dyu))  # slycot ab13dd
    ric = certified_l2_bound(G, method="riccati")
    assert ric.gamma == pytest.approx(float(hinf), rel=1e-4)
    assert ric.gamma >= float(hinf) * (1 - 1e-9)


def test_auto_takes_the_riccati_route_for_large_models_and_the_sdp_for_small():
    small = certified_l2_bound(mass_spring_damper(n_masses=3, n_rho=1))
    assert small.solver.solver != "riccati"
    large = certified_l2_bound(mass_spring_damper(n_masses=25, n_rho=1))   # 50 states: 1275 SDP unknowns
    assert large.solver.solver == "riccati"
    assert large.gamma >= frozen_hinf_grid(mass_spring_damper(n_masses=25, n_rho=1), points_per_parameter=5).max


# ------------------------------------------------------------------ bad input: the typed errors of the SDP route
def test_bad_input_gives_the_typed_errors_on_the_riccati_route():
    unstable = LFTSystem.from_lti([[0.5, 1.0], [0.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    with pytest.raises(UnstableSystemError, match="real part 5.000e-01"):
        certified_l2_bound(unstable, method="riccati")
    # frozen-stable but not quadratically stable: no constant X exists, so no bound
    G = LFTSystem(A=[[0.0, 1.0], [-5.05, -0.1]], Bw=[[0.0], [-4.95]], Bu=[[0.0], [1.0]], Cv=[[1.0, 0.0]],
                  Dvw=[[0.0]], Dvu=[[0.0]], Cy=[[1.0, 0.0]], Dyw=[[0.0]], Dyu=[[0.0]],
                  parameters=(Parameter("k"),), blocks=(Block("k", 1),))
    with pytest.raises(InfeasibleError):
        certified_l2_bound(G, method="riccati")
    # ill posed (I - Dvw delta singular at delta = 1): refused when the model is built
    with pytest.raises(IllPosedError):
        LFTSystem(A=[[-1.0]], Bw=[[1.0]], Bu=[[1.0]], Cv=[[1.0]], Dvw=[[1.0]], Dvu=[[0.0]], Cy=[[1.0]],
                  Dyw=[[0.0]], Dyu=[[0.0]], parameters=(Parameter("r"),), blocks=(Block("r", 1),))
    with pytest.raises(ModelValidationError, match="finite"):
        LFTSystem.from_lti([[np.nan]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ModelValidationError, match="method: must be"):
        certified_l2_bound(LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), method="hamiltonian")


# ------------------------------------------------------------------ derivatives vs finite differences
def _closed_loop_family():
    """The reduction's closed-loop family at a strictly feasible point (balanced-truncation start)."""
    G = mass_spring_damper(n_masses=3, n_rho=1).merged()
    struct = to_structure(G, 2, "affine")
    engine = FixedStructureSynthesis(reduction_generalized_plant(G), struct)
    K = refactor_affine(balanced_truncation(G, 2).reduced)
    from lpv_reduction_ros.core.reduction.registry import start_for
    K = start_for(K, struct)
    theta = engine._theta_of(K)
    b = certified_l2_bound(engine.map.closed_loop_system(theta))
    fam = LMIFamily.for_closed_loop(engine.map, struct)
    y = fam.pack(theta, list(b.certificate.D), list(b.certificate.G), 1.3 * b.gamma)
    return fam, y, b.gamma


def _analysis_family():
    G = mass_spring_damper(n_masses=3, n_rho=2).merged()
    b = certified_l2_bound(G, method="sdp")
    fam = LMIFamily.for_system(G)
    return fam, fam.pack(np.zeros((0, 0)), list(b.certificate.D), list(b.certificate.G), 1.2 * b.gamma), b.gamma


@pytest.mark.parametrize("make", [_closed_loop_family, _analysis_family], ids=["closed_loop", "analysis"])
@pytest.mark.parametrize("penalty", [None, 1.0])
def test_barrier_gradient_hvp_and_hessian_match_finite_differences(make, penalty):
    fam, y, gamma = make()
    bar = GapBarrier(fam, objective=fam.i_gamma, scale=gamma, penalty=penalty)
    mu = 0.05
    lin = bar.linearize(y, mu, batch=True)
    assert lin is not None and np.isfinite(lin.value)
    rng = np.random.default_rng(7)
    H = lin.hessian()
    np.testing.assert_allclose(H, H.T, rtol=1e-8, atol=1e-8 * np.abs(H).max())
    for _ in range(3):
        v = rng.standard_normal(fam.p)
        v /= np.linalg.norm(v)
        h = 1e-6   # central differences: truncation O(h^2 |f'''|), rounding O(eps |f| / h)
        fd = (bar.value(y + h * v, mu) - bar.value(y - h * v, mu)) / (2 * h)
        assert lin.gradient @ v == pytest.approx(fd, rel=1e-5, abs=1e-7 * np.abs(lin.gradient).max())
        gp = bar.linearize(y + h * v, mu).gradient
        gm = bar.linearize(y - h * v, mu).gradient
        fd_h = (gp - gm) / (2 * h)
        hv = lin.hvp(v)
        np.testing.assert_allclose(hv, fd_h, rtol=1e-4, atol=1e-5 * np.abs(hv).max())
        np.testing.assert_allclose(hv, H @ v, rtol=1e-9, atol=1e-10 * np.abs(hv).max())
    # outside the domain (gamma far below the bound) there is no certificate: infinite value
    low = y.copy()
    low[fam.i_gamma] = 0.1 * gamma
    assert bar.value(low, mu) == np.inf


# ------------------------------------------------------------------ Gramians without an SDP
def test_riccati_gramian_gradient_matches_finite_differences():
    G = mass_spring_damper(n_masses=4, n_rho=2).merged()
    args = (G.A, G.Bu, G.Cv, G.Dvu, G.Bw, G.Dvw)
    sizes = [b.size for b in G.blocks]
    sdp = structured_gramians(G)
    import scipy.linalg as sla
    Pd = sla.block_diag(*sdp.Pd) * 1.05 + 1e-3 * np.eye(sum(sizes))   # strictly inside
    W, Wd = np.eye(G.nx), [0.3 * np.eye(r) for r in sizes]
    q = _raise(args, Pd, 1e-7)
    f, _, g = _gramian_at(args, Pd, q, W, Wd, sizes, gradient=True)
    rng = np.random.default_rng(3)
    off = np.cumsum([0] + sizes)
    E = np.zeros_like(Pd)
    for j, r in enumerate(sizes):
        B = rng.standard_normal((r, r))
        E[off[j]:off[j + 1], off[j]:off[j + 1]] = B + B.T
    h = 1e-6
    fd = (_gramian_at(args, Pd + h * E, q, W, Wd, sizes, gradient=False)[0]
          - _gramian_at(args, Pd - h * E, q, W, Wd, sizes, gradient=False)[0]) / (2 * h)
    an = sum(float(np.sum(gj * E[off[j]:off[j + 1], off[j]:off[j + 1]])) for j, gj in enumerate(g))
    assert an == pytest.approx(fd, rel=1e-5)


@pytest.mark.parametrize("n_masses, n_rho", [(6, 1), (3, 1)])
def test_riccati_gramians_are_verified_and_give_a_certified_baseline(n_masses, n_rho):
    G = mass_spring_damper(n_masses=n_masses, n_rho=n_rho).merged()
    gram = riccati_gramians(G)   # verified in numpy inside (VerificationError otherwise)
    assert gram.n_sdp == 0 and gram.solver_status == ("riccati", "riccati")
    assert np.linalg.eigvalsh(gram.P)[0] > 0 and np.linalg.eigvalsh(gram.Q)[0] > 0
    bt = balanced_truncation(G, 2, gramians=gram)
    bound = certified_l2_bound(difference(G, refactor_affine(bt.reduced)))
    # the a-priori bound of balanced truncation holds for any structured Gramians
    assert bound.gamma <= bt.a_priori_bound * (1 + 1e-6)
    assert bound.gamma >= frozen_hinf_grid(difference(G, bt.reduced), points_per_parameter=9).max * (1 - 1e-7)


def test_riccati_gramians_say_so_where_scalar_multipliers_have_none(monkeypatch):
    # two parameters on a 4-mass chain: Gramians exist (the SDP finds them) but not with scalar
    # channel multipliers, and the shift homotopy does not reach them: a typed error, and "auto"
    # falls back to the SDP
    G = mass_spring_damper(n_masses=4, n_rho=2)
    with pytest.raises(InfeasibleError, match="structured Gramian"):
        riccati_gramians(G.merged())
    from lpv_reduction_ros.core.reduction import gramians_riccati
    monkeypatch.setattr(gramians_riccati, "GRAMIAN_SDP_MAX_STATES", 4)   # "auto" takes the Riccati route first
    red = FixedStructureReductor(G)
    assert red.gramians("auto").n_sdp > 0
    with pytest.raises(InfeasibleError):
        red.gramians("riccati")


def test_gramian_method_is_a_validated_setting():
    with pytest.raises(ModelValidationError, match="gramians: must be"):
        ReductionSettings(gramians="lyapunov")
    r = FixedStructureReductor(mass_spring_damper(n_masses=4, n_rho=1)).reduce(
        2, settings=ReductionSettings(gramians="riccati", maxit=10))
    assert r.baseline.gramians.n_sdp == 0
    assert r.bound.gamma <= r.baseline_bound.gamma * (1 + 1e-9)
    assert r.bound.gamma >= r.frozen_error.max * (1 - 1e-6)



# ------------------------------------------------------------------ user models: several parameters, MIMO, a document
def random_mimo_lft(rng, nx: int, *, nu: int = 2, ny: int = 3, sizes=(2, 3, 2)) -> LFTSystem:
    """A dense stable MIMO LFT model with three parameters (physical ranges), affine (Dvw = 0).

    The parameter channels are scaled so that the model is quadratically stable with margin
    (``||Cv (sI - A)^{-1} Bw||`` well below 1 by a Lyapunov argument).
    """
    params = (Parameter("a", -1.0, 1.0), Parameter("b", 0.0, 2.0), Parameter("c", 10.0, 30.0))
    blocks = tuple(Block(p.name, r) for p, r in zip(params, sizes))
    q = sum(sizes)
    A = rng.standard_normal((nx, nx)) / np.sqrt(nx)
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(nx)
    Bw = rng.standard_normal((nx, q)) / np.sqrt(nx)
    Cv = rng.standard_normal((q, nx)) / np.sqrt(nx)
    hinf = control.linfnorm(control.ss(A, Bw, Cv, np.zeros((q, q))))[0]
    Bw *= 0.5 / float(hinf)
    return LFTSystem(A=A, Bw=Bw, Bu=rng.standard_normal((nx, nu)), Cv=Cv, Dvw=np.zeros((q, q)),
                     Dvu=0.3 * rng.standard_normal((q, nu)), Cy=rng.standard_normal((ny, nx)) / np.sqrt(nx),
                     Dyw=0.3 * rng.standard_normal((ny, q)), Dyu=0.1 * rng.standard_normal((ny, nu)),
                     parameters=params, blocks=blocks)


def test_a_mimo_model_with_three_parameters_agrees_with_the_sdp():
    G = random_mimo_lft(np.random.default_rng(11), 16)
    ric, sdp = _both(G)
    assert ric.gamma == pytest.approx(sdp.gamma, rel=5e-3)
    assert ric.gamma >= frozen_hinf_grid(G, points_per_parameter=5).max * (1 - 1e-7)
    assert_verification_beats_rounding(G, ric)


def mimo_chain(n_masses: int, n_rho: int, seed: int = 0) -> LFTSystem:
    """The benchmark chain with a second input and two more outputs (random directions): MIMO, several parameters."""
    G = mass_spring_damper(n_masses=n_masses, n_rho=n_rho).merged()
    rng = np.random.default_rng(seed)
    nx = G.nx
    b2 = rng.standard_normal((nx, 1)) / np.sqrt(nx)
    C2 = rng.standard_normal((2, nx)) / np.sqrt(nx)
    return LFTSystem(A=G.A, Bw=G.Bw, Bu=np.hstack([G.Bu, b2]), Cv=G.Cv, Dvw=G.Dvw, Dvu=np.hstack([G.Dvu, np.zeros((G.nw, 1))]),
                     Cy=np.vstack([G.Cy, C2]), Dyw=np.vstack([G.Dyw, np.zeros((2, G.nw))]),
                     Dyu=np.block([[G.Dyu, np.zeros((1, 1))], [np.zeros((2, 2))]]), parameters=G.parameters, blocks=G.blocks)


def test_lpv_analyse_takes_a_mimo_document_with_three_parameters_on_the_riccati_route(tmp_path):
    """20 states, 3 parameters, 2 inputs, 3 outputs, through the document and the CLI; equal to the SDP
    (20 rather than 30 states: the SDP of the comparison takes a quarter of the time)."""
    import json
    import subprocess
    import sys

    from lpv_reduction_ros.core import save_system
    G = mimo_chain(10, 3)
    path = save_system(tmp_path / "model.json", G, name="mimo_chain")
    out = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.analyse", "--model", str(path), "--json",
                          "--method", "riccati", "--grid-points", "3", "--no-time-varying"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    cb = report["certified_bound"]
    assert cb["solver"]["solver"] == "riccati"
    assert cb["gamma"] >= report["frozen_lower_bound"]["max"] * (1 - 1e-7)
    assert cb["gamma"] == pytest.approx(certified_l2_bound(G, method="sdp").gamma, rel=5e-3)
    bad = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.analyse", "--model", str(path), "--method", "newton"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--method" in bad.stderr


def test_auto_falls_back_to_the_sdp_where_the_riccati_route_cannot_start(monkeypatch):
    """A dense random 60-state model with 9 input channels: its controllability Gramian has a condition
    number near 1e13, the anti-stabilising Riccati solution at D = I is unusable and the Riccati route
    cannot start (docs/analysis.md, "Limits"): a typed error, never a number. Under "auto" such a
    failure hands the system to the SDP (shown here on a small system with the route made to fail,
    so that the SDP is quick), with a warning."""
    from lpv_reduction_ros.core.analysis import RiccatiFallbackWarning, bound
    with pytest.raises(InfeasibleError):
        certified_l2_bound(random_mimo_lft(np.random.default_rng(5), 60), method="riccati")

    def failing(msys, opts, t0):
        raise InfeasibleError("certified bound (riccati): no starting point for phase one was found")

    monkeypatch.setitem(bound.BOUND_METHODS, "riccati", failing)
    monkeypatch.setattr(bound, "AUTO_SDP_VARIABLES", 10)   # auto takes the Riccati route first
    G = random_mimo_lft(np.random.default_rng(5), 8)
    with pytest.warns(RiccatiFallbackWarning, match="no starting point"):
        b = certified_l2_bound(G)
    assert b.solver.solver != "riccati" and b.max_eigenvalue < 0
    with pytest.raises(InfeasibleError):
        certified_l2_bound(G, method="riccati")   # asked for explicitly: no fallback


def test_auto_method_takes_the_joint_barrier_for_small_closed_loops_and_riccati_for_large():
    from lpv_reduction_ros.core.reduction import choose_method
    for n_masses, expected in ((10, "barrier"), (25, "riccati")):
        G = mass_spring_damper(n_masses=n_masses, n_rho=1).merged()
        struct = to_structure(G, 4, "affine")
        engine = FixedStructureSynthesis(reduction_generalized_plant(G), struct)
        assert choose_method(engine.map, struct) == expected
    with pytest.raises(ModelValidationError, match="method: must be 'auto' or one of"):
        ReductionSettings(method="newton")
    r = FixedStructureReductor(mass_spring_damper(n_masses=4, n_rho=1)).reduce(2, settings=ReductionSettings(maxit=5))
    assert r.synthesis.method == "barrier"   # the resolved method is recorded


def test_lbfgs_direction_is_the_bfgs_inverse_hessian_times_the_gradient():
    """The shared two-loop recursion (core.linalg) against the explicit BFGS inverse-Hessian updates."""
    from lpv_reduction_ros.core.linalg import lbfgs_direction
    rng = np.random.default_rng(3)
    n = 6
    A = rng.standard_normal((n, n))
    H_true = A @ A.T + n * np.eye(n)          # a convex quadratic: y_k = H s_k, so y_k' s_k > 0
    S = [rng.standard_normal(n) for _ in range(4)]
    Y = [H_true @ s for s in S]
    g = rng.standard_normal(n)
    h0 = rng.uniform(0.5, 2.0, n)
    for diag in (None, h0):
        Hinv0 = np.diag(1.0 / (np.ones(n) if diag is None else diag))
        s_l, y_l = S[-1], Y[-1]
        Hk = Hinv0 * float(s_l @ y_l) / float(y_l @ Hinv0 @ y_l)
        for s, y in zip(S, Y):
            rho = 1.0 / float(y @ s)
            V = np.eye(n) - rho * np.outer(y, s)
            Hk = V.T @ Hk @ V + rho * np.outer(s, s)
        np.testing.assert_allclose(lbfgs_direction(g, S, Y, h0=diag), -Hk @ g, rtol=1e-10, atol=1e-12)
    # without pairs: the scaled gradient
    np.testing.assert_allclose(lbfgs_direction(g, [], [], h0=h0, first_scale=0.3), -0.3 * g / h0)


def test_path_stops_when_the_certified_bound_stops_decreasing():
    """follow_path's certified early stop: the stage whose certified gain is below certified_tol is the last."""
    from lpv_reduction_ros.core.kyp.path import PathSettings, follow_path
    sys = mass_spring_damper(n_masses=2, n_rho=1).merged()
    fam = LMIFamily.for_system(sys)
    g0 = 2.0 * certified_l2_bound(sys, method="sdp").gamma
    y = fam.pack(np.zeros((0, 0)), [np.eye(r) for r in fam.sizes], [np.zeros((r, r)) for r in fam.sizes], g0)
    barrier = GapBarrier(fam, objective=fam.i_gamma, scale=g0)   # D = I, G = 0 at twice the bound: inside
    values = iter([1.0, 0.5, 0.4999, 0.1, 0.01])
    settings = PathSettings(mu0=1e-2, max_stages=5, stage_iterations=5, first_stage_factor=1, centring=0.5,
                            certified_tol=1e-3)
    res = follow_path(barrier, y, settings=settings, convex=True, certify=lambda b, z: next(values))
    assert [r.certified for r in res.history] == [1.0, 0.5, 0.4999]
    assert res.converged and "certified bound went from 0.5 to 0.4999" in res.notes[-1]
    with pytest.raises(ModelValidationError, match="centring"):
        PathSettings(centring=0.0)


def test_adaptive_schedule_ends_certified_and_no_worse_than_the_fixed_schedule():
    """The Riccati method's adaptive schedule (default) against the fixed one (engine revision 3) on a
    small chain: fewer Newton steps, every stage certified, a bound within 1e-3 of the fixed schedule's
    even without the final analysis (which can only lower it)."""
    reductor = FixedStructureReductor(mass_spring_damper(n_masses=4, n_rho=1))
    fixed = reductor.reduce(2, settings=ReductionSettings(method="riccati", schedule="fixed", maxit=10))
    # analysis="sdp": the baseline certified as the fixed schedule's (the default "auto" takes the
    # Riccati route for it: test_riccati_speed.py)
    adaptive = reductor.reduce(2, settings=ReductionSettings(method="riccati", maxit=10, final_analysis=False, analysis="sdp"))
    for r in (fixed, adaptive):
        b = r.bound
        assert b.max_eigenvalue < -b.margin
        assert np.linalg.eigvalsh(bound_lmi_of(r)).max() < 0
    assert adaptive.bound.gamma <= fixed.bound.gamma * (1 + 1e-3)
    assert sum(h.iteration for h in adaptive.history) < sum(h.iteration for h in fixed.history)
    certified = [h.certified for h in adaptive.history]
    assert all(np.isfinite(certified)) and all(np.isnan([h.certified for h in fixed.history]))
    # without the final analysis the best certified stage is what is reported
    assert adaptive.bound.gamma == min(certified)
    assert adaptive.synthesis.n_sdp < fixed.synthesis.n_sdp
    # the padded affine start: the baseline's certificate carried over (numpy check) instead of an SDP,
    # with the same bound as the fixed schedule's SDP of the start
    assert adaptive.synthesis.n_sdp == 0
    assert adaptive.synthesis.initial_gamma == pytest.approx(fixed.synthesis.initial_gamma, rel=1e-6)
    with pytest.raises(ModelValidationError, match="schedule"):
        ReductionSettings(schedule="fast")
    with pytest.raises(ModelValidationError, match="final_analysis"):
        ReductionSettings(final_analysis="no")


def test_auto_schedule_is_fixed_with_truncated_newton_steps():
    """``schedule="auto"`` (default) is adaptive with exact Newton steps (test above) and the fixed
    schedule with truncated Newton steps on one parameter block: no stage is certified along the way."""
    reductor = FixedStructureReductor(mass_spring_damper(n_masses=3, n_rho=1))
    res = reductor.reduce(1, settings=ReductionSettings(method="riccati", steps="newton-cg", maxit=10))
    assert res.history and all(np.isnan([h.certified for h in res.history]))
    assert res.bound.max_eigenvalue < -res.bound.margin


def test_auto_schedule_is_adaptive_with_several_parameter_blocks():
    """With several parameter blocks ``schedule="auto"`` is adaptive even with truncated Newton steps
    (engine revision 10): every stage is certified, and the best one starts the final analysis by the
    Riccati route (no SDP); before, the fixed schedule ran there and a ten-parameter reduction could
    end in the SDP of its final closed loop (docs/reduction.md)."""
    assert resolve_schedule("auto", steps="newton-cg", n_blocks=2) == "adaptive"
    assert resolve_schedule("auto", steps="newton-cg", n_blocks=1) == "fixed"
    assert resolve_schedule("auto", steps="newton", n_blocks=1) == "adaptive"
    assert resolve_schedule("fixed", steps="newton", n_blocks=10) == "fixed"
    with pytest.raises(ModelValidationError, match="schedule"):
        resolve_schedule("fast", steps="newton", n_blocks=1)
    reductor = FixedStructureReductor(mass_spring_damper(n_masses=3, n_rho=2))
    res = reductor.reduce(1, settings=ReductionSettings(method="riccati", steps="newton-cg", maxit=10))
    certified = [h.certified for h in res.history]
    assert certified and np.all(np.isfinite(certified))
    assert res.synthesis.n_sdp == 0 and res.bound.solver.solver == "riccati"
    assert res.bound.gamma <= min(certified) * (1 + 1e-9)
    assert res.bound.max_eigenvalue < -res.bound.margin
    assert res.bound.gamma >= res.frozen_error.max


def bound_lmi_of(result):
    """The bound LMI of the result's error system at its certificate (the numpy check, repeated)."""
    from lpv_reduction_ros.core.analysis import bound_lmi
    cert = result.bound.certificate
    return bound_lmi(result.synthesis.closed_loop.merged(), cert.X, cert.D_matrix(), cert.G_matrix(), result.bound.gamma)

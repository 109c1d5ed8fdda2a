"""The Riccati route of the analysis with several parameters: the factored Hessian-vector products
of :mod:`lpv_reduction_ros.core.analysis.riccati_barrier`, the truncated Newton directions with the
curvature-pair preconditioner (:mod:`lpv_reduction_ros.core.kyp.krylov`) and the n_rho = 10
benchmark bound."""

from __future__ import annotations

import numpy as np
import pytest

from lpv_reduction_ros.core.analysis import RiccatiSettings, bound_from_certificate, certified_l2_bound
from lpv_reduction_ros.core.analysis.riccati_barrier import AnalysisBarrier, AnalysisLinearization
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.errors import ModelValidationError
from lpv_reduction_ros.core.kyp import GapBarrier, LMIFamily
from lpv_reduction_ros.core.kyp.krylov import CurvatureMemory, truncated_cg
from lpv_reduction_ros.core.kyp.path import group_diagonal
from lpv_reduction_ros.core.linalg import LBFGSInverse, lbfgs_direction


@pytest.fixture(scope="module")
def sdp_certificate():
    G = mass_spring_damper(n_masses=6, n_rho=3).merged()
    return G, certified_l2_bound(G, method="sdp")


def _family(sdp_certificate, slack: bool):
    """A strictly feasible point near the optimum (the SDP's multipliers, 1.2 times its gamma)."""
    G, b = sdp_certificate
    fam = LMIFamily.for_system(G, slack=slack)
    D, Gs = list(b.certificate.D), list(b.certificate.G)
    y = fam.pack(np.zeros((0, 0)), D, Gs, 1.2 * b.gamma, 0.01) if slack else fam.pack(np.zeros((0, 0)), D, Gs, 1.2 * b.gamma)
    return fam, y


@pytest.mark.parametrize("slack", [False, True], ids=["bound", "phase_one"])
@pytest.mark.parametrize("penalty", [None, 1.0])
def test_factored_hvp_equals_the_generic_one_and_finite_differences(sdp_certificate, slack, penalty):
    fam, y = _family(sdp_certificate, slack)
    objective = fam.i_slack if slack else fam.i_gamma
    mu = 0.05
    generic = GapBarrier(fam, objective=objective, scale=10.0, penalty=penalty).linearize(y, mu)
    bar = AnalysisBarrier(fam, objective=objective, scale=10.0, penalty=penalty)
    lin = bar.linearize(y, mu)
    assert isinstance(lin, AnalysisLinearization) and generic is not None
    np.testing.assert_allclose(lin.gradient, generic.gradient, rtol=1e-12, atol=1e-14)
    rng = np.random.default_rng(5)
    for _ in range(3):
        v = rng.standard_normal(fam.p)
        v /= np.linalg.norm(v)
        hv = lin.hvp(v)
        np.testing.assert_allclose(hv, generic.hvp(v), rtol=1e-9, atol=1e-11 * np.abs(hv).max())
        h = 1e-6
        fd = (bar.linearize(y + h * v, mu).gradient - bar.linearize(y - h * v, mu).gradient) / (2 * h)
        np.testing.assert_allclose(hv, fd, rtol=1e-4, atol=1e-5 * np.abs(hv).max())
    # re-centred coordinates keep the factored products
    T = np.diag(rng.uniform(0.5, 2.0, fam.nx))
    S = [np.diag(rng.uniform(0.5, 2.0, r)) for r in fam.sizes]
    assert isinstance(bar.with_family(fam, T, S), AnalysisBarrier)


def test_factored_products_are_not_used_with_trace_caps(sdp_certificate):
    fam, y = _family(sdp_certificate, False)
    lin = AnalysisBarrier(fam, objective=fam.i_gamma, scale=10.0, cap=1e6).linearize(y, 0.05)
    assert lin is not None and not isinstance(lin, AnalysisLinearization)


def test_compact_lbfgs_inverse_equals_the_two_loop_recursion():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((40, 40))
    H = A @ A.T + np.eye(40)
    S = [rng.standard_normal(40) for _ in range(9)]
    Y = [H @ s for s in S]
    h0 = rng.uniform(0.5, 3.0, 40)
    for r in rng.standard_normal((3, 40)):
        np.testing.assert_allclose(LBFGSInverse(S, Y, h0=h0)(r), -lbfgs_direction(r, S, Y, h0=h0), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(LBFGSInverse(S[:1], Y[:1])(r), -lbfgs_direction(r, S[:1], Y[:1]), rtol=1e-10, atol=1e-12)


def test_preconditioned_truncated_newton_direction_is_the_newton_direction(sdp_certificate):
    """The conjugate gradients with the curvature pairs of a previous solve as preconditioner solve
    the Newton system of the exact Hessian (the generic one, column by column from the family), in
    fewer products than with the diagonal alone; their pairs are the factored products."""
    fam, y = _family(sdp_certificate, False)
    mu = 1e-3
    bar = AnalysisBarrier(fam, objective=fam.i_gamma, scale=10.0, penalty=1.0)
    lin = bar.linearize(y, mu)
    H = lin.hessian()
    g = lin.gradient
    exact = -np.linalg.solve(H, g)
    M = group_diagonal(bar, y, mu, g, samples=4, hvp=lin.hvp)
    pairs = []
    d0, n0 = truncated_cg(lin.hvp, g, M, lam=0.0, maxit=10 * fam.p, tol=1e-10, pairs=pairs)
    np.testing.assert_allclose(d0, exact, rtol=1e-6, atol=1e-8 * np.abs(exact).max())
    s, hs = pairs[len(pairs) // 2]
    np.testing.assert_allclose(hs, H @ s, rtol=1e-8, atol=1e-10 * np.abs(hs).max())
    memory = CurvatureMemory(100, 30)
    memory.add(pairs)
    assert len(memory.S) == min(30, len(pairs))
    g2 = g + 0.1 * np.abs(g).max() * np.random.default_rng(0).standard_normal(fam.p)   # another right-hand side
    d1, n1 = truncated_cg(lin.hvp, g2, M, lam=0.0, maxit=10 * fam.p, tol=1e-10, precondition=memory.preconditioner(M))
    np.testing.assert_allclose(d1, -np.linalg.solve(H, g2), rtol=1e-6, atol=1e-8 * np.abs(d1).max())
    _, n2 = truncated_cg(lin.hvp, g2, M, lam=0.0, maxit=10 * fam.p, tol=1e-10)
    assert n1 < n2, (n1, n2)


@pytest.mark.parametrize("field, value", [("centring", 0.0), ("centring", float("nan")), ("cg_memory", -1),
                                          ("cg_memory", 1.5), ("cg_pairs", 0),
                                          ("phase_one_depth", 0.0), ("phase_one_depth", True),
                                          ("final_gamma_raises", (1e-4, 1e-6)), ("final_gamma_raises", [1e-6]),
                                          ("final_gamma_raises", (0.0,)), ("keep_failed_recentring", 1)])
def test_riccati_settings_reject_bad_preconditioner_options(field, value):
    with pytest.raises(ModelValidationError, match=field):
        RiccatiSettings(**{field: value})


def test_ten_parameter_benchmark_bound_equals_the_sdp_bound():
    G = mass_spring_damper(n_masses=10, n_rho=10)
    ric = certified_l2_bound(G, method="riccati")
    sdp = certified_l2_bound(G, method="sdp")
    assert ric.solver.solver == "riccati"
    assert ric.gamma == pytest.approx(sdp.gamma, rel=5e-3), (ric.gamma, sdp.gamma)
    # the truncated Newton steps with the curvature-pair preconditioner (the route above 300
    # multiplier entries: N >= 25 with ten parameters) reach the same bound
    cg = certified_l2_bound(G, method="riccati", riccati=RiccatiSettings(steps="newton-cg"))
    assert cg.gamma == pytest.approx(sdp.gamma, rel=5e-3), (cg.gamma, sdp.gamma)
    assert cg.gamma >= 3.0901699 * (1 - 1e-7)
    again_cg = bound_from_certificate(G, cg.certificate, margin=cg.margin)
    assert again_cg.gamma == pytest.approx(cg.gamma, rel=1e-4) and again_cg.max_eigenvalue < 0
    # never below the frozen lower bound: every spring softest is the n_rho = 1 chain at rho = -1
    assert ric.gamma >= 3.0901699 * (1 - 1e-7)
    # the certificate verifies again from scratch (numpy, in the coordinates it balances: its LMI
    # is tight in gamma-independent directions, where the margin relative to ||F|| of the raw
    # coordinates is not met although the raw LMI is negative definite)
    again = bound_from_certificate(G, ric.certificate, margin=ric.margin)
    assert again.gamma == pytest.approx(ric.gamma, rel=1e-4) and again.max_eigenvalue < 0


def test_curvature_pairs_are_carried_exactly_through_a_recentring(sdp_certificate):
    """A re-centring (``D~ = S^-T D S^-1``) changes the barrier only by a constant: its gradient and
    Hessian-vector products in the new coordinates are the old ones mapped by
    ``LMIFamily.congruence`` (directions primal, products dual), which is how the path carries the
    curvature pairs of one stage into the next (``RiccatiSettings.cg_carry``)."""
    from lpv_reduction_ros.core.analysis.certificate import Scaling
    from lpv_reduction_ros.core.analysis.riccati import recentre_step

    G, _ = sdp_certificate
    fam, y = _family(sdp_certificate, False)
    mu = 0.01
    bar = AnalysisBarrier(fam, objective=fam.i_gamma, scale=10.0, penalty=1.0)
    rng = np.random.default_rng(11)
    lin = bar.linearize(y, mu)    # the SDP's multipliers: D far from I, so the map is not the identity
    assert lin is not None
    scaling = Scaling(T=np.eye(G.nx), S=[np.eye(b.size) for b in G.blocks])
    _, fam2, y2, _, step = recentre_step(G, fam, y, scaling)
    lin2 = bar.with_family(fam2, step.T, step.S).linearize(y2, mu)
    assert lin2 is not None
    np.testing.assert_allclose(lin2.gradient, fam2.congruence(lin.gradient, step.S, dual=True)[0], rtol=1e-7,
                               atol=1e-9 * np.abs(lin2.gradient).max())
    V = rng.standard_normal((3, fam.p))
    moved = fam2.congruence(V, step.S, dual=False)
    assert not np.allclose(moved, V)
    np.testing.assert_allclose(fam2.congruence(lin.gradient, step.S, dual=True)[0] @ moved.T, lin.gradient @ V.T, rtol=1e-10)
    for v, v2 in zip(V, moved):
        hv2 = lin2.hvp(v2)
        np.testing.assert_allclose(hv2, fam2.congruence(lin.hvp(v), step.S, dual=True)[0], rtol=1e-6,
                                   atol=1e-8 * np.abs(hv2).max())
    with pytest.raises(ModelValidationError, match="cg_carry"):
        RiccatiSettings(cg_carry=1)


@pytest.mark.parametrize("dvw", [0.0, 0.1], ids=["affine", "rational"])
def test_structured_products_equal_the_dense_ones_with_feedthrough(dvw):
    """The structured product (``RiccatiSettings.structured_products``) uses the non-zero columns of
    ``[Dvw, Dvd]`` (here Dvd != 0, and Dvw != 0 in the rational case) and a dense ``R^-1`` where
    ``Dzw != 0`` couples the channels with the gamma slots: it equals the dense factored product and
    the generic one."""
    from lpv_reduction_ros.core import Block, LFTSystem, Parameter

    rng = np.random.default_rng(7)
    nx, q, nu, ny = 6, 5, 2, 2
    A = rng.standard_normal((nx, nx)) / np.sqrt(nx)
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(nx)
    params = (Parameter("a", -1.0, 1.0), Parameter("b", -1.0, 1.0))
    G = LFTSystem(A=A, Bw=0.3 * rng.standard_normal((nx, q)) / np.sqrt(nx), Bu=rng.standard_normal((nx, nu)),
                  Cv=0.3 * rng.standard_normal((q, nx)) / np.sqrt(nx), Dvw=dvw * rng.standard_normal((q, q)),
                  Dvu=0.3 * rng.standard_normal((q, nu)), Cy=rng.standard_normal((ny, nx)) / np.sqrt(nx),
                  Dyw=0.3 * rng.standard_normal((ny, q)), Dyu=0.1 * rng.standard_normal((ny, nu)),
                  parameters=params, blocks=(Block("a", 2), Block("b", 3))).merged()
    b = certified_l2_bound(G, method="sdp")
    fam = LMIFamily.for_system(G)
    y = fam.pack(np.zeros((0, 0)), list(b.certificate.D), list(b.certificate.G), 1.2 * b.gamma)
    mu = 0.05
    lin = AnalysisBarrier(fam, objective=fam.i_gamma, scale=10.0, penalty=1.0).linearize(y, mu)
    generic = GapBarrier(fam, objective=fam.i_gamma, scale=10.0, penalty=1.0).linearize(y, mu)
    assert isinstance(lin, AnalysisLinearization) and lin._cols.size >= nu and not lin._ri_blocks
    assert AnalysisBarrier(fam, objective=fam.i_gamma, structured=False).with_family(fam, np.eye(nx), [np.eye(2), np.eye(3)]) \
        .structured is False
    for v in rng.standard_normal((3, fam.p)):
        hv = lin.hvp_structured(v)
        np.testing.assert_allclose(hv, lin.hvp_dense(v), rtol=1e-9, atol=1e-11 * np.abs(hv).max())
        np.testing.assert_allclose(hv, generic.hvp(v), rtol=1e-8, atol=1e-10 * np.abs(hv).max())


def test_carried_pairs_and_structured_products_give_the_revision_8_bound(sdp_certificate):
    """The truncated Newton path with the pairs carried and the structured products (engine revision 9)
    and with both off (revision 8) certify the same bound as the SDP within 0.5 %, each certificate
    verified again from scratch."""
    G, sdp = sdp_certificate
    for settings in (RiccatiSettings(steps="newton-cg"),
                     RiccatiSettings(steps="newton-cg", cg_carry=False, structured_products=False)):
        b = certified_l2_bound(G, method="riccati", riccati=settings)
        assert b.solver.solver == "riccati"
        assert b.gamma == pytest.approx(sdp.gamma, rel=5e-3) and b.gamma >= sdp.gamma * (1 - 1e-4), (b.gamma, sdp.gamma)
        again = bound_from_certificate(G, b.certificate, margin=b.margin)
        assert again.gamma == pytest.approx(b.gamma, rel=1e-4) and again.max_eigenvalue < 0


def test_ten_parameter_error_system_whose_path_ends_near_a_singular_R_is_certified():
    """Issue 11: the error system of the saved ten-parameter lft_riccati model (about 12 s).

    The path ends where the smallest eigenvalue of ``-R`` is about ``4e-7`` (the LMI nearly tight at
    infinite frequency); after the last re-centring the anti-stabilising Riccati solution failed its
    symmetry check there and the route raised VerificationError. The end point's gamma is now raised
    by ``1e-6`` (``RiccatiSettings.final_gamma_raises``) before the final bisection. The SDP route
    gives 0.1119534 on this system (127 s CPU, not run here).
    """
    from pathlib import Path

    from lpv_reduction_ros.core import difference
    from lpv_reduction_ros.core.analysis import frozen_hinf_grid
    from lpv_reduction_ros.core.document import load_system

    repo = Path(__file__).resolve().parent.parent
    K = load_system(repo / "bench/results/models/N10_nrho10_order4_lft_riccati.json").system
    E = difference(mass_spring_damper(n_masses=10, n_rho=10), K)
    ric = certified_l2_bound(E, method="riccati")
    assert ric.solver.solver == "riccati"
    assert ric.gamma == pytest.approx(0.1119534, rel=5e-3), ric.gamma
    again = bound_from_certificate(E, ric.certificate, margin=ric.margin)
    assert again.gamma == pytest.approx(ric.gamma, rel=1e-4) and again.max_eigenvalue < 0
    # never below a frozen lower bound (the nominal model and the two extreme corners)
    lo = np.array([p.lo for p in E.parameters])
    hi = np.array([p.hi for p in E.parameters])
    frozen = frozen_hinf_grid(E, np.vstack([lo, 0.5 * (lo + hi), hi]))
    assert ric.gamma >= frozen.max * (1 - 1e-7), (ric.gamma, frozen.max)

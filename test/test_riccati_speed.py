"""The Riccati reduction route without SDPs (issue 11): the real block-diagonal Lyapunov solver,
the warm-started Riccati analysis, and reductions whose baseline and final analysis use no SDP.

Cross-checks: scipy's Lyapunov solver, the SDP route on the same systems, the numpy LMI check of
every certificate.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from lpv_reduction_ros.core import ModelValidationError, mass_spring_damper
from lpv_reduction_ros.core.analysis import bound_lmi, certified_l2_bound
from lpv_reduction_ros.core.analysis.riccati_warm import warm_riccati_bound
from lpv_reduction_ros.core.kyp.lyapunov import BlockLyapunovSolver, real_block_diagonalisation
from lpv_reduction_ros.core.interconnections import difference
from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings
from lpv_reduction_ros.core.reduction.fixed_structure import analysis_route


def _shifted(rng, n, sign):
    A = rng.standard_normal((n, n))
    return sign * (A - (np.max(np.linalg.eigvals(A).real) + 0.3) * np.eye(n))


@pytest.mark.parametrize("n", [1, 2, 3, 7, 12])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_block_lyapunov_solver_equals_scipy(n, sign):
    """Stable (stabilising closed loop) and anti-stable (anti-stabilising) matrices, odd and even
    numbers of real eigenvalues (the padded dimension), stacks and the adjoint equation."""
    rng = np.random.default_rng(n)
    A = _shifted(rng, n, sign)
    M = rng.standard_normal((5, n, n))
    M = M + np.swapaxes(M, 1, 2)
    solver = BlockLyapunovSolver(A)
    assert solver.fallback is None
    X = solver.solve(M)
    for k in range(5):
        np.testing.assert_allclose(X[k], sla.solve_continuous_lyapunov(A.T, -M[k]), rtol=1e-9, atol=1e-10 * np.abs(X[k]).max())
    Y = solver.adjoint(M[0])
    np.testing.assert_allclose(Y, sla.solve_continuous_lyapunov(A, M[0]), rtol=1e-9, atol=1e-10 * np.abs(Y).max())


def test_block_lyapunov_solver_falls_back_to_schur_for_a_defective_matrix():
    # a Jordan block: no eigenvector basis; the Schur method still solves it
    A = -np.eye(4) + np.diag(np.ones(3), 1)
    assert real_block_diagonalisation(A) is None
    M = np.eye(4)[None]
    solver = BlockLyapunovSolver(A)
    assert solver.fallback is not None
    np.testing.assert_allclose(solver.solve(M)[0], sla.solve_continuous_lyapunov(A.T, -M[0]), rtol=1e-10)


def _loose_bound(G):
    """A verified certificate at D = I, G = 0 (only gamma and X optimal for them): loose for the chain."""
    from lpv_reduction_ros.core.analysis import L2Bound, SolverStats
    from lpv_reduction_ros.core.analysis.riccati import riccati_certificate
    from lpv_reduction_ros.core.kyp import LMIFamily
    fam = LMIFamily.for_system(G)
    y = fam.pack(np.zeros((0, 0)), [np.eye(r) for r in fam.sizes], [np.zeros((r, r)) for r in fam.sizes], 1e3)
    gamma, lam, cert = riccati_certificate(G, fam, y, margin=1e-9)
    stats = SolverStats(solver="test", status="verified", iterations=0, solve_time=0.0, setup_time=0.0, objective=gamma)
    return L2Bound(gamma=gamma, certificate=cert, max_eigenvalue=lam, margin=1e-9, solver=stats, wall_time=0.0)


def test_warm_riccati_bound_improves_a_loose_certificate_to_the_sdp_bound():
    """Started from a verified but loose certificate (D = I, G = 0: 2.74 against the SDP's 0.127 on a
    balanced-truncation error), the warm path ends within 0.5 % of the SDP bound, verified in numpy."""
    from lpv_reduction_ros.core.reduction import balanced_truncation
    from lpv_reduction_ros.core.reduction.starts import refactor_affine
    G3 = mass_spring_damper(n_masses=3, n_rho=1).merged()
    G = difference(G3, refactor_affine(balanced_truncation(G3, 2).reduced)).merged()
    sdp = certified_l2_bound(G, method="sdp")
    loose = _loose_bound(G)
    assert loose.gamma > 10 * sdp.gamma
    warm = warm_riccati_bound(G, loose, stages=4, gap0=1e-1)
    assert warm.gamma < loose.gamma and warm.solver.status == "verified (warm start)"
    assert warm.gamma == pytest.approx(sdp.gamma, rel=5e-3)
    c = warm.certificate
    assert np.linalg.eigvalsh(bound_lmi(G, c.X, c.D_matrix(), c.G_matrix(), warm.gamma)).max() < 0
    assert warm.max_eigenvalue < -warm.margin


def test_analysis_route_resolution_and_validation():
    assert analysis_route("riccati", "auto", "auto") == "riccati"
    assert analysis_route("riccati", "adaptive", "auto") == "riccati"
    assert analysis_route("riccati", "fixed", "auto") == "sdp"      # revision 3 reproduced
    assert analysis_route("barrier", "auto", "auto") == "sdp"
    assert analysis_route("barrier", "auto", "riccati") == "riccati"
    with pytest.raises(ModelValidationError, match="analysis"):
        ReductionSettings(analysis="fast")


def test_riccati_reduction_without_sdp_agrees_with_the_sdp_analysis():
    """``method="riccati"`` (analysis "auto" -> "riccati"): no SDP is solved for the baseline or the
    final closed loop; both bounds are within 0.5 % of the SDP route's on the same error systems and
    the reported certificate passes the numpy LMI check."""
    G = mass_spring_damper(n_masses=4, n_rho=1)
    red = FixedStructureReductor(G)
    res = red.reduce(2, settings=ReductionSettings(method="riccati", maxit=10))
    assert res.synthesis.n_sdp == 0
    assert res.baseline_certificate.computed   # the affine start is the baseline: its certificate was needed
    assert res.baseline_bound.solver.solver == "riccati"
    b = res.bound
    assert b.max_eigenvalue < -b.margin
    cert = b.certificate
    assert np.linalg.eigvalsh(bound_lmi(res.synthesis.closed_loop.merged(), cert.X, cert.D_matrix(), cert.G_matrix(),
                                        b.gamma)).max() < 0
    sdp_final = certified_l2_bound(difference(red.G, res.reduced), method="sdp")
    assert b.gamma == pytest.approx(sdp_final.gamma, rel=5e-3)
    assert b.gamma >= res.frozen_error.max
    from lpv_reduction_ros.core.reduction.starts import refactor_affine
    sdp_base = certified_l2_bound(difference(red.G, refactor_affine(res.baseline.reduced)), method="sdp")
    assert res.baseline_bound.gamma == pytest.approx(sdp_base.gamma, rel=5e-3)


def test_riccati_modal_reduction_solves_no_sdp_and_takes_the_direct_gramians():
    """Engine revision 7: on the Riccati route the modal start (not the baseline) is analysed by the
    Riccati route and the Gramian SDPs go to Clarabel directly; ``gramians: sdp`` keeps cvxpy's."""
    G = mass_spring_damper(n_masses=4, n_rho=1)
    red = FixedStructureReductor(G)
    res = red.reduce(2, settings=ReductionSettings(structure="modal", method="riccati", maxit=10))
    assert res.synthesis.n_sdp == 0
    assert set(red._gramians) == {"sdp-direct"}
    assert res.bound.max_eigenvalue < -res.bound.margin and res.bound.gamma >= res.frozen_error.max
    assert res.bound.gamma <= res.synthesis.initial_gamma * (1 + 1e-9)
    # engine revision 10: the modal start is not the baseline, so the baseline's certificate is
    # computed when first asked for, the same value as computed before the optimisation
    assert not res.baseline_certificate.computed and "baseline_certification" not in res.timings
    base = res.baseline_bound
    assert res.baseline_certificate.computed and res.timings["baseline_certification"] > 0
    assert res.baseline_bound is base and base.max_eigenvalue < -base.margin
    from lpv_reduction_ros.core.reduction.reductor import baseline_bound
    from lpv_reduction_ros.core.reduction.starts import refactor_affine
    assert base.gamma == baseline_bound(difference(red.G, refactor_affine(res.baseline.reduced)), "riccati").gamma
    assert res.summary()["baseline_bound"] == base.gamma
    red.baseline(2, gramians="sdp")
    assert set(red._gramians) == {"sdp-direct", "sdp"}
    with pytest.raises(ModelValidationError, match="stage_gain_tol"):
        ReductionSettings(stage_gain_tol=0.0)

"""The Riccati route of the analysis with several parameters: the factored Hessian-vector products
of :mod:`lpv_reduction_ros.core.analysis.riccati_barrier` and the n_rho = 10 benchmark bound."""

from __future__ import annotations

import numpy as np
import pytest

from lpv_reduction_ros.core.analysis import bound_from_certificate, certified_l2_bound
from lpv_reduction_ros.core.analysis.riccati_barrier import AnalysisBarrier, AnalysisLinearization
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.kyp import GapBarrier, LMIFamily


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


def test_ten_parameter_benchmark_bound_equals_the_sdp_bound():
    G = mass_spring_damper(n_masses=10, n_rho=10)
    ric = certified_l2_bound(G, method="riccati")
    sdp = certified_l2_bound(G, method="sdp")
    assert ric.solver.solver == "riccati"
    assert ric.gamma == pytest.approx(sdp.gamma, rel=5e-3), (ric.gamma, sdp.gamma)
    # never below the frozen lower bound: every spring softest is the n_rho = 1 chain at rho = -1
    assert ric.gamma >= 3.0901699 * (1 - 1e-7)
    # the certificate verifies again from scratch (numpy, in the coordinates it balances: its LMI
    # is tight in gamma-independent directions, where the margin relative to ||F|| of the raw
    # coordinates is not met although the raw LMI is negative definite)
    again = bound_from_certificate(G, ric.certificate, margin=ric.margin)
    assert again.gamma == pytest.approx(ric.gamma, rel=1e-4) and again.max_eigenvalue < 0

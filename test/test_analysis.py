"""Certified induced-L2 bound, its certificate, and the frozen-parameter tools."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg as sla

from lpv_reduction_ros.core import (Block, InfeasibleError, LFTSystem, ModelValidationError, Parameter,
                                    UnstableSystemError, VerificationError, mass_spring_damper)
from lpv_reduction_ros.core.analysis import (BoundCertificate, bound_lmi, certified_l2_bound, frozen_hinf_grid,
                                             frozen_sigma, frozen_stability, frozen_step, hankel_singular_values_grid,
                                             parameter_grid, verify_certificate)


def random_stable_lti(rng, nx, nu, ny) -> LFTSystem:
    A = rng.standard_normal((nx, nx))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.2, 1.0)) * np.eye(nx)
    return LFTSystem.from_lti(A, rng.standard_normal((nx, nu)), rng.standard_normal((ny, nx)),
                              0.3 * rng.standard_normal((ny, nu)))


def random_stable_lft(rng) -> LFTSystem:
    """nx 3-5, one or two parameters (with physical ranges), blocks of size 1-2, small Dvw != 0.

    Draws again until every frozen model on a coarse grid is stable (a lower bound needs that).
    """
    while True:
        nx = int(rng.integers(3, 6))
        two = bool(rng.integers(0, 2))
        params = (Parameter("p", -1.0, 1.0), Parameter("s", 0.0, 3.0))[: 2 if two else 1]
        names = [p.name for p in params]
        n_blocks = int(rng.integers(len(params), 4))
        blocks = tuple(Block(names[i % len(names)], int(rng.integers(1, 3))) for i in range(n_blocks))
        q = sum(b.size for b in blocks)
        A = rng.standard_normal((nx, nx))
        A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(nx)
        Dvw = rng.standard_normal((q, q))
        Dvw *= rng.uniform(0.05, 0.3) / np.linalg.norm(Dvw, 2)
        G = LFTSystem(A=A, Bw=0.5 * rng.standard_normal((nx, q)), Bu=rng.standard_normal((nx, 1)),
                      Cv=0.5 * rng.standard_normal((q, nx)), Dvw=Dvw, Dvu=rng.standard_normal((q, 1)),
                      Cy=rng.standard_normal((1, nx)), Dyw=rng.standard_normal((1, q)),
                      Dyu=0.1 * rng.standard_normal((1, 1)), parameters=params, blocks=blocks)
        if frozen_stability(G, parameter_grid(G, points_per_parameter=9))[0]:
            return G


def assert_verification_beats_rounding(system: LFTSystem, bound) -> None:
    """The LMI's largest eigenvalue at the reported gamma must be negative by far more than the
    rounding error of a symmetric eigenvalue computation (about n * eps * ||F||); otherwise the
    'verification' is decided by floating-point noise."""
    cert = bound.certificate
    F = bound_lmi(system.merged(), cert.X, cert.D_matrix(), cert.G_matrix(), bound.gamma)
    noise = F.shape[0] * np.finfo(float).eps * np.linalg.norm(F, 2)
    assert np.linalg.eigvalsh(F)[-1] < -100.0 * noise, (bound.gamma, np.linalg.eigvalsh(F)[-1], noise)


@pytest.mark.parametrize("seed", range(4))
def test_lti_bound_equals_hinf_norm(seed):
    rng = np.random.default_rng(seed)
    G = random_stable_lti(rng, nx=int(rng.integers(2, 7)), nu=int(rng.integers(1, 3)), ny=int(rng.integers(1, 3)))
    hinf, _ = control.linfnorm(control.ss(G.A, G.Bu, G.Cy, G.Dyu))
    bound = certified_l2_bound(G)
    assert bound.gamma == pytest.approx(float(hinf), rel=1e-4)
    assert bound.gamma >= float(hinf) * (1 - 1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_random_lft_bound_is_never_below_frozen_maximum(seed):
    rng = np.random.default_rng(1000 + seed)
    G = random_stable_lft(rng)
    bound = certified_l2_bound(G)
    frozen = frozen_hinf_grid(G, points_per_parameter=9)
    assert bound.gamma >= frozen.max * (1 - 1e-7), (bound.gamma, frozen.max, frozen.argmax)
    assert bound.max_eigenvalue < 0
    assert_verification_beats_rounding(G, bound)
    # the certificate (merged blocks) verifies again from scratch
    gamma, lam = verify_certificate(G.merged(), bound.certificate)
    assert gamma == pytest.approx(bound.gamma, rel=1e-6)
    assert lam < 0


@pytest.fixture(scope="module")
def small_chain():
    G = mass_spring_damper(n_masses=4, n_rho=2)
    return G, certified_l2_bound(G), frozen_hinf_grid(G, points_per_parameter=9)


def test_certificate_reverifies_and_lmi_is_negative_at_gamma(small_chain):
    G, bound, frozen = small_chain
    M = G.merged()
    cert = bound.certificate
    assert cert.block_parameters == ("rho_1", "rho_2")
    assert_verification_beats_rounding(G, bound)
    gamma, lam = verify_certificate(M, cert, margin=bound.margin)
    assert gamma == pytest.approx(bound.gamma, rel=1e-6)
    L = bound_lmi(M, cert.X, cert.D_matrix(), cert.G_matrix(), bound.gamma)
    np.testing.assert_allclose(L, L.T, atol=1e-12)
    top = np.linalg.eigvalsh(L)[-1]
    assert top == pytest.approx(bound.max_eigenvalue, rel=1e-6, abs=1e-12)
    assert top <= -bound.margin * max(1.0, np.linalg.norm(L, 2))
    assert np.linalg.eigvalsh(cert.X)[0] > 0
    for Dj, Gj in zip(cert.D, cert.G):
        assert np.linalg.eigvalsh(Dj)[0] > 0
        np.testing.assert_allclose(Gj, -Gj.T, atol=1e-12)
    # no certificate proves a gain below a frozen gain: the LMI is not negative there
    below = bound_lmi(M, cert.X, cert.D_matrix(), cert.G_matrix(), 0.99 * frozen.max)
    assert np.linalg.eigvalsh(below)[-1] > 0
    summary = bound.to_dict()
    assert summary["gamma"] == bound.gamma and summary["certificate"]["blocks"] == ["rho_1", "rho_2"]


def _tampered(cert: BoundCertificate, **changes) -> BoundCertificate:
    fields = dict(X=cert.X, D=cert.D, G=cert.G, block_parameters=cert.block_parameters)
    fields.update(changes)
    return BoundCertificate(**fields)


def test_tampered_certificates_raise(small_chain):
    G, bound, _ = small_chain
    M = G.merged()
    cert = bound.certificate
    with pytest.raises(VerificationError, match="X is not positive definite"):
        verify_certificate(M, _tampered(cert, X=-cert.X))
    with pytest.raises(VerificationError, match="D of parameter 'rho_2'"):
        verify_certificate(M, _tampered(cert, D=(cert.D[0], -cert.D[1])))
    # X = I is positive definite but no Lyapunov matrix of the chain: no gamma works
    with pytest.raises(VerificationError, match="not negative definite for any gamma"):
        verify_certificate(M, _tampered(cert, X=np.eye(M.nx)))
    # the certificate of another system (stiffer springs) does not certify this one
    other = mass_spring_damper(n_masses=4, n_rho=2, k0=2.0)
    with pytest.raises(VerificationError):
        verify_certificate(other.merged(), cert)


def test_given_certificate_proves_the_same_bound_and_round_trips(small_chain, tmp_path):
    from lpv_reduction_ros.core.analysis import bound_from_certificate, certificate_arrays, certificate_from_arrays

    G, bound, _ = small_chain
    again = bound_from_certificate(G, bound.certificate)
    assert again.gamma == pytest.approx(bound.gamma, rel=1e-5)
    assert again.solver.solver == "numpy (given certificate)" and again.max_eigenvalue < 0
    np.savez(tmp_path / "c.npz", **certificate_arrays(bound.certificate))
    with np.load(tmp_path / "c.npz", allow_pickle=False) as arrays:
        loaded = certificate_from_arrays(arrays)
    assert loaded.block_parameters == bound.certificate.block_parameters
    np.testing.assert_array_equal(loaded.X, bound.certificate.X)
    assert bound_from_certificate(G, loaded).gamma == again.gamma
    # another system, or one of other sizes, is refused
    with pytest.raises(VerificationError):
        bound_from_certificate(mass_spring_damper(n_masses=4, n_rho=2, k0=2.0), loaded)
    with pytest.raises(VerificationError, match="sizes"):
        bound_from_certificate(mass_spring_damper(n_masses=3, n_rho=2), loaded)
    with pytest.raises(VerificationError, match="malformed"):
        certificate_from_arrays({"X": np.eye(2)})
    with pytest.raises(VerificationError, match="finite"):
        certificate_from_arrays({**certificate_arrays(bound.certificate), "X": np.full_like(loaded.X, np.nan)})


def test_certificate_transforms_with_channel_order():
    """The certificate is for the merged system; mixed block order in the input is handled."""
    rng = np.random.default_rng(7)
    G = random_stable_lft(rng)
    while len(set(b.parameter for b in G.blocks)) < 2 or len(G.blocks) < 3:
        G = random_stable_lft(rng)
    bound = certified_l2_bound(G)
    sizes = [b.size for b in G.merged().blocks]
    assert [d.shape[0] for d in bound.certificate.D] == sizes


def test_unstable_lti_system_raises():
    G = LFTSystem.from_lti([[0.5, 1.0], [0.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    with pytest.raises(UnstableSystemError, match="real part 5.000e-01"):
        certified_l2_bound(G)
    with pytest.raises(UnstableSystemError, match="frozen model at rho=\\[\\] is unstable"):
        frozen_hinf_grid(G)


def test_lft_unstable_at_some_parameter_raises_with_location():
    # A(rho) = -1 + 2 rho on rho in [0, 1]: stable at rho = 0, unstable at rho = 1
    G = LFTSystem(A=[[-1.0]], Bw=[[1.0]], Bu=[[1.0]], Cv=[[1.0]], Dvw=[[0.0]], Dvu=[[0.0]], Cy=[[1.0]],
                  Dyw=[[0.0]], Dyu=[[0.0]], parameters=(Parameter("r", 0.0, 1.0),), blocks=(Block("r", 1),))
    # delta = 2 r - 1, A = -1 + delta => A(r = 1) = 0 (not Hurwitz)
    with pytest.raises(UnstableSystemError, match="rho=\\[1.0\\]"):
        certified_l2_bound(G)
    with pytest.raises(UnstableSystemError, match="rho=\\[1.0\\]"):
        frozen_hinf_grid(G, points_per_parameter=5)


def test_frozen_stable_but_not_quadratically_stable_is_infeasible():
    """x'' + 0.1 x' + k x = u with k in [0.1, 10] varying arbitrarily fast: every frozen model
    is stable, but no constant Lyapunov matrix exists, so no bound may be returned."""
    G = LFTSystem(A=[[0.0, 1.0], [-5.05, -0.1]], Bw=[[0.0], [-4.95]], Bu=[[0.0], [1.0]], Cv=[[1.0, 0.0]],
                  Dvw=[[0.0]], Dvu=[[0.0]], Cy=[[1.0, 0.0]], Dyw=[[0.0]], Dyu=[[0.0]],
                  parameters=(Parameter("k"),), blocks=(Block("k", 1),))
    assert frozen_stability(G, parameter_grid(G, points_per_parameter=21))[0]
    with pytest.raises(InfeasibleError, match="infeasible"):
        certified_l2_bound(G, fallback=False)
    # the fallback solver (SCS) cannot even set this problem up; Clarabel's proof still stands
    with pytest.raises(InfeasibleError, match="clarabel: .*infeasible"):
        certified_l2_bound(G)


def test_optimum_tight_in_gamma_free_directions_still_verifies():
    """Regression: with two parameters the SDP optimum can be tight (to the solver's eps) in
    directions the bisection over gamma cannot loosen; the bound must still be certified (the
    next pass asks the solver for more strictness), and stay above the frozen maximum."""
    rng = np.random.default_rng(1)
    nx = int(rng.integers(3, 6))
    A = rng.standard_normal((nx, nx))
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(nx)
    Dvw = rng.standard_normal((4, 4))
    Dvw *= 0.2 / np.linalg.norm(Dvw, 2)
    G = LFTSystem(A=A, Bw=0.5 * rng.standard_normal((nx, 4)), Bu=rng.standard_normal((nx, 1)),
                  Cv=0.5 * rng.standard_normal((4, nx)), Dvw=Dvw, Dvu=rng.standard_normal((4, 1)),
                  Cy=rng.standard_normal((1, nx)), Dyw=rng.standard_normal((1, 4)),
                  Dyu=0.1 * rng.standard_normal((1, 1)),
                  parameters=(Parameter("p", -1.0, 1.0), Parameter("s", 0.0, 3.0)),
                  blocks=(Block("p", 1), Block("s", 2), Block("p", 1)))
    bound = certified_l2_bound(G, fallback=False)
    assert_verification_beats_rounding(G, bound)
    assert bound.gamma == pytest.approx(2.6444096, rel=1e-5)
    assert bound.gamma >= frozen_hinf_grid(G, points_per_parameter=9).max


def test_unknown_solver_is_rejected():
    G = LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ModelValidationError, match="unknown solver 'mosek'"):
        certified_l2_bound(G, solver="mosek")


def test_parameter_grid_shapes_and_ranges():
    G = mass_spring_damper(n_masses=4, n_rho=2, rho_lo=0.0, rho_hi=2.0)
    full = parameter_grid(G, points_per_parameter=5)
    assert full.shape == (25, 2)
    assert sorted(set(full[:, 0])) == [0.0, 0.5, 1.0, 1.5, 2.0]
    sampled = parameter_grid(G, points_per_parameter=50, max_points=40, seed=3)
    assert sampled.shape == (40, 2)
    assert np.all((sampled >= 0.0) & (sampled <= 2.0))
    corners = {tuple(r) for r in sampled[:4]}
    assert corners == {(0.0, 0.0), (0.0, 2.0), (2.0, 0.0), (2.0, 2.0)}
    np.testing.assert_array_equal(sampled, parameter_grid(G, points_per_parameter=50, max_points=40, seed=3))
    with pytest.raises(ModelValidationError, match="points_per_parameter"):
        parameter_grid(G, points_per_parameter=1)
    assert parameter_grid(LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0]], [[0.0]])).shape == (1, 0)


def test_frozen_norms_match_python_control_at_each_point():
    G = mass_spring_damper(n_masses=3, n_rho=2)
    grid = np.array([[-1.0, 1.0], [0.2, -0.4]])
    fn = frozen_hinf_grid(G, grid)
    for rho, value in zip(grid, fn.values):
        assert value == pytest.approx(float(control.linfnorm(G.freeze(rho))[0]), rel=1e-9)
    assert fn.max == max(fn.values)
    assert fn.to_dict()["n_points"] == 2


def test_hinf_norm_is_python_controls_linfnorm():
    from lpv_reduction_ros.core.analysis.frozen import hinf_norm

    rng = np.random.default_rng(4)
    A = rng.standard_normal((5, 5)) - 4.0 * np.eye(5)
    B, C = rng.standard_normal((5, 2)), rng.standard_normal((3, 5))
    for D in (np.zeros((3, 2)), rng.standard_normal((3, 2))):
        gpeak, fpeak = control.linfnorm(control.ss(A, B, C, D))
        assert hinf_norm(A, B, C, D) == (float(gpeak), float(fpeak))
    static = rng.standard_normal((2, 2))
    assert hinf_norm(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), static)[0] == pytest.approx(
        np.linalg.norm(static, 2), rel=1e-12)


def test_frozen_sigma_matches_python_control():
    G = mass_spring_damper(n_masses=3, n_rho=1)
    omega = np.logspace(-2, 1, 7)
    grid = np.array([[-1.0], [0.5]])
    sig = frozen_sigma(G, grid, omega)
    assert sig.shape == (2, 7, 1)
    for i, rho in enumerate(grid):
        resp = control.frequency_response(G.freeze(rho), omega)
        np.testing.assert_allclose(sig[i, :, 0], np.abs(np.asarray(resp.magnitude)).ravel(), rtol=1e-10)


def test_frozen_step_matches_python_control():
    G = mass_spring_damper(n_masses=3, n_rho=1)
    t = np.linspace(0.0, 20.0, 201)
    grid = np.array([[-1.0], [1.0]])
    y = frozen_step(G, grid, t)
    assert y.shape == (2, 1, 1, 201)
    for i, rho in enumerate(grid):
        ref = control.step_response(G.freeze(rho), T=t)
        np.testing.assert_allclose(y[i, 0, 0], np.asarray(ref.outputs).ravel(), rtol=1e-7, atol=1e-9)
    # DC gain of the frozen model is the final value
    A, B, C, D = G.frozen_matrices([-1.0])
    dc = (D - C @ np.linalg.solve(A, B))[0, 0]
    assert y[0, 0, 0, -1] == pytest.approx(dc, rel=0.05)
    with pytest.raises(ModelValidationError, match="uniform grid starting at 0"):
        frozen_step(G, grid, np.array([0.0, 1.0, 3.0]))


def test_hankel_singular_values_match_gramians():
    G = mass_spring_damper(n_masses=3, n_rho=1)
    hsv = hankel_singular_values_grid(G, np.array([[0.3]]))
    A, B, C, _ = G.frozen_matrices([0.3])
    Wc = sla.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
    ref = np.sort(np.sqrt(np.abs(np.linalg.eigvals(Wc @ Wo))))[::-1]
    np.testing.assert_allclose(hsv[0], ref, rtol=1e-6, atol=1e-12)

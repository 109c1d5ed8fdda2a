"""Full-block S-procedure multipliers: never above D/G, never below the frozen lower bound, the
numpy check of their certificate, LTI against slycot, typed errors for bad options."""

from __future__ import annotations

import dataclasses
import json

import control
import numpy as np
import pytest

from lpv_reduction_ros.core import (Block, LFTSystem, ModelValidationError, Parameter, VerificationError, difference,
                                    mass_spring_damper)
from lpv_reduction_ros.core.analysis import (MAX_FULL_BLOCK_VERTICES, MULTIPLIER_CLASSES, FullBlockCertificate, bound_lmi,
                                             certified_l2_bound, frozen_hinf_grid, full_block_bound_from_certificate,
                                             full_block_lmi_parts, verify_full_block)
from lpv_reduction_ros.core.analysis.fullblock_certificate import dg_as_full_block
from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings
from test_analysis import random_stable_lft, random_stable_lti


@pytest.fixture(scope="module")
def chain2():
    """The benchmark chain with N = 3 masses and two parameters, its D/G and full-block bounds."""
    G = mass_spring_damper(n_masses=3, n_rho=2)
    return G, certified_l2_bound(G), certified_l2_bound(G, multipliers="full-block")


def test_registry_holds_the_classes():
    assert set(MULTIPLIER_CLASSES) == {"dg", "full-block", "full-block-banded", "full-block-diagonal", "full-block-pairs"}
    assert MAX_FULL_BLOCK_VERTICES == 1024


@pytest.mark.parametrize("seed", range(3))
def test_random_lft_full_block_between_frozen_and_dg(seed):
    rng = np.random.default_rng(100 + seed)
    G = random_stable_lft(rng)
    dg = certified_l2_bound(G)
    frozen = frozen_hinf_grid(G, points_per_parameter=7).max
    for name in ("full-block", "full-block-banded", "full-block-diagonal", "full-block-pairs"):
        fb = certified_l2_bound(G, multipliers=name, dg_bound=dg)
        assert isinstance(fb.certificate, FullBlockCertificate)
        assert fb.gamma <= dg.gamma * (1 + 1e-6), (name, fb.gamma, dg.gamma)
        assert fb.gamma >= frozen * (1 - 1e-6), (name, fb.gamma, frozen)
        assert fb.max_eigenvalue < 0


def test_benchmark_full_block_is_lower_than_dg_and_certified(chain2):
    G, dg, fb = chain2
    frozen = frozen_hinf_grid(G, points_per_parameter=11).max
    assert frozen * (1 - 1e-6) <= fb.gamma <= dg.gamma * (1 + 1e-6)
    # two parameters: the couplings between them are used and lower the bound (measured: 0.06 %)
    assert fb.gamma < dg.gamma * (1 - 1e-4)
    assert fb.certificate.source.startswith("full-block SDP") and fb.certificate.summary()["Pi_between_parameters_norm"] > 0
    again = full_block_bound_from_certificate(G, fb.certificate)
    assert again.gamma <= fb.gamma * (1 + 1e-6)


def test_certificate_conditions_hold_in_numpy(chain2):
    G, _, fb = chain2
    c, msys = fb.certificate, G.merged()
    F = sum(full_block_lmi_parts(msys, c.X, c.Q, c.S, c.R)[i] * w for i, w in ((0, 1.0), (1, -fb.gamma)))
    assert np.linalg.eigvalsh(F)[-1] < 0
    assert np.linalg.eigvalsh(c.X)[0] > 0
    q1 = msys.blocks[0].size
    for d1 in (-1.0, 1.0):
        for d2 in (-1.0, 1.0):
            Dl = np.diag(np.r_[np.full(q1, d1), np.full(msys.nw - q1, d2)])
            V = Dl @ c.Q @ Dl + Dl @ c.S + c.S.T @ Dl + c.R
            assert np.linalg.eigvalsh(V)[0] >= 0.0
    assert np.linalg.eigvalsh(c.Q[:q1, :q1])[-1] <= 0 and np.linalg.eigvalsh(c.Q[q1:, q1:])[-1] <= 0


def test_corrupted_certificates_fail(chain2):
    G, _, fb = chain2
    c = fb.certificate
    q1 = G.merged().blocks[0].size
    Qbad = c.Q.copy()
    Qbad[:q1, :q1] = -Qbad[:q1, :q1]
    Sbad = c.S.copy()
    Sbad[0, -1] += 10.0 * np.linalg.norm(c.Pi(), 2)
    for bad, what in ((dataclasses.replace(c, Q=Qbad), "partial convexity"), (dataclasses.replace(c, S=Sbad), "vertex condition"),
                      (dataclasses.replace(c, X=-c.X), "X is not positive definite"),
                      (dataclasses.replace(c, coupling="block-diagonal"), "couples different parameters")):
        with pytest.raises(VerificationError, match=what):
            full_block_bound_from_certificate(G, bad)
    other = mass_spring_damper(n_masses=4, n_rho=2)
    with pytest.raises(VerificationError):
        full_block_bound_from_certificate(other, c)


def test_dg_certificate_is_a_full_block_certificate_with_the_same_lmi():
    G = mass_spring_damper(n_masses=3, n_rho=2).merged()
    b = certified_l2_bound(G)
    cert = b.certificate
    names, sizes = tuple(x.parameter for x in G.blocks), tuple(x.size for x in G.blocks)
    fbc = dg_as_full_block(cert.X, cert.D_matrix(), cert.G_matrix(), names, sizes, "full")
    F0, E = full_block_lmi_parts(G, fbc.X, fbc.Q, fbc.S, fbc.R)
    np.testing.assert_allclose(F0 - b.gamma * E, bound_lmi(G, cert.X, cert.D_matrix(), cert.G_matrix(), b.gamma), atol=1e-10)
    gamma, _, repaired = verify_full_block(G, fbc, gamma_hint=b.gamma)
    assert gamma <= b.gamma * (1 + 1e-3) and max(repaired.repair) < 1e-9


@pytest.mark.parametrize("seed", range(2))
def test_lti_full_block_is_slycots_hinf_norm(seed):
    rng = np.random.default_rng(seed)
    G = random_stable_lti(rng, nx=int(rng.integers(2, 6)), nu=2, ny=1)
    hinf, _ = control.linfnorm(control.ss(G.A, G.Bu, G.Cy, G.Dyu))  # slycot ab13dd
    fb = certified_l2_bound(G, multipliers="full-block")
    assert fb.gamma == pytest.approx(float(hinf), rel=1e-4)
    assert fb.gamma >= float(hinf) * (1 - 1e-9)


def _many_parameters(k: int, q_per: int = 1) -> LFTSystem:
    params = tuple(Parameter(f"p{j}", -1.0, 1.0) for j in range(k))
    q = k * q_per
    return LFTSystem(A=-np.eye(2), Bw=0.1 * np.ones((2, q)), Bu=np.ones((2, 1)), Cv=0.1 * np.ones((q, 2)), Dvw=np.zeros((q, q)),
                     Dvu=np.zeros((q, 1)), Cy=np.ones((1, 2)), Dyw=np.zeros((1, q)), Dyu=np.zeros((1, 1)), parameters=params,
                     blocks=tuple(Block(p.name, q_per) for p in params))


def random_scalar_parameters(k: int, seed: int) -> LFTSystem:
    """A stable two-state system with ``k`` parameters of one channel each (random couplings)."""
    rng = np.random.default_rng(seed)
    params = tuple(Parameter(f"p{j}", -1.0, 1.0) for j in range(k))
    return LFTSystem(A=np.array([[-1.0, 2.0], [-2.0, -1.5]]), Bw=0.3 * rng.standard_normal((2, k)), Bu=np.ones((2, 1)),
                     Cv=0.3 * rng.standard_normal((k, 2)), Dvw=np.zeros((k, k)), Dvu=0.2 * rng.standard_normal((k, 1)),
                     Cy=np.array([[1.0, 0.5]]), Dyw=0.2 * rng.standard_normal((1, k)), Dyu=np.zeros((1, 1)), parameters=params,
                     blocks=tuple(Block(p.name, 1) for p in params))


def test_many_parameters_go_through_vertex_cutting_planes():
    k = 7  # 128 vertices: above ALL_VERTICES_IN_SDP, so the SDP gets them as cuts; all are checked in numpy
    G = random_scalar_parameters(k, seed=7)
    dg = certified_l2_bound(G)
    fb = certified_l2_bound(G, multipliers="full-block", dg_bound=dg)
    assert fb.gamma <= dg.gamma * (1 + 1e-6)
    assert fb.gamma >= frozen_hinf_grid(G, points_per_parameter=2).max * (1 - 1e-6)  # the 128 vertices
    assert "of 128 vertices" in fb.certificate.source or fb.certificate.source == "D/G certificate"
    assert full_block_bound_from_certificate(G, fb.certificate).gamma <= fb.gamma * (1 + 1e-6)


def test_banded_coupling_lies_between_full_and_diagonal():
    G = mass_spring_damper(n_masses=3, n_rho=3)
    dg = certified_l2_bound(G)
    full, banded, diag = (certified_l2_bound(G, multipliers=m, dg_bound=dg) for m in ("full-block", "full-block-banded",
                                                                                        "full-block-diagonal"))
    assert full.gamma <= banded.gamma * (1 + 1e-6) and banded.gamma <= diag.gamma * (1 + 1e-6) <= dg.gamma * (1 + 2e-6)
    c = banded.certificate
    r = G.merged().blocks[0].size
    assert np.all(c.Q[:r, -r:] == 0) and np.all(c.S[:r, -r:] == 0) and np.all(c.S[-r:, :r] == 0)  # p1 and p3 not coupled
    bad = dataclasses.replace(c, S=c.S + np.pad(np.eye(r), ((0, c.S.shape[0] - r), (c.S.shape[0] - r, 0))) * 1e-3)
    with pytest.raises(VerificationError, match="outside its pattern"):
        full_block_bound_from_certificate(G, bad)


def test_bad_options_give_typed_errors():
    G = mass_spring_damper(n_masses=2)
    for bad in ("fullblock", "DG", 3, None):
        with pytest.raises(ModelValidationError, match="multipliers"):
            certified_l2_bound(G, multipliers=bad)
    with pytest.raises(ModelValidationError, match=r"2\^11 = 2048 vertex conditions, above the limit 1024"):
        certified_l2_bound(_many_parameters(11), multipliers="full-block")
    with pytest.raises(ModelValidationError, match="unknowns, above the limit"):
        certified_l2_bound(_many_parameters(2, q_per=30), multipliers="full-block")


def test_reduction_reports_the_full_block_bound_beside_dg():
    G = mass_spring_damper(n_masses=3, n_rho=2)
    r = FixedStructureReductor(G).reduce(2, settings=ReductionSettings(maxit=4, final_multipliers="full-block"))
    assert isinstance(r.final_bound.certificate, FullBlockCertificate) and r.final_multipliers == "full-block"
    E = difference(G, r.reduced)
    assert r.frozen_error.max * (1 - 1e-6) <= r.final_bound.gamma <= certified_l2_bound(E).gamma * (1 + 1e-6)
    assert r.final_bound.gamma < r.bound.gamma  # measured: 0.229 against 0.252 (maxit 8)
    assert full_block_bound_from_certificate(E, r.final_bound.certificate).gamma <= r.final_bound.gamma * (1 + 1e-6)
    s = r.summary()
    assert s["final_multipliers"] == "full-block" and s["final_certified_bound"] == r.final_bound.gamma
    assert s["certified_bound"] == r.bound.gamma
    with pytest.raises(ModelValidationError, match="final_multipliers"):
        ReductionSettings(final_multipliers="full")


def test_lpv_analyse_reports_the_full_block_bound_beside_dg(capsys):
    from lpv_reduction_ros.tools import analyse

    assert analyse.main(["--json", "--n-masses", "3", "--n-rho", "2", "--no-time-varying", "--grid-points", "5",
                         "--multipliers", "full-block"]) == 0
    report = json.loads(capsys.readouterr().out)
    mb, cb = report["multiplier_bound"], report["certified_bound"]
    assert mb["multipliers"] == "full-block" and mb["certificate"]["multipliers"] == "full-block"
    assert report["frozen_lower_bound"]["max"] * (1 - 1e-6) <= mb["gamma"] < cb["gamma"]
    assert analyse.main(["--n-masses", "3", "--multipliers", "fullblock"]) == 2
    assert "--multipliers" in capsys.readouterr().err

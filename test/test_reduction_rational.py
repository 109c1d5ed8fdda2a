"""Reduction of rational LFT models (Dvw != 0) and of badly scaled models (issue 15, item 5).

The models are the team's own: a three-mass chain whose first mass is the scheduling parameter
(so 1/m enters the equations: Dvw = -r), and a three-state model with an input gain of 1000 in
badly scaled state coordinates. On the main branch before this change the first was refused
("the model is not affine") after the Gramian solves, and the second failed with a SolverError.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from lpv_reduction_ros.core.analysis import bound_from_certificate, certified_l2_bound
from lpv_reduction_ros.core.errors import IllPosedError
from lpv_reduction_ros.core.lft import Block, LFTSystem, Parameter
from lpv_reduction_ros.core.interconnections import difference
from lpv_reduction_ros.core.reduction import FixedStructureReductor
from lpv_reduction_ros.core.reduction.config import ReductionSettings
from lpv_reduction_ros.core.reduction.balanced import balanced_truncation, structured_gramians
from lpv_reduction_ros.core.reduction.rational import affine_fit, is_rational
from lpv_reduction_ros.core.reduction.scaling import EQUILIBRATED_NOTE, ModelScaling, certified_bound_scaled, equilibrate
from lpv_reduction_ros.core.reduction.structure import Structure


def rational_chain(r: float = 0.4) -> LFTSystem:
    """Three masses in a chain, force on mass 1, output the position of mass 3; ``m1 = 1 + r delta``.

    ``a1 = F1 / m1`` is written ``a1 = F1 - r w`` with ``w = delta a1`` (``v = a1``), so
    ``Dvw = -r``: the parameter sits in a denominator.
    """
    p = Parameter("m1", 1.0 - r, 1.0 + r)
    k, c, m2, m3 = (1.0, 1.5, 1.0), (0.6, 0.4, 0.5), 1.0, 0.8
    Kf = np.array([[-(k[0] + k[1]), k[1], 0.0], [k[1], -(k[1] + k[2]), k[2]], [0.0, k[2], -k[2]]])
    Cf = np.array([[-(c[0] + c[1]), c[1], 0.0], [c[1], -(c[1] + c[2]), c[2]], [0.0, c[2], -c[2]]])
    F = np.hstack([Kf, Cf])  # spring and damper forces over the state [x1, x2, x3, v1, v2, v3]
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.diag([1.0, 1.0 / m2, 1.0 / m3]) @ F]])
    Bu = np.zeros((6, 1))
    Bu[3, 0] = 1.0
    Bw = np.zeros((6, 1))
    Bw[3, 0] = -r
    Cy = np.zeros((1, 6))
    Cy[0, 2] = 1.0
    return LFTSystem(A=A, Bw=Bw, Bu=Bu, Cv=F[:1], Dvw=[[-r]], Dvu=[[1.0]], Cy=Cy, Dyw=[[0.0]], Dyu=[[0.0]],
                     parameters=(p,), blocks=(Block("m1", 1),))


@pytest.fixture(scope="module")
def rational_reductor():
    return FixedStructureReductor(rational_chain())


def test_rational_model_is_the_mass_spring_chain():
    G = rational_chain()
    assert is_rational(G)
    for m1 in (0.6, 1.0, 1.4):
        A, B, _, _ = G.frozen_matrices([m1])
        # the first mass's acceleration row is (spring and damper forces) / m1, its input 1 / m1
        assert np.allclose(A[3], np.array([-2.5, 1.5, 0.0, -1.0, 0.4, 0.0]) / m1)
        assert np.isclose(B[3, 0], 1.0 / m1)


def _verified_again(G: LFTSystem, K: LFTSystem, bound) -> float:
    """The bound's certificate checked again in numpy on ``G - K`` built independently.

    Where the reductor says it verified in the power-of-two equilibrated coordinates (rounding in
    the model's own hides the margin), the check is made there (an exact congruence).
    """
    E = difference(G, K).merged()
    if EQUILIBRATED_NOTE in bound.solver.status:
        sc = equilibrate(E)
        return bound_from_certificate(sc.apply(E), sc.scale_certificate(E, bound.certificate)).gamma / sc.gain
    return bound_from_certificate(E, bound.certificate).gamma


@pytest.mark.parametrize("structure, method", [("affine", "auto"), ("modal", "auto"), ("lft", "auto"), ("affine", "riccati")])
def test_rational_model_reduces_with_a_verified_bound(rational_reductor, structure, method):
    G = rational_chain()
    result = rational_reductor.reduce(2, structure=structure, method=method, maxit=6, frozen_points=11)
    K = result.reduced
    assert _verified_again(G, K, result.bound) <= result.bound.gamma * (1 + 1e-6)
    assert result.bound.gamma <= result.baseline_bound.gamma * (1 + 1e-9)
    assert result.bound.gamma >= result.frozen_error.max
    # independent frozen lower bound: python-control's frequency response of G - K at frozen m1
    omega = np.logspace(-2, 2, 400)
    for m1 in (0.6, 1.0, 1.4):
        E = control.ss(*G.frozen_matrices([m1])) - control.ss(*K.frozen_matrices([m1]))
        peak = float(np.max(np.abs(E.frequency_response(omega).magnitude)))
        assert 0.0 < peak <= result.bound.gamma * (1 + 1e-6)
    # the reduced LFT is certified well posed on the whole box
    assert result.well_posedness_margin < 0.0
    if structure == "lft":
        assert np.any(K.Dvw != 0.0)  # rational reduced model (Dvw free)
        for d in np.linspace(-1.0, 1.0, 201):
            assert np.linalg.cond(np.eye(K.nw) - K.Dvw * d) < 1e8
    else:
        assert not np.any(K.Dvw != 0.0)  # affine structures stay affine in delta


def test_structure_that_cannot_apply_is_refused_before_any_gramian(rational_reductor):
    good = rational_reductor.structure(2, ReductionSettings(structure="lft"))
    sh = good.shape
    n, q = sh.order, sh.q
    free = np.array(good.free)
    values = np.array(good.values)
    free[n:n + q, n:n + q] = False
    values[n:n + q, n:n + q] = np.eye(q)  # I - Delta singular at delta = 1: no member is well posed
    bad = Structure(shape=sh, free=free, values=values, name="ill-posed")
    fresh = FixedStructureReductor(rational_chain())
    with pytest.raises(IllPosedError, match=r"structure\.fixed_values\.Dvw"):
        fresh.reduce(2, structure=bad)
    assert not fresh._gramians  # refused before the Gramians were solved


def test_affine_fit_is_exact_on_affine_models():
    rng = np.random.default_rng(3)
    p = Parameter("rho", 1.0, 3.0)
    A0 = -2.0 * np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    mats = [[A0, 0.2 * rng.standard_normal((3, 3))], [rng.standard_normal((3, 1)), rng.standard_normal((3, 1))],
            [rng.standard_normal((1, 3)), np.zeros((1, 3))], [np.zeros((1, 1)), np.ones((1, 1))]]
    G = LFTSystem.from_affine(*mats, [p])
    fit = affine_fit(G)
    for rho in (1.0, 1.7, 3.0):
        for a, b in zip(G.frozen_matrices([rho]), fit.frozen_matrices([rho])):
            assert np.allclose(a, b, atol=1e-10)


def badly_scaled(gain: float, states=(1.0, 1.0, 1.0)) -> LFTSystem:
    """A stable three-state one-parameter model with input gain ``gain``, in state units ``states``."""
    p = Parameter("rho", 0.5, 1.5)
    A0 = np.array([[-1.0, 2.0, 0.0], [-2.0, -1.0, 1.0], [0.0, 0.0, -3.0]])
    A1 = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, -1.0]])
    B = np.array([[0.0], [0.0], [gain]])
    C = np.array([[1.0, 0.0, 0.0]])
    G = LFTSystem.from_affine([A0, A1], [B, 0 * B], [C, 0 * C], [np.zeros((1, 1))] * 2, [p])
    return G.change_coordinates(np.diag(states), np.eye(G.nw))


@pytest.mark.parametrize("gain, states", [(1000.0, (1.0, 1.0, 1.0)), (100.0, (1e3, 1.0, 1e-3))],
                         ids=["input gain 1000", "gain 100, states 1e3..1e-3"])
def test_badly_scaled_model_reduces_in_equilibrated_coordinates(gain, states):
    """On main the first failed in the certification (SolverError), the second in the Gramian SDP."""
    G = badly_scaled(gain, states)
    assert not equilibrate(G).is_identity()
    result = FixedStructureReductor(G).reduce(2, structure="affine", maxit=6, frozen_points=11)
    K = result.reduced
    assert _verified_again(G, K, result.bound) <= result.bound.gamma * (1 + 1e-6)
    assert result.bound.gamma >= result.frozen_error.max
    omega = np.logspace(-2, 2, 400)
    for rho in (0.5, 1.0, 1.5):
        Ef = control.ss(*G.frozen_matrices([rho])) - control.ss(*K.frozen_matrices([rho]))
        assert np.max(np.abs(Ef.frequency_response(omega).magnitude)) <= result.bound.gamma * (1 + 1e-6)


def test_scaling_is_exact_and_leaves_the_benchmark_alone():
    from lpv_reduction_ros.core import mass_spring_damper

    assert equilibrate(mass_spring_damper(n_masses=3)).is_identity()
    rng = np.random.default_rng(0)
    p = Parameter("r", -1.0, 1.0)
    G = LFTSystem(A=-3 * np.eye(3) + 0.5 * rng.standard_normal((3, 3)), Bw=0.3 * rng.standard_normal((3, 2)),
                  Bu=rng.standard_normal((3, 1)), Cv=0.3 * rng.standard_normal((2, 3)), Dvw=np.zeros((2, 2)),
                  Dvu=0.3 * rng.standard_normal((2, 1)), Cy=rng.standard_normal((1, 3)), Dyw=0.3 * rng.standard_normal((1, 2)),
                  Dyu=np.zeros((1, 1)), parameters=(p,), blocks=(Block("r", 2),))
    sc = ModelScaling(t=np.array([2.0, 0.25, 8.0]), s=np.array([4.0, 0.5]), a=4.0, b=0.125)
    direct = certified_l2_bound(G)
    scaled = certified_l2_bound(sc.apply(G))
    assert abs(scaled.gamma / sc.gain - direct.gamma) <= 1e-5 * direct.gamma
    back = bound_from_certificate(G, sc.unscale_certificate(G, scaled.certificate))
    assert abs(back.gamma - direct.gamma) <= 1e-5 * direct.gamma
    # the Gramians of a badly scaled model, mapped back from equilibrated coordinates, satisfy its inequalities
    Gb = badly_scaled(100.0, (1e3, 1.0, 1e-3)).merged()
    g = structured_gramians(Gb)
    assert "equilibrated" in g.solver_status[0]
    bt = balanced_truncation(Gb, 2, gramians=g)
    # the a-priori bound of the truncation holds (a wrong map of the Gramians would break it)
    assert certified_bound_scaled(difference(Gb, bt.reduced)).gamma <= bt.a_priori_bound * (1 + 1e-6)

"""Tests of the mixed-sensitivity plant and the LPV synthesis (small plants, n_masses <= 3)."""

import warnings

import control
import numpy as np
import pytest

from lpv_reduction_ros.core import LFTSystem, mass_spring_damper
from lpv_reduction_ros.core.control_design import (SynthesisOptions, mixed_sensitivity_plant, remove_feedthrough,
                                                   synthesise_lpv, weight_from_spec, weights_from_config)
from lpv_reduction_ros.core.errors import ConfigError, InfeasibleError, ModelValidationError, UnstabilisableError
from lpv_reduction_ros.core.interconnections import lower_lft

WEIGHTS = {"W_S": {"num": [0.5, 0.3], "den": [1.0, 1e-3]}, "W_KS": {"gain": 0.1}}


def _ss(W: LFTSystem):
    return control.ss(W.A, W.Bu, W.Cy, W.Dyu)


def _freq(A, B, C, D, w):
    return D + C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B)


@pytest.fixture(scope="module")
def weights():
    return weights_from_config(WEIGHTS)


@pytest.fixture(scope="module")
def design3(weights):
    G = mass_spring_damper(n_masses=3)
    P = mixed_sensitivity_plant(G, weights)
    return G, P, synthesise_lpv(P, n_meas=1, n_ctrl=1)


# ------------------------------------------------------------------ weights
def test_weight_transfer_function_is_realised_exactly():
    W = weight_from_spec({"num": [0.5, 0.3], "den": [1.0, 1e-3]}, name="W_S")
    for w in (0.0, 1e-3, 0.1, 10.0):
        H = _freq(W.A, W.Bu, W.Cy, W.Dyu, w)[0, 0]
        assert H == pytest.approx((0.5j * w + 0.3) / (1j * w + 1e-3), rel=1e-10)


def test_weight_realisation_is_scipys_tf2ss_bit_for_bit():
    """The weights' own controller canonical form (no scipy.signal import at a node's start) equals
    scipy.signal.tf2ss exactly, also for leading zeros, tiny leading terms and coefficients 1e-6..1e6."""
    import scipy.signal

    from lpv_reduction_ros.core.control_design.weights import _controller_canonical
    rng = np.random.default_rng(0)
    cases = [([0.5, 0.3], [1.0, 1e-2]), ([1e-15, 1.0, 2.0], [1.0, 2.0, 3.0]), ([0.0, 0.0, 1.0], [0.0, 2.0, 3.0, 4.0]),
             ([3.0], [2.0])]
    for _ in range(300):
        K = int(rng.integers(1, 6))
        den = rng.normal(size=K) * 10.0 ** rng.integers(-6, 6, size=K)
        num = rng.normal(size=int(rng.integers(1, K + 1))) * 10.0 ** rng.integers(-6, 6, size=1)
        cases.append((np.r_[0.0, num] if rng.random() < 0.2 else num, np.r_[0.0, den] if rng.random() < 0.1 else den))
    for num, den in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            want = scipy.signal.tf2ss(num, den)
        got = _controller_canonical(np.asarray(num, float), np.asarray(den, float))
        for a, b in zip(want, got):
            assert a.shape == b.shape and np.array_equal(a, b), (num, den)


@pytest.mark.parametrize("spec, match", [
    ({"num": [1.0, 0.0], "den": [1.0, 0.0]}, "exact integrator"),
    ({"num": [1.0], "den": [1.0, -0.1]}, "left half-plane"),
    ({"num": [1.0, 0.0, 1.0], "den": [1.0, 1.0]}, "improper"),
    ({"gain": "big"}, "number"),
    ({"gain": 1.0, "num": [1.0]}, "keys"),
    ([1, 2], "mapping"),
])
def test_bad_weights_raise_config_error(spec, match):
    with pytest.raises(ConfigError, match=match):
        weight_from_spec(spec, name="W")


def test_weights_config_needs_both_keys():
    with pytest.raises(ConfigError, match="W_KS"):
        weights_from_config({"W_S": {"gain": 1.0}})


# ------------------------------------------------------------------ generalized plant
def test_generalized_plant_matches_augw_at_frozen_rho(weights):
    G = mass_spring_damper(n_masses=3)
    P = mixed_sensitivity_plant(G, weights)
    for rho in (-1.0, 0.3, 1.0):
        A, B, C, D = P.frozen_matrices([rho])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = control.augw(G.freeze([rho]), _ss(weights.W_S), _ss(weights.W_KS))
        for w in (1e-3, 0.2, 3.0):
            assert np.allclose(_freq(A, B, C, D, w), ref(1j * w), rtol=1e-9, atol=1e-12)


def test_closed_loop_lft_equals_direct_state_space(weights, design3):
    """F_l(P, K) at frozen rho equals the closed loop built by hand from frozen G, W_S, W_KS, K."""
    G, P, res = design3
    K = res.controller
    CL = lower_lft(P, K, n_meas=1, n_ctrl=1)
    WS, WK = weights.W_S, weights.W_KS
    for rho in (-1.0, 0.0, 0.7):
        Ag, Bg, Cg, Dg = G.frozen_matrices([rho])
        Ak, Bk, Ck, Dk = K.frozen_matrices([rho])
        assert np.allclose(Dg, 0.0)
        # states [x_G, x_S, x_KS, x_K]; e = r - Cg x; u = Ck xk + Dk e
        n, ns, nk, nc = Ag.shape[0], WS.nx, WK.nx, Ak.shape[0]
        N = n + ns + nk + nc
        iG, iS, iW, iK = slice(0, n), slice(n, n + ns), slice(n + ns, n + ns + nk), slice(n + ns + nk, N)
        A = np.zeros((N, N))
        B = np.zeros((N, 1))
        A[iG, iG] = Ag - Bg @ Dk @ Cg
        A[iG, iK] = Bg @ Ck
        B[iG] = Bg @ Dk
        A[iS, iG] = -WS.Bu @ Cg
        A[iS, iS] = WS.A
        B[iS] = WS.Bu
        A[iW, iG] = -WK.Bu @ Dk @ Cg
        A[iW, iW] = WK.A
        A[iW, iK] = WK.Bu @ Ck
        B[iW] = WK.Bu @ Dk
        A[iK, iG] = -Bk @ Cg
        A[iK, iK] = Ak
        B[iK] = Bk
        C = np.zeros((2, N))
        D = np.zeros((2, 1))
        C[0, iG] = -(WS.Dyu @ Cg)[0]
        C[0, iS] = WS.Cy[0]
        D[0] = WS.Dyu[0]
        C[1, iG] = -(WK.Dyu @ Dk @ Cg)[0]
        C[1, iW] = WK.Cy[0]
        C[1, iK] = (WK.Dyu @ Ck)[0]
        D[1] = (WK.Dyu @ Dk)[0]
        Acl, Bcl, Ccl, Dcl = CL.frozen_matrices([rho])
        for M1, M2 in ((Acl, A), (Bcl, B), (Ccl, C), (Dcl, D)):
            assert np.allclose(M1, M2, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(M2).max()))


# ------------------------------------------------------------------ synthesis
def test_lti_bound_matches_hinfsyn(weights):
    """No parameter blocks: the step-one optimum equals the H-infinity optimum of slycot's sb10ad."""
    G = mass_spring_damper(n_masses=3)
    Gl = LFTSystem.from_lti(*G.frozen_matrices([0.0]))
    P = mixed_sensitivity_plant(Gl, weights)
    gam = control.hinfsyn(control.ss(P.A, P.Bu, P.Cy, P.Dyu), 1, 1)[2]
    res = synthesise_lpv(P, n_meas=1, n_ctrl=1)
    assert res.gamma_opt == pytest.approx(gam, rel=0.01)
    assert res.gamma_opt >= gam * (1 - 1e-4)  # the LMI optimum cannot beat the exact optimum
    # the verified bound of the constructed controller is at most the back-off level (small slack
    # for the verification margin) and at least the exact optimum
    assert gam * (1 - 1e-6) <= res.bound.gamma <= res.gamma_design * (1 + 1e-6)


def test_lpv_controller_copies_blocks_and_is_certified(design3):
    G, P, res = design3
    K = res.controller
    assert K.nu == 1 and K.ny == 1
    assert K.parameters == G.parameters
    assert [(b.parameter, b.size) for b in K.blocks] == [(b.parameter, b.size) for b in G.merged().blocks]
    assert K.nx == P.nx
    assert res.bound.gamma <= res.gamma_design * (1 + 1e-6)
    # designed at the back-off 1.05, or nearer to the optimum by the polish (SynthesisOptions.target)
    assert res.gamma_opt < res.gamma_design <= 1.05 * res.gamma_opt * (1 + 1e-9)
    # every solve whose result is used is 'optimal'; the first, rough solve only sets the balancing
    # coordinates (lpv_synthesis module docstring)
    assert all(st.status == "optimal" for k, st in res.stats.items() if k != "step1_raw")
    assert res.stats["step2_controller"].solver == "slycot-sb10fd"
    # frozen H-inf norms of the closed loop are lower bounds of the certified bound
    from lpv_reduction_ros.core.analysis import frozen_hinf_grid
    assert frozen_hinf_grid(res.closed_loop, points_per_parameter=5).max <= res.bound.gamma * (1 + 1e-6)


def test_unreachable_gamma_is_infeasible(weights):
    G = mass_spring_damper(n_masses=2)
    P = mixed_sensitivity_plant(G, weights)
    with pytest.raises(InfeasibleError, match="gamma_max"):
        synthesise_lpv(P, n_meas=1, n_ctrl=1, options=SynthesisOptions(gamma_max=0.1))


def test_non_stabilisable_design_is_rejected(weights):
    # an unstable mode that the input cannot reach
    A = np.array([[0.5, 0.0], [0.0, -1.0]])
    G = LFTSystem.from_lti(A, [[0.0], [1.0]], [[1.0, 1.0]], [[0.0]])
    P = mixed_sensitivity_plant(G, weights)
    with pytest.raises(UnstabilisableError, match="not stabilisable"):
        synthesise_lpv(P, n_meas=1, n_ctrl=1)


def test_bad_sizes_and_options():
    P = mixed_sensitivity_plant(mass_spring_damper(n_masses=2), weights_from_config(WEIGHTS))
    with pytest.raises(ModelValidationError, match="n_meas"):
        synthesise_lpv(P, n_meas=0, n_ctrl=1)
    with pytest.raises(ModelValidationError, match="backoff"):
        SynthesisOptions(backoff=1.0)


def test_remove_feedthrough_closes_the_loop_exactly():
    K0 = LFTSystem.from_lti([[-1.0]], [[1.0]], [[2.0]], [[0.5]])
    D22 = np.array([[0.3]])
    K = remove_feedthrough(K0, D22)
    # u = K0 (y - D22 u)  <=>  u = K y, checked on the frequency response
    for w in (0.0, 0.5, 4.0):
        k0 = _freq(K0.A, K0.Bu, K0.Cy, K0.Dyu, w)[0, 0]
        k = _freq(K.A, K.Bu, K.Cy, K.Dyu, w)[0, 0]
        assert k == pytest.approx(k0 / (1 + k0 * 0.3), rel=1e-12)


# ------------------------------------------------------------------ construction details
def test_completion_has_the_required_blocks():
    from lpv_reduction_ros.core.control_design.synthesis_steps import completion

    rng = np.random.default_rng(3)
    M = rng.standard_normal((4, 4))
    R = M @ M.T + 0.5 * np.eye(4)
    S = np.linalg.inv(R) + 0.3 * np.eye(4) + 0.1 * (lambda N: N @ N.T)(rng.standard_normal((4, 4)))
    X = completion(R, S)
    assert np.allclose(X, X.T) and np.linalg.eigvalsh(X)[0] > 0
    assert np.allclose(X[:4, :4], S, atol=1e-12)
    assert np.allclose(np.linalg.inv(X)[:4, :4], R, rtol=1e-9, atol=1e-9)


def test_balanced_plant_is_the_same_system(weights):
    from lpv_reduction_ros.core.control_design.synthesis_steps import balanced_plant, balancing

    rng = np.random.default_rng(5)
    P = mixed_sensitivity_plant(mass_spring_damper(n_masses=3), weights).merged()
    def spd(n, scale):
        M = rng.standard_normal((n, n))
        return scale * (M @ M.T + 0.1 * np.eye(n))
    R, S = spd(P.nx, 1e-2), spd(P.nx, 1e3)
    L, J = spd(P.nw, 10.0), spd(P.nw, 0.1)
    T, Ti = balancing(R, S)
    assert np.allclose(T @ Ti, np.eye(P.nx), atol=1e-9)
    Rb, Sb = T @ R @ T.T, Ti.T @ S @ Ti
    assert np.allclose(Rb, Sb, rtol=1e-8, atol=1e-10) and np.allclose(Rb, np.diag(np.diag(Rb)), atol=1e-8 * Rb.max())
    Pb = balanced_plant(P, R, S, L, J)
    for rho in (-1.0, 0.3, 1.0):
        A, B, C, D = P.frozen_matrices([rho])
        Ab, Bb, Cb, Db = Pb.frozen_matrices([rho])
        for w in (0.0, 0.2, 3.0):
            assert np.allclose(_freq(A, B, C, D, w), _freq(Ab, Bb, Cb, Db, w), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("method", ["riccati", "lmi"])
def test_both_constructions_give_certified_controllers(design3, method):
    G, P, _ = design3
    res = synthesise_lpv(P, n_meas=1, n_ctrl=1, options=SynthesisOptions(method=method, fallback=False))
    assert res.options.method == method
    expected = "slycot-sb10fd" if method == "riccati" else ("clarabel", "clarabel-qdldl")
    assert res.stats["step2_controller"].solver in expected
    assert res.bound.gamma <= res.gamma_design * (1 + 1e-6)
    CL = lower_lft(P, res.controller, n_meas=1, n_ctrl=1)
    assert np.allclose(CL.system_matrix(), res.closed_loop.system_matrix())


def test_bad_method_is_rejected():
    with pytest.raises(ModelValidationError, match="method"):
        SynthesisOptions(method="newton")


def test_paper_modal_model_gets_a_certified_controller():
    """Regression (issue 4): K_red_modal on the committed modal order-4 model of the benchmark.

    In raw coordinates the step-two LMI failed at every back-off for this model; the balanced
    construction gives a controller whose closed loop with the full G is stable on a fine grid and
    has (numerically) zero steady-state error.
    """
    from pathlib import Path

    from lpv_reduction_ros.core.control_design.evaluation import closed_loop_tracking, steady_state_errors
    from lpv_reduction_ros.core.analysis import frozen_stability, parameter_grid
    from lpv_reduction_ros.core.document import load_system
    from lpv_reduction_ros.tools.synthesise import load_config

    repo = Path(__file__).resolve().parent.parent
    model = load_system(repo / "bench/results/models/N10_nrho1_order4_modal_barrier.json").system
    W = weights_from_config(load_config(repo / "config/synthesis.yaml")["weights"])
    res = synthesise_lpv(mixed_sensitivity_plant(model, W), n_meas=1, n_ctrl=1)
    assert res.bound.gamma <= res.gamma_design * (1 + 1e-6)
    G = mass_spring_damper(n_masses=10)
    CL = closed_loop_tracking(G, res.controller)
    grid = parameter_grid(CL, points_per_parameter=41)
    assert frozen_stability(CL, grid)[0]
    assert steady_state_errors(CL, grid).max() < 0.01

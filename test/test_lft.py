"""LFT systems: frozen evaluation, merging, interconnections, affine construction, validation."""

from __future__ import annotations

import control
import numpy as np
import pytest

from lpv_reduction_ros.core import (Block, IllPosedError, LFTSystem, ModelValidationError, Parameter, difference,
                                    lower_lft, series)
from lpv_reduction_ros.core.interconnections import unite_parameters

PARAMS = (Parameter("a", -1.0, 1.0), Parameter("b", 0.5, 2.0), Parameter("c", -3.0, -1.0))


def random_lft(rng, *, nx=4, nu=1, ny=1, blocks=(("a", 1), ("b", 2)), params=PARAMS, dvw=0.1) -> LFTSystem:
    """A random LFT with small Dvw (well posed: ||Dvw|| < 1)."""
    blocks = tuple(Block(p, r) for p, r in blocks)
    used = {b.parameter for b in blocks}
    params = tuple(p for p in params if p.name in used)
    q = sum(b.size for b in blocks)
    Dvw = rng.standard_normal((q, q))
    Dvw *= dvw / max(np.linalg.norm(Dvw, 2), 1e-12)
    return LFTSystem(
        A=rng.standard_normal((nx, nx)) - 3.0 * np.eye(nx), Bw=rng.standard_normal((nx, q)),
        Bu=rng.standard_normal((nx, nu)), Cv=rng.standard_normal((q, nx)), Dvw=Dvw,
        Dvu=rng.standard_normal((q, nu)), Cy=rng.standard_normal((ny, nx)), Dyw=rng.standard_normal((ny, q)),
        Dyu=rng.standard_normal((ny, nu)), parameters=params, blocks=blocks,
    )


def random_rho(rng, system: LFTSystem) -> np.ndarray:
    return np.array([rng.uniform(p.lo, p.hi) for p in system.parameters])


def fu_formula(system: LFTSystem, rho) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Upper LFT written out: M22 + M21 Delta (I - M11 Delta)^{-1} M12 with explicit inverses."""
    delta = [p.normalise(r) for p, r in zip(system.parameters, rho)]
    names = system.parameter_names
    Delta = np.diag(np.concatenate([np.full(b.size, delta[names.index(b.parameter)]) for b in system.blocks]))
    W = Delta @ np.linalg.inv(np.eye(system.nw) - system.Dvw @ Delta)
    return (system.A + system.Bw @ W @ system.Cv, system.Bu + system.Bw @ W @ system.Dvu,
            system.Cy + system.Dyw @ W @ system.Cv, system.Dyu + system.Dyw @ W @ system.Dvu)


def freq_response(A, B, C, D, s: complex) -> np.ndarray:
    return D + C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B)


FREQS = (0.0, 0.3j, 1.7j, 0.2 + 5.0j)


def test_freeze_equals_upper_lft_formula():
    rng = np.random.default_rng(1)
    for _ in range(5):
        G = random_lft(rng, nx=4, nu=2, ny=3, blocks=(("a", 1), ("b", 2), ("a", 2)), dvw=0.5)
        rho = random_rho(rng, G)
        expected = fu_formula(G, rho)
        got = G.frozen_matrices(rho)
        for e, g in zip(expected, got):
            np.testing.assert_allclose(g, e, rtol=1e-11, atol=1e-11)
        ss = G.freeze(rho)
        assert isinstance(ss, control.StateSpace)
        for e, g in zip(expected, (ss.A, ss.B, ss.C, ss.D)):
            np.testing.assert_allclose(np.asarray(g), e, rtol=1e-11, atol=1e-11)


def test_freeze_accepts_mapping_and_checks_names():
    rng = np.random.default_rng(2)
    G = random_lft(rng)
    rho = random_rho(rng, G)
    by_name = G.frozen_matrices({"b": rho[1], "a": rho[0]})
    for x, y in zip(by_name, G.frozen_matrices(rho)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ModelValidationError, match="missing parameters \\['b'\\]"):
        G.frozen_matrices({"a": 0.0})
    with pytest.raises(ModelValidationError, match="unknown parameters \\['z'\\]"):
        G.frozen_matrices({"a": 0.0, "b": 1.0, "z": 0.0})
    with pytest.raises(ModelValidationError, match="rho: expected 2 values"):
        G.frozen_matrices([0.0])
    with pytest.raises(ModelValidationError, match="rho: contains NaN"):
        G.frozen_matrices([np.nan, 1.0])
    with pytest.raises(ModelValidationError, match="rho: values must be numbers"):
        G.frozen_matrices(["low", 1.0])
    with pytest.raises(ModelValidationError, match="delta: expected 2 values, got 1"):
        G.frozen_matrices_normalised([0.5])
    with pytest.raises(ModelValidationError, match="delta: expected 2 values, got 3"):
        G.frozen_matrices_normalised([0.5, 0.1, 0.2])


def test_merged_groups_channels_and_preserves_frozen_models():
    rng = np.random.default_rng(3)
    G = random_lft(rng, blocks=(("a", 1), ("b", 2), ("a", 2), ("c", 1)), dvw=0.6)
    M = G.merged()
    assert M.blocks == (Block("a", 3), Block("b", 2), Block("c", 1))
    assert M.block_sizes_by_parameter() == G.block_sizes_by_parameter() == {"a": 3, "b": 2, "c": 1}
    for _ in range(4):
        rho = random_rho(rng, G)
        for x, y in zip(M.frozen_matrices(rho), G.frozen_matrices(rho)):
            np.testing.assert_allclose(x, y, rtol=1e-11, atol=1e-11)


def _frozen_ss(system: LFTSystem, values: dict) -> control.StateSpace:
    return system.freeze({n: values[n] for n in system.parameter_names})


def test_difference_equals_frozen_parallel_connection():
    rng = np.random.default_rng(4)
    G = random_lft(rng, nx=4, nu=2, ny=2, blocks=(("a", 1), ("b", 2)), dvw=0.4)
    K = random_lft(rng, nx=2, nu=2, ny=2, blocks=(("b", 1), ("c", 2)), dvw=0.4)
    E = difference(G, K)
    assert E.parameter_names == ("a", "b", "c")
    assert (E.nx, E.nw) == (G.nx + K.nx, G.nw + K.nw)
    for _ in range(3):
        values = {p.name: rng.uniform(p.lo, p.hi) for p in PARAMS}
        ref = control.parallel(_frozen_ss(G, values), -_frozen_ss(K, values))
        got = E.frozen_matrices([values[n] for n in E.parameter_names])
        # state [x_G; x_K] in both, so the realisations agree entry by entry
        for g, r in zip(got, (ref.A, ref.B, ref.C, ref.D)):
            np.testing.assert_allclose(g, np.asarray(r), rtol=1e-10, atol=1e-10)


def test_series_equals_frozen_series_connection():
    rng = np.random.default_rng(5)
    G1 = random_lft(rng, nx=3, nu=1, ny=2, blocks=(("a", 2),), dvw=0.4)
    G2 = random_lft(rng, nx=2, nu=2, ny=1, blocks=(("a", 1), ("c", 1)), dvw=0.4)
    S = series(G2, G1)
    assert (S.nu, S.ny, S.nx) == (1, 1, 5)
    for _ in range(3):
        values = {p.name: rng.uniform(p.lo, p.hi) for p in PARAMS}
        f1, f2 = _frozen_ss(G1, values), _frozen_ss(G2, values)
        got = S.frozen_matrices([values[n] for n in S.parameter_names])
        for s in FREQS:
            expected = freq_response(f2.A, f2.B, f2.C, f2.D, s) @ freq_response(f1.A, f1.B, f1.C, f1.D, s)
            np.testing.assert_allclose(freq_response(*got, s), expected, rtol=1e-10, atol=1e-10)
        ref = control.series(f1, f2)
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(got[0])),
                                   np.sort_complex(np.linalg.eigvals(np.asarray(ref.A))), rtol=1e-9, atol=1e-9)
    with pytest.raises(ModelValidationError, match="series"):
        series(G1, G1)


def test_lower_lft_equals_frozen_feedback_formula():
    rng = np.random.default_rng(6)
    # P: inputs (d: 2, u_c: 1), outputs (z: 1, y_m: 2); K: 2 inputs, 1 output, own parameter block
    P = random_lft(rng, nx=4, nu=3, ny=3, blocks=(("a", 2), ("b", 1)), dvw=0.3)
    P = P.replace(Dyu=0.3 * P.Dyu)  # keep the algebraic loop I - D_K D_22 well conditioned
    K = random_lft(rng, nx=2, nu=2, ny=1, blocks=(("b", 1), ("c", 1)), dvw=0.3)
    K = K.replace(Dyu=0.5 * K.Dyu)
    CL = lower_lft(P, K, n_meas=2, n_ctrl=1)
    assert (CL.nx, CL.nw, CL.nu, CL.ny) == (6, 5, 2, 1)
    assert CL.parameter_names == ("a", "b", "c")
    for _ in range(3):
        values = {p.name: rng.uniform(p.lo, p.hi) for p in PARAMS}
        fp, fk = _frozen_ss(P, values), _frozen_ss(K, values)
        got = CL.frozen_matrices([values[n] for n in CL.parameter_names])
        for s in FREQS:
            Hp = freq_response(fp.A, fp.B, fp.C, fp.D, s)
            Hk = freq_response(fk.A, fk.B, fk.C, fk.D, s)
            P11, P12, P21, P22 = Hp[:1, :2], Hp[:1, 2:], Hp[1:, :2], Hp[1:, 2:]
            expected = P11 + P12 @ Hk @ np.linalg.solve(np.eye(2) - P22 @ Hk, P21)
            np.testing.assert_allclose(freq_response(*got, s), expected, rtol=1e-9, atol=1e-9)


def test_lower_lft_with_lti_controller_matches_control_feedback():
    rng = np.random.default_rng(7)
    # P = [[G, G], [G, G]] style plant: z = y_m = G (d + u); u = -K y_m is control.feedback(G, K)
    G = random_lft(rng, nx=3, nu=1, ny=1, blocks=(("a", 1),), dvw=0.2)
    P = G.replace(Bu=np.hstack([G.Bu, G.Bu]), Dvu=np.hstack([G.Dvu, G.Dvu]), Cy=np.vstack([G.Cy, G.Cy]),
                  Dyw=np.vstack([G.Dyw, G.Dyw]), Dyu=np.full((2, 2), G.Dyu[0, 0]))
    Kss = control.ss([[-2.0]], [[1.0]], [[1.5]], [[0.4]])
    K = LFTSystem.from_lti(Kss.A, Kss.B, -np.asarray(Kss.C), -np.asarray(Kss.D))  # u = -K y
    CL = lower_lft(P, K, n_meas=1, n_ctrl=1)
    rho = [0.3]
    ref = control.feedback(G.freeze(rho), Kss)  # negative feedback
    got = CL.frozen_matrices(rho)
    for s in FREQS:
        np.testing.assert_allclose(freq_response(*got, s),
                                   freq_response(ref.A, ref.B, ref.C, ref.D, s), rtol=1e-10, atol=1e-10)


def test_lower_lft_rejects_bad_sizes_and_ill_posed_loops():
    rng = np.random.default_rng(8)
    P = random_lft(rng, nx=2, nu=2, ny=2, blocks=(("a", 1),))
    P = P.replace(Dyu=np.array([[0.0, 0.0], [0.0, 1.0]]))
    K1 = LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0]], [[1.0]])  # D_K * D_22 = 1: singular loop
    with pytest.raises(IllPosedError, match="ill posed"):
        lower_lft(P, K1, n_meas=1, n_ctrl=1)
    with pytest.raises(ModelValidationError, match="K must have 2 inputs"):
        lower_lft(P, K1, n_meas=2, n_ctrl=1)
    other = random_lft(rng, nx=2, blocks=(("a", 1),), params=(Parameter("a", 0.0, 1.0),))
    with pytest.raises(ModelValidationError, match="parameter 'a' has range"):
        unite_parameters(P, other)
    with pytest.raises(ModelValidationError, match="G is 1x1 but K is 2x2"):
        difference(other, P)


def test_from_affine_reproduces_affine_matrices_and_ranks():
    rng = np.random.default_rng(9)
    nx, nu, ny = 5, 2, 1
    params = (Parameter("p", -2.0, 3.0), Parameter("s", 10.0, 11.0))
    # coefficient of p of rank 1 (outer product), of s of rank 2
    def low_rank(rank):
        L = rng.standard_normal((nx + ny, rank))
        R = rng.standard_normal((rank, nx + nu))
        M = L @ R
        return M[:nx, :nx], M[:nx, nx:], M[nx:, :nx], M[nx:, nx:]
    A0, B0 = rng.standard_normal((nx, nx)), rng.standard_normal((nx, nu))
    C0, D0 = rng.standard_normal((ny, nx)), rng.standard_normal((ny, nu))
    (A1, B1, C1, D1), (A2, B2, C2, D2) = low_rank(1), low_rank(2)
    G = LFTSystem.from_affine([A0, A1, A2], [B0, B1, B2], [C0, C1, C2], [D0, D1, D2], params)
    assert G.blocks == (Block("p", 1), Block("s", 2))
    assert not np.any(G.Dvw)
    for _ in range(5):
        rho = np.array([rng.uniform(p.lo, p.hi) for p in params])
        expected = (A0 + rho[0] * A1 + rho[1] * A2, B0 + rho[0] * B1 + rho[1] * B2,
                    C0 + rho[0] * C1 + rho[1] * C2, D0 + rho[0] * D1 + rho[1] * D2)
        for e, g in zip(expected, G.frozen_matrices(rho)):
            np.testing.assert_allclose(g, e, rtol=1e-10, atol=1e-9)
    # a parameter that does not enter gets no block
    Z = LFTSystem.from_affine([A0, A1, 0 * A2], [B0, B1, 0 * B2], [C0, C1, 0 * C2], [D0, D1, 0 * D2], params)
    assert Z.blocks == (Block("p", 1),)


def test_from_affine_rejects_bad_coefficients():
    params = (Parameter("p"),)
    A = [np.eye(2), np.eye(2)]
    B = [np.ones((2, 1)), np.zeros((2, 1))]
    C = [np.ones((1, 2)), np.zeros((1, 2))]
    D = [np.zeros((1, 1)), np.zeros((1, 1))]
    with pytest.raises(ModelValidationError, match="A needs 2 coefficient matrices"):
        LFTSystem.from_affine(A[:1], B, C, D, params)
    with pytest.raises(ModelValidationError, match=r"B\[1\] has shape \(1, 2\)"):
        LFTSystem.from_affine(A, [B[0], np.zeros((1, 2))], C, D, params)
    with pytest.raises(ModelValidationError, match=r"C\[1\] contains NaN"):
        LFTSystem.from_affine(A, B, [C[0], np.full((1, 2), np.nan)], D, params)


def test_parameter_normalise_denormalise():
    p = Parameter("k", 0.0, 4.0)
    assert p.center == 2.0 and p.half_width == 2.0
    assert float(p.normalise(3.0)) == 0.5
    assert float(p.denormalise(-1.0)) == 0.0
    np.testing.assert_allclose(p.normalise([0.0, 2.0, 4.0]), [-1.0, 0.0, 1.0])
    x = np.random.default_rng(10).uniform(0.0, 4.0, 50)
    np.testing.assert_allclose(p.denormalise(p.normalise(x)), x, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(p.grid(5), [0.0, 1.0, 2.0, 3.0, 4.0])


def test_system_normalise_range_check_names_the_parameter():
    rng = np.random.default_rng(11)
    G = random_lft(rng)  # a in [-1, 1], b in [0.5, 2]
    np.testing.assert_allclose(G.normalise([0.0, 2.0]), [0.0, 1.0])
    # a round trip through normalised values may overshoot by rounding only: accepted
    np.testing.assert_allclose(G.normalise([1.0 + 1e-12, 0.5]), [1.0, -1.0])
    with pytest.raises(ModelValidationError, match="parameter 'b' = 2.5 is outside its range \\[0.5, 2.0\\]"):
        G.normalise([0.0, 2.5])
    with pytest.raises(ModelValidationError, match="parameter 'a'"):
        G.freeze([-1.01, 1.0])


def test_delta_matrix_follows_blocks():
    rng = np.random.default_rng(12)
    G = random_lft(rng, blocks=(("b", 2), ("a", 1), ("b", 1)))
    np.testing.assert_array_equal(np.diag(G.delta_matrix([0.25, -0.5])), [-0.5, -0.5, 0.25, -0.5])
    with pytest.raises(ModelValidationError, match="delta: expected 2 values"):
        G.delta_matrix([0.1])


@pytest.mark.parametrize("name, shape", [("A", (4, 3)), ("Bw", (4, 2)), ("Bu", (3, 1)), ("Cv", (2, 4)),
                                         ("Dvw", (3, 2)), ("Dvu", (3, 2)), ("Cy", (1, 3)), ("Dyw", (1, 2)),
                                         ("Dyu", (2, 1))])
def test_wrong_shape_names_the_matrix(name, shape):
    G = random_lft(np.random.default_rng(13))
    with pytest.raises(ModelValidationError, match=f"matrix {name}"):
        G.replace(**{name: np.zeros(shape)})


@pytest.mark.parametrize("name", ["A", "Bw", "Bu", "Cv", "Dvw", "Dvu", "Cy", "Dyw", "Dyu"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_entries_name_the_matrix(name, bad):
    G = random_lft(np.random.default_rng(14))
    M = np.array(getattr(G, name))
    M[0, 0] = bad
    with pytest.raises(ModelValidationError, match=f"matrix {name}: contains NaN or infinite"):
        G.replace(**{name: M})


def test_non_numeric_and_wrong_rank_matrices():
    G = random_lft(np.random.default_rng(15))
    with pytest.raises(ModelValidationError, match="matrix Cy: not numeric"):
        G.replace(Cy=[["x", 1.0, 2.0, 3.0]])
    with pytest.raises(ModelValidationError, match="matrix Dyu: expected a 2-D array"):
        G.replace(Dyu=np.zeros((1, 1, 1)))
    with pytest.raises(ModelValidationError, match="matrix A: must be square"):
        G.replace(A=np.zeros((4, 3)))


def test_arrays_are_read_only_copies():
    A = -np.eye(2)
    G = LFTSystem.from_lti(A, np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    A[0, 0] = 5.0
    assert G.A[0, 0] == -1.0
    with pytest.raises(ValueError):
        G.A[0, 0] = 3.0


@pytest.mark.parametrize("lo, hi", [(1.0, 1.0), (2.0, -2.0), (0.0, np.inf), (np.nan, 1.0)])
def test_bad_parameter_ranges(lo, hi):
    with pytest.raises(ModelValidationError, match="parameter 'rho_x'"):
        Parameter("rho_x", lo, hi)


def test_bad_parameters_and_blocks():
    with pytest.raises(ModelValidationError, match="parameter name"):
        Parameter("", 0.0, 1.0)
    with pytest.raises(ModelValidationError, match="range bounds must be numbers"):
        Parameter("p", "low", 1.0)
    with pytest.raises(ModelValidationError, match="size must be a positive integer"):
        Block("p", 0)
    with pytest.raises(ModelValidationError, match="size must be a positive integer"):
        Block("p", 1.5)
    G = random_lft(np.random.default_rng(16))
    with pytest.raises(ModelValidationError, match="unknown parameter 'zz'"):
        G.replace(blocks=(Block("a", 1), Block("zz", 2)))
    with pytest.raises(ModelValidationError, match="names must be unique"):
        G.replace(parameters=(Parameter("a"), Parameter("a", 0.0, 1.0)))
    # blocks that do not add up to the delta channels of the matrices
    with pytest.raises(ModelValidationError, match="matrix Bw: expected shape \\(4, 4\\)"):
        G.replace(blocks=(Block("a", 2), Block("b", 2)))


def test_ill_posed_lft_is_rejected():
    kw = dict(A=[[-1.0]], Bw=[[1.0]], Bu=[[1.0]], Cv=[[1.0]], Dvu=[[0.0]], Cy=[[1.0]], Dyw=[[0.0]], Dyu=[[0.0]],
              parameters=(Parameter("rho", -1.0, 1.0),), blocks=(Block("rho", 1),))
    with pytest.raises(IllPosedError, match="ill posed.*delta=\\[1.0\\]"):
        LFTSystem(Dvw=[[1.0]], **kw)
    # |Dvw| < 1 is well posed on the whole box
    G = LFTSystem(Dvw=[[0.9]], **kw)
    A, *_ = G.frozen_matrices([1.0])
    np.testing.assert_allclose(A, [[-1.0 + 1.0 / (1.0 - 0.9)]])
    # singular inside the box (delta = 0.5), found by the grid check
    with pytest.raises(IllPosedError):
        LFTSystem(Dvw=[[2.0]], **kw)


def test_lti_system_has_no_parameters():
    G = LFTSystem.from_lti([[-1.0, 0.0], [1.0, -2.0]], [[1.0], [0.0]], [[0.0, 1.0]], [[0.0]])
    assert G.is_lti and G.nw == 0 and G.n_parameters == 0
    A, B, C, D = G.frozen_matrices([])
    np.testing.assert_array_equal(A, G.A)
    assert G.merged().equals(G)


def test_change_coordinates_keeps_the_frozen_systems_and_checks_sizes():
    from lpv_reduction_ros.core import ModelValidationError, mass_spring_damper

    G = mass_spring_damper(n_masses=3).merged()
    rng = np.random.default_rng(0)
    T = rng.standard_normal((G.nx, G.nx)) + 3 * np.eye(G.nx)
    S = rng.standard_normal((G.nw, G.nw)) + 3 * np.eye(G.nw)
    H = G.change_coordinates(T, S)
    for rho in (-1.0, 0.4):
        A, B, C, D = G.frozen_matrices([rho])
        Ah, Bh, Ch, Dh = H.frozen_matrices([rho])
        for w in (0.0, 0.7):
            g = D + C @ np.linalg.solve(1j * w * np.eye(len(A)) - A, B)
            h = Dh + Ch @ np.linalg.solve(1j * w * np.eye(len(Ah)) - Ah, Bh)
            np.testing.assert_allclose(g, h, rtol=1e-9, atol=1e-12)
    with pytest.raises(ModelValidationError, match="change_coordinates"):
        G.change_coordinates(np.eye(G.nx + 1), S)

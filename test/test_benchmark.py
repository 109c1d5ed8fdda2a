"""The paper's mass-spring-damper benchmark: equations of motion, variants, reference numbers."""

from __future__ import annotations

import numpy as np
import pytest

from lpv_reduction_ros.core import (Block, MassSpringDamperSpec, ModelValidationError, Parameter,
                                    mass_spring_damper)
from lpv_reduction_ros.core.analysis import certified_l2_bound, frozen_hinf_grid


def hand_built_model(rho, *, n, n_rho, m, d, k0, k_rho, coupling):
    """(A, B, C, D) of the chain written force by force, as in the paper (docs/benchmark.md).

    Stiffness ``k_i = k0 + rho_{(i mod n_rho)} k_rho`` (0-based i, physical rho). ``paper``:
    ``F_{i,j} = d (v_i - v_j) + k_j (x_i - x_j)``; ``symmetric``: the spring between masses
    i-1 and i has stiffness k_i on both sides.
    """
    k = [k0 + rho[i % n_rho] * k_rho for i in range(n)]

    def accelerations(x, v, u):
        def ground(i):
            return d * v[i] + k[i] * x[i]

        def coupling_force(i, j):
            if coupling == "paper":
                kk = k[j]
            else:
                kk = k[max(i, j)]  # spring between masses min(i,j) and max(i,j)
            return d * (v[i] - v[j]) + kk * (x[i] - x[j])

        a = np.zeros(n)
        for i in range(n):
            f = -ground(i)
            if i > 0:
                f -= coupling_force(i, i - 1)
            if i < n - 1:
                f -= coupling_force(i, i + 1)
            if i == n - 1:
                f += u
            a[i] = f / m
        return a

    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, 1))
    for col in range(2 * n):
        z = np.zeros(2 * n)
        z[col] = 1.0
        A[:n, col] = z[n:]  # x' = v
        A[n:, col] = accelerations(z[:n], z[n:], 0.0)
    B[n:, 0] = accelerations(np.zeros(n), np.zeros(n), 1.0)
    C = np.zeros((1, 2 * n))
    C[0, n - 1] = 1.0
    return A, B, C, np.zeros((1, 1))


@pytest.fixture(scope="module")
def paper_model():
    return mass_spring_damper()


def test_paper_model_sizes_and_block(paper_model):
    G = paper_model
    assert (G.nx, G.nu, G.ny) == (20, 1, 1)
    assert G.parameters == (Parameter("rho_1", -1.0, 1.0),)
    # from_affine with one parameter: the rank of the stiffness pattern, r = N = 10
    assert G.blocks == (Block("rho_1", 10),)


def test_paper_certified_bound_and_frozen_maximum(paper_model):
    bound = certified_l2_bound(paper_model)
    assert bound.gamma == pytest.approx(3.367, rel=2e-3)
    assert bound.solver.status == "optimal"
    frozen = frozen_hinf_grid(paper_model, points_per_parameter=21)
    assert frozen.max == pytest.approx(3.09, rel=5e-3)
    assert frozen.argmax.tolist() == [-1.0]
    # the peak of the softest chain is at DC
    assert frozen.peak_frequencies[int(np.argmax(frozen.values))] == pytest.approx(0.0, abs=1e-6)
    assert bound.gamma >= frozen.max


@pytest.mark.parametrize("coupling", ["paper", "symmetric"])
@pytest.mark.parametrize("n_rho", [1, 2, 3])
def test_frozen_model_equals_hand_built_equations(coupling, n_rho):
    rng = np.random.default_rng(100 + n_rho)
    settings = dict(n=3, n_rho=n_rho, m=1.7, d=0.4, k0=0.9, k_rho=0.35)
    G = mass_spring_damper(n_masses=3, n_rho=n_rho, mass=1.7, damping=0.4, k0=0.9, k_rho=0.35,
                           rho_lo=0.5, rho_hi=2.0, coupling=coupling)
    assert G.parameter_names == tuple(f"rho_{j + 1}" for j in range(n_rho))
    for _ in range(3):
        rho = rng.uniform(0.5, 2.0, n_rho)
        expected = hand_built_model(rho, coupling=coupling, **settings)
        for name, e, g in zip("ABCD", expected, G.frozen_matrices(rho)):
            np.testing.assert_allclose(g, e, rtol=1e-12, atol=1e-12, err_msg=f"matrix {name}")


def test_couplings_agree_for_one_parameter():
    rng = np.random.default_rng(200)
    Gp = mass_spring_damper(n_masses=6, n_rho=1, coupling="paper")
    Gs = mass_spring_damper(n_masses=6, n_rho=1, coupling="symmetric")
    assert Gp.blocks == Gs.blocks
    for rho in [[-1.0], [1.0], [rng.uniform(-1, 1)]]:
        for a, b in zip(Gp.frozen_matrices(rho), Gs.frozen_matrices(rho)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n_rho", [2, 3, 6])
def test_couplings_differ_for_several_parameters(n_rho):
    rng = np.random.default_rng(300 + n_rho)
    Gp = mass_spring_damper(n_masses=6, n_rho=n_rho, coupling="paper")
    Gs = mass_spring_damper(n_masses=6, n_rho=n_rho, coupling="symmetric")
    # equal parameters: the same chain
    uniform = np.full(n_rho, 0.3)
    np.testing.assert_allclose(Gp.frozen_matrices(uniform)[0], Gs.frozen_matrices(uniform)[0], atol=1e-12)
    rho = rng.uniform(-1.0, 1.0, n_rho)
    Ap, As = Gp.frozen_matrices(rho)[0], Gs.frozen_matrices(rho)[0]
    assert np.max(np.abs(Ap - As)) > 1e-3
    # the symmetric chain has a symmetric stiffness matrix, the paper's formula does not
    Kp, Ks = -Ap[6:, :6], -As[6:, :6]
    np.testing.assert_allclose(Ks, Ks.T, atol=1e-12)
    assert np.max(np.abs(Kp - Kp.T)) > 1e-3


@pytest.mark.parametrize("n_rho", [2, 5])
def test_block_sizes_are_ranks_of_parameter_coefficients(n_rho):
    """Each parameter's block size is the rank of its coefficient in A (only A depends on rho)."""
    G = mass_spring_damper(n_masses=10, n_rho=n_rho)
    sizes = G.block_sizes_by_parameter()
    for j, name in enumerate(G.parameter_names):
        lo, hi = np.zeros(n_rho), np.zeros(n_rho)
        hi[j] = 1.0
        Aj = G.frozen_matrices(hi)[0] - G.frozen_matrices(lo)[0]
        assert sizes[name] == np.linalg.matrix_rank(Aj, tol=1e-9)
    assert sum(sizes.values()) == G.nw


def test_rho_indexing_repeats_every_n_rho_springs():
    # spring i uses rho_((i-1) mod n_rho + 1): with n_rho = 2 only odd springs see rho_1
    G = mass_spring_damper(n_masses=4, n_rho=2, coupling="symmetric", k0=1.0, k_rho=0.5)
    A = G.frozen_matrices([1.0, -1.0])[0]
    K = -A[4:, :4]
    k = [1.5, 0.5, 1.5, 0.5]  # k_1, k_2, k_3, k_4
    np.testing.assert_allclose(np.diag(K), [k[0] + k[1], k[1] + k[1] + k[2], k[2] + k[2] + k[3], k[3] + k[3]])


def test_overrides_and_spec():
    spec = MassSpringDamperSpec(n_masses=4, n_rho=2)
    G1 = mass_spring_damper(spec)
    G2 = mass_spring_damper(spec, coupling="symmetric")
    G3 = mass_spring_damper(n_masses=4, n_rho=2, coupling="symmetric")
    assert G2.equals(G3)
    assert not G1.equals(G2)
    assert spec.to_dict()["coupling"] == "paper"


@pytest.mark.parametrize("field, value, message", [
    ("n_masses", 1, "n_masses must be at least 2"),
    ("n_masses", 2.5, "n_masses must be an integer"),
    ("n_rho", 0, "n_rho must be in 1..n_masses"),
    ("n_rho", 11, "n_rho must be in 1..n_masses"),
    ("mass", 0.0, "mass must be positive"),
    ("damping", -0.1, "damping must be non-negative"),
    ("k0", float("nan"), "k0 must be a finite number"),
    ("k_rho", "x", "k_rho must be a finite number"),
    ("rho_lo", 1.0, "rho range needs rho_lo < rho_hi"),
    ("coupling", "ring", "coupling must be one of"),
])
def test_bad_benchmark_settings_name_the_field(field, value, message):
    with pytest.raises(ModelValidationError, match=f"benchmark: {message}"):
        MassSpringDamperSpec(**{field: value})

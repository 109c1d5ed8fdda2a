"""Full-block multipliers as a sum of pieces on pairs of neighbouring parameters (``full-block-pairs``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lpv_reduction_ros.core import VerificationError, difference, mass_spring_damper
from lpv_reduction_ros.core.analysis import FullBlockCertificate, certified_l2_bound, frozen_hinf_grid, full_block_bound_from_certificate
from lpv_reduction_ros.core.analysis.fullblock_certificate import MultiplierPiece, box_vertices, piece_groups, pieces_sum
from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings
from test_fullblock import random_scalar_parameters


@pytest.fixture(scope="module")
def chain3():
    """The chain with N = 3 masses and three parameters: its D/G bound and the pairs bound."""
    G = mass_spring_damper(n_masses=3, n_rho=3)
    dg = certified_l2_bound(G)
    return G, dg, certified_l2_bound(G, multipliers="full-block-pairs", dg_bound=dg)


def test_groups_are_the_pairs_of_neighbours():
    assert piece_groups(0) == () and piece_groups(1) == ((0,),)
    assert piece_groups(4) == ((0, 1), (1, 2), (2, 3))


def test_two_parameters_pairs_is_the_full_class():
    G = mass_spring_damper(n_masses=3, n_rho=2)
    dg = certified_l2_bound(G)
    full = certified_l2_bound(G, multipliers="full-block", dg_bound=dg)
    pairs = certified_l2_bound(G, multipliers="full-block-pairs", dg_bound=dg)
    assert len(pairs.certificate.pieces) == 1  # one piece on both parameters: the full-block SDP again
    assert pairs.gamma == pytest.approx(full.gamma, rel=1e-4)


def test_pairs_lies_between_banded_and_diagonal(chain3):
    G, dg, pairs = chain3
    banded, diag = (certified_l2_bound(G, multipliers=m, dg_bound=dg) for m in ("full-block-banded", "full-block-diagonal"))
    assert banded.gamma <= pairs.gamma * (1 + 1e-6) <= diag.gamma * (1 + 2e-6) <= dg.gamma * (1 + 3e-6)
    assert pairs.gamma >= frozen_hinf_grid(G, points_per_parameter=7).max * (1 - 1e-6)


def test_pieces_hold_in_numpy_and_sum_to_the_multiplier(chain3):
    G, _, pairs = chain3
    c, msys = pairs.certificate, G.merged()
    assert isinstance(c, FullBlockCertificate) and c.coupling == "pairs" and [p.parameters for p in c.pieces] == [(0, 1), (1, 2)]
    Q, S, R = pieces_sum(c.pieces, c.block_sizes)
    for summed, whole in ((Q, c.Q), (S, c.S), (R, c.R)):  # mapped back from the balanced coordinates: rounding only
        np.testing.assert_allclose(summed, whole, rtol=0, atol=1e-12 * np.linalg.norm(c.Pi(), 2))
    sizes = [b.size for b in msys.blocks]
    for p in c.pieces:
        ps = [sizes[j] for j in p.parameters]
        lo = np.cumsum([0] + ps)
        for a in range(len(ps)):
            assert np.linalg.eigvalsh(p.Q[lo[a]:lo[a + 1], lo[a]:lo[a + 1]])[-1] <= 0
        for v in box_vertices(len(ps)):
            Dl = np.diag(np.repeat(v, ps))
            assert np.linalg.eigvalsh(Dl @ p.Q @ Dl + Dl @ p.S + p.S.T @ Dl + p.R)[0] >= 0
    # the sum is admissible on the whole box too (every vertex of the three parameters)
    for v in box_vertices(3):
        Dl = np.diag(np.repeat(v, sizes))
        assert np.linalg.eigvalsh(Dl @ c.Q @ Dl + Dl @ c.S + c.S.T @ Dl + c.R)[0] >= -1e-9 * np.linalg.norm(c.Pi(), 2)
    assert full_block_bound_from_certificate(G, c).gamma <= pairs.gamma * (1 + 1e-6)


def _with_piece(c: FullBlockCertificate, i: int, *, resum: bool = True, **changes) -> FullBlockCertificate:
    pieces = list(c.pieces)
    pieces[i] = dataclasses.replace(pieces[i], **changes)
    if not resum:
        return dataclasses.replace(c, pieces=tuple(pieces))
    Q, S, R = pieces_sum(tuple(pieces), c.block_sizes)
    return dataclasses.replace(c, pieces=tuple(pieces), Q=Q, S=S, R=R)


def test_corrupted_pieces_fail(chain3):
    G, _, pairs = chain3
    c = pairs.certificate
    p0 = c.pieces[0]
    r0 = G.merged().blocks[0].size
    Qflip = p0.Q.copy()
    Qflip[:r0, :r0] = -Qflip[:r0, :r0] + np.eye(r0)
    Sbig = p0.S.copy()
    Sbig[0, -1] += 10.0 * np.linalg.norm(c.Pi(), 2)
    for bad, what in ((_with_piece(c, 0, Q=Qflip), "partial convexity fails in the piece"),
                      (_with_piece(c, 0, S=Sbig), "vertex condition of the piece"),
                      (dataclasses.replace(c, R=c.R + 1e-3 * np.eye(c.R.shape[0])), "not the sum of its pieces"),
                      (dataclasses.replace(c, pieces=()), "has no pieces"),
                      (dataclasses.replace(c, coupling="banded"), "has pieces"),
                      (_with_piece(c, 1, resum=False, parameters=(2, 1)), "not distinct block indices"),
                      (_with_piece(c, 1, resum=False, parameters=(1, 3)), "not distinct block indices"),
                      (dataclasses.replace(c, pieces=c.pieces[:1] + (MultiplierPiece((1, 2), np.zeros((2, 2)), np.zeros((2, 2)),
                                                                                      np.zeros((2, 2))),)), "matrices")):
        with pytest.raises(VerificationError, match=what):
            full_block_bound_from_certificate(G, bad)


def test_more_parameters_than_the_vertex_limit():
    # twelve parameters: 2^12 vertices are beyond the full and banded classes; the pieces need 44
    k = 12
    G = random_scalar_parameters(k, seed=3)
    dg = certified_l2_bound(G)
    pairs = certified_l2_bound(G, multipliers="full-block-pairs", dg_bound=dg)
    assert len(pairs.certificate.pieces) == k - 1
    assert frozen_hinf_grid(G, points_per_parameter=2, max_points=300).max * (1 - 1e-6) <= pairs.gamma <= dg.gamma * (1 + 1e-6)
    assert full_block_bound_from_certificate(G, pairs.certificate).gamma <= pairs.gamma * (1 + 1e-6)


def test_reduction_final_certificate_with_pairs_starts_from_the_engines_certificate():
    G = mass_spring_damper(n_masses=3, n_rho=3)
    r = FixedStructureReductor(G).reduce(2, settings=ReductionSettings(maxit=4, final_multipliers="full-block-pairs"))
    c = r.final_bound.certificate
    assert isinstance(c, FullBlockCertificate) and c.coupling == "pairs" and r.final_multipliers == "full-block-pairs"
    E = difference(G, r.reduced)
    assert r.synthesis.closed_loop.merged().equals(E.merged())  # so the engine's D/G certificate was the start
    assert r.frozen_error.max * (1 - 1e-6) <= r.final_bound.gamma <= r.bound.gamma * (1 + 1e-6)
    assert full_block_bound_from_certificate(E, c).gamma <= r.final_bound.gamma * (1 + 1e-6)


def test_shipped_ten_parameter_config_selects_the_pairs_certificate():
    from lpv_reduction_ros.core.reduction.config import load_reduction_config
    from lpv_reduction_ros.resources import config_path

    cfg = load_reduction_config(config_path("reduction_ten_parameters.yaml"))
    s = cfg.settings
    assert cfg.order == 4 and (s.structure, s.method, s.schedule, s.final_multipliers) == ("lft", "riccati", "auto",
                                                                                           "full-block-pairs")
    assert (cfg.model.spec.n_masses, cfg.model.spec.n_rho) == (10, 10)

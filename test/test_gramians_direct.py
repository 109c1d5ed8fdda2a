"""The Gramian SDPs given to Clarabel directly (engine revision 7): solver layer, Gramians, no cvxpy import."""

import subprocess
import sys

import numpy as np
import pytest

from lpv_reduction_ros.core import mass_spring_damper
from lpv_reduction_ros.core.errors import InfeasibleError, ModelValidationError, SolverError
from lpv_reduction_ros.core.reduction.balanced import _check_gramian, structured_gramians
from lpv_reduction_ros.core.reduction.gramians_riccati import resolve_gramian_method
from lpv_reduction_ros.core.solvers import GRAMIAN_SOLVERS, ConicProblem, SolverAttempt, SolverSettings, solve_conic, svec


def _two_by_two(diag_row: float) -> ConicProblem:
    """min t subject to [[t, 1], [1, t]] >= 0 (optimum 1) and [[t, 0], [0, diag_row]] >= 0."""
    s2 = np.sqrt(2.0)
    # rows of each cone: (0,0), sqrt2*(0,1), (1,1); s = b - A t
    A = np.array([[-1.0], [0.0], [-1.0], [-1.0], [0.0], [0.0]])
    b = np.array([0.0, s2 * 1.0, 0.0, 0.0, 0.0, diag_row])
    return ConicProblem(c=np.array([1.0]), A=A, b=b, psd=(2, 2))


def test_svec_is_clarabels_upper_triangle_by_columns():
    M = np.array([[1.0, 2.0, 4.0], [2.0, 3.0, 5.0], [4.0, 5.0, 6.0]])
    s2 = np.sqrt(2.0)
    np.testing.assert_allclose(svec(M), [1.0, 2.0 * s2, 3.0, 4.0 * s2, 5.0 * s2, 6.0])
    assert float(svec(M) @ svec(M)) == pytest.approx(float(np.sum(M * M)))  # an isometry


def test_solve_conic_solves_and_reports_like_solve_sdp():
    x, result = solve_conic(_two_by_two(1.0), GRAMIAN_SOLVERS, what="test")
    assert x[0] == pytest.approx(1.0, rel=1e-7)
    assert result.status == "optimal" and result.stats.solver == "clarabel"
    with pytest.raises(InfeasibleError, match="test: the problem is infeasible"):
        solve_conic(_two_by_two(-1.0), GRAMIAN_SOLVERS, what="test")
    only_scs = SolverSettings(chain=(SolverAttempt(solver="scs"),))
    with pytest.raises(SolverError, match="only Clarabel"):
        solve_conic(_two_by_two(1.0), only_scs, what="test")
    bad_option = SolverSettings(chain=(SolverAttempt(solver="clarabel", options={"no_such_option": 1}),))
    with pytest.raises(SolverError, match="clarabel: "):
        solve_conic(_two_by_two(1.0), bad_option, what="test")


def test_direct_gramians_are_the_cvxpy_sdps_optimum():
    G = mass_spring_damper(n_masses=3).merged()
    direct = structured_gramians(G, iterations=1, interface="clarabel")
    via_cvxpy = structured_gramians(G, iterations=1)
    args = (G.A, G.Bu, G.Cv, G.Dvu, G.Bw, G.Dvw)
    _check_gramian(args, direct.P, list(direct.Pd), "controllability Gramian")
    # the first pass minimises the traces: the same optimal value to the solver's tolerance
    assert np.trace(direct.P) + sum(np.trace(p) for p in direct.Pd) == pytest.approx(
        np.trace(via_cvxpy.P) + sum(np.trace(p) for p in via_cvxpy.Pd), rel=1e-5)
    assert np.trace(direct.Q) + sum(np.trace(q) for q in direct.Qd) == pytest.approx(
        np.trace(via_cvxpy.Q) + sum(np.trace(q) for q in via_cvxpy.Qd), rel=1e-5)
    with pytest.raises(ModelValidationError, match="interface"):
        structured_gramians(G, interface="mosek")


def test_auto_gramians_take_the_direct_sdp_on_the_riccati_route():
    assert resolve_gramian_method("auto", 20, direct=True) == "sdp-direct"
    assert resolve_gramian_method("auto", 20) == "sdp"
    assert resolve_gramian_method("auto", 60, direct=True) == "riccati"
    assert resolve_gramian_method("sdp", 20, direct=True) == "sdp"


def test_direct_gramians_and_frozen_grid_import_neither_cvxpy_nor_control():
    code = ("import sys\n"
            "from lpv_reduction_ros.core import mass_spring_damper\n"
            "from lpv_reduction_ros.core.analysis import frozen_hinf_grid\n"
            "from lpv_reduction_ros.core.reduction.balanced import structured_gramians\n"
            "G = mass_spring_damper(n_masses=2)\n"
            "structured_gramians(G, interface='clarabel', iterations=1)\n"
            "frozen_hinf_grid(G, points_per_parameter=3)\n"
            "print(sorted(m for m in ('cvxpy', 'control') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"

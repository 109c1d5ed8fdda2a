"""Model reduction as fixed-structure synthesis on the generalized plant ``[[G, -I], [I, 0]]``.

Closing ``G_gp`` with a reduced model ``K`` gives ``F_l(G_gp, K) = G - K``, so minimising the
certified closed-loop bound over K is minimising a certified bound of the approximation error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..analysis import FrozenNorms, L2Bound, certified_l2_bound, frozen_hinf_grid, frozen_stability, parameter_grid
from ..errors import LPVError, ModelValidationError, UnstableSystemError, VerificationError
from ..lft import Block, LFTSystem, difference
from .balanced import BalancedTruncation, balanced_truncation, structured_gramians
from .fixed_structure import METHODS, FixedStructureSynthesis, IterationRecord, SynthesisResult
from .closed_loop import system_from_theta
from .structure import Structure, block_diagonal_mask, modal, unstructured

__all__ = ["reduction_generalized_plant", "FixedStructureReductor", "ReductionResult", "STRUCTURES", "to_structure"]

STRUCTURES = ("affine", "lft", "modal")


def reduction_generalized_plant(G: LFTSystem) -> LFTSystem:
    """``G_gp = [[G, -I], [I, 0]]``: inputs ``[w_G, u, u_K]``, outputs ``[v_G, e, y_m = u]``."""
    nu, ny = G.nu, G.ny
    return LFTSystem(
        A=G.A, Bw=G.Bw, Bu=np.hstack([G.Bu, np.zeros((G.nx, ny))]),
        Cv=G.Cv, Dvw=G.Dvw, Dvu=np.hstack([G.Dvu, np.zeros((G.nw, ny))]),
        Cy=np.vstack([G.Cy, np.zeros((nu, G.nx))]), Dyw=np.vstack([G.Dyw, np.zeros((nu, G.nw))]),
        Dyu=np.block([[G.Dyu, -np.eye(ny)], [np.eye(nu), np.zeros((nu, ny))]]),
        parameters=G.parameters, blocks=G.blocks,
    )


def _refactor_affine(K: LFTSystem, q_max: int | None = None) -> LFTSystem:
    """Re-factor an affine (Dvw = 0) LFT model with the minimal number of channels per parameter."""
    if np.any(K.Dvw != 0):
        raise ModelValidationError("refactor: the model is not affine (Dvw != 0)")
    mats = {"A": [K.A], "B": [K.Bu], "C": [K.Cy], "D": [K.Dyu]}
    # physical coefficients: M(rho) = M0 + sum_j rho_j M_j with delta_j = (rho_j - c_j)/h_j
    coeffs = []
    for p in K.parameters:
        idx = [i for i, b in enumerate(K.blocks) if b.parameter == p.name]
        offs = np.cumsum([0] + [b.size for b in K.blocks])
        cols = np.concatenate([np.arange(offs[i], offs[i + 1]) for i in idx]) if idx else np.zeros(0, dtype=int)
        L = np.vstack([K.Bw[:, cols], K.Dyw[:, cols]])
        R = np.hstack([K.Cv[cols], K.Dvu[cols]])
        coeffs.append((p, L @ R / p.half_width))
    nx = K.nx
    for p, C in coeffs:
        mats["A"][0] = mats["A"][0] - p.center * C[:nx, :nx]
        mats["B"][0] = mats["B"][0] - p.center * C[:nx, nx:]
        mats["C"][0] = mats["C"][0] - p.center * C[nx:, :nx]
        mats["D"][0] = mats["D"][0] - p.center * C[nx:, nx:]
        mats["A"].append(C[:nx, :nx]); mats["B"].append(C[:nx, nx:]); mats["C"].append(C[nx:, :nx]); mats["D"].append(C[nx:, nx:])
    out = LFTSystem.from_affine(mats["A"], mats["B"], mats["C"], mats["D"], K.parameters)
    return out


def _modal_start(K: LFTSystem, structure: Structure, *, basis_delta: float = 0.0) -> LFTSystem:
    """A modal-structured start from an affine one-parameter model.

    The state basis is the real modal form of ``A(basis_delta) = A0 + basis_delta * A1``
    (normalised delta; 0 is the centre of the parameter box); in it the off-block-diagonal
    parts of ``A0`` and ``A1`` are dropped.
    """
    (p,) = K.parameters
    Kn = K.merged()
    A0 = Kn.A
    n = A0.shape[0]
    # full affine coefficient in delta: [[A1, B1], [C1, D1]] = L R
    C1 = np.vstack([Kn.Bw, Kn.Dyw]) @ np.hstack([Kn.Cv, Kn.Dvu])
    A1, B1, Cc1, D1 = C1[:n, :n], C1[:n, n:], C1[n:, :n], C1[n:, n:]
    w, V = np.linalg.eig(A0 + basis_delta * A1)
    order = np.argsort(-w.real)  # slowest modes first
    cols, used = [], set()
    for i in order:
        if i in used:
            continue
        used.add(i)
        if abs(w[i].imag) > 1e-12:
            j = min((k for k in range(n) if k not in used), key=lambda k: abs(w[k] - np.conj(w[i])))
            used.add(j)
            cols += [V[:, i].real, V[:, i].imag]
        else:
            cols.append(V[:, i].real)
    Vr = np.array(cols).T
    Vinv = np.linalg.inv(Vr)
    mask = block_diagonal_mask(n, 2)
    Am = np.where(mask, Vinv @ A0 @ Vr, 0.0)
    Bw = np.where(mask, Vinv @ A1 @ Vr, 0.0)
    Bu = Vinv @ Kn.Bu
    Cy = Kn.Cy @ Vr
    B1m = Vinv @ B1
    Dvu = np.linalg.lstsq(Bw, B1m, rcond=1e-10)[0] if np.any(Bw) else np.zeros((n, K.nu))
    Dyw = Cc1 @ Vr
    Dyu = Kn.Dyu.copy()
    q = structure.shape.q
    extra = q - n
    Bw_full = np.hstack([Bw, np.zeros((n, extra))])
    Cv_full = np.vstack([np.eye(n), np.zeros((extra, n))])
    Dvu_full = np.vstack([Dvu, np.zeros((extra, K.nu))])
    Dyw_full = np.hstack([Dyw, np.zeros((K.ny, extra))])
    if extra:
        # feedthrough channels restore the model's D1 exactly: Dyw_e Dvu_e = D1 - Dyw Dvu
        U, sv, Vt = np.linalg.svd(D1 - Dyw @ Dvu)
        k = min(extra, len(sv))
        Dyw_full[:, n:n + k] = U[:, :k] * np.sqrt(sv[:k])
        Dvu_full[n:n + k] = np.sqrt(sv[:k])[:, None] * Vt[:k]
    Kmod = LFTSystem(A=Am, Bw=Bw_full, Bu=Bu, Cv=Cv_full, Dvw=np.zeros((q, q)), Dvu=Dvu_full, Cy=Cy, Dyw=Dyw_full,
                     Dyu=Dyu, parameters=(p,), blocks=(Block(p.name, q),))
    theta = structure.project(Kmod.system_matrix())
    return system_from_theta(theta, structure.shape)


def to_structure(G: LFTSystem, order: int, structure: str, *, channels: int | None = None,
                 fixed_feedthrough: bool = False) -> Structure:
    """The :class:`Structure` of a named reduced-model structure for ``G``."""
    if structure not in STRUCTURES:
        raise ModelValidationError(f"structure: must be one of {STRUCTURES} or a Structure, got {structure!r}")
    Dfix = G.frozen_matrices([p.center for p in G.parameters])[3] if fixed_feedthrough else None
    if structure == "modal":
        if G.n_parameters != 1:
            raise ModelValidationError("structure 'modal' is implemented for one scheduling parameter")
        return modal(order, parameter=G.parameters[0], n_meas=G.nu, n_ctrl=G.ny, fixed_feedthrough=Dfix)
    default = order + min(G.nu, G.ny) if structure == "affine" else order
    k = default if channels is None else int(channels)
    used = [p for p in G.parameters if G.block_sizes_by_parameter()[p.name] > 0]
    return unstructured(order, parameters=used, channels={p.name: k for p in used}, n_meas=G.nu, n_ctrl=G.ny,
                        parameterization=structure, fixed_feedthrough=Dfix)


@dataclass(frozen=True, eq=False)
class ReductionResult:
    """A reduced model with its certified error bound and the report fields of benchmark.md."""

    reduced: LFTSystem
    bound: L2Bound
    frozen_error: FrozenNorms
    baseline: BalancedTruncation
    baseline_bound: L2Bound
    synthesis: SynthesisResult
    structure: Structure
    wall_time: float
    timings: dict = field(default_factory=dict)

    @property
    def history(self) -> tuple[IterationRecord, ...]:
        return self.synthesis.history

    def summary(self) -> dict:
        return {
            "order": self.reduced.nx, "structure": self.structure.name,
            "blocks": [{"parameter": b.parameter, "size": b.size} for b in self.reduced.blocks],
            "certified_bound": self.bound.gamma, "verification_max_eigenvalue": self.bound.max_eigenvalue,
            "verification_margin": self.bound.margin, "frozen_lower_bound": self.frozen_error.max,
            "frozen_lower_bound_at": self.frozen_error.argmax.tolist(),
            "baseline_bound": self.baseline_bound.gamma, "baseline_a_priori_bound": self.baseline.a_priori_bound,
            "method": self.synthesis.method, "n_evaluations": self.synthesis.n_evaluations, "n_sdp": self.synthesis.n_sdp,
            "wall_time": self.wall_time, "timings": dict(self.timings), "converged": self.synthesis.converged,
            "notes": list(self.synthesis.notes),
        }


class FixedStructureReductor:
    """Reductor of an LFT model by fixed-structure synthesis (the paper's method).

    Parameters
    ----------
    G : LFTSystem
        The full model (stable under arbitrarily fast parameter variation).

    Examples
    --------
    >>> from lpv_reduction_ros.core import mass_spring_damper
    >>> G = mass_spring_damper(n_masses=3)
    >>> result = FixedStructureReductor(G).reduce(2, structure="affine", maxit=50)   # doctest: +SKIP
    >>> result.bound.gamma >= result.frozen_error.max                                 # doctest: +SKIP
    True
    """

    def __init__(self, G: LFTSystem):
        if not isinstance(G, LFTSystem):
            raise ModelValidationError(f"G: expected an LFTSystem, got {type(G).__name__}")
        self.G = G.merged()
        # no finite error bound exists for an unstable model: say so before any SDP is tried
        stable, worst, where = frozen_stability(self.G, parameter_grid(self.G, points_per_parameter=5, max_points=243))
        if not stable:
            raise UnstableSystemError(f"model to reduce is unstable: frozen state matrix at rho={np.round(where, 6).tolist()} "
                                      f"has an eigenvalue with real part {worst:.3e}")
        self.plant = reduction_generalized_plant(self.G)
        self._gramians = None

    def gramians(self):
        if self._gramians is None:
            self._gramians = structured_gramians(self.G)
        return self._gramians

    def baseline(self, order: int) -> BalancedTruncation:
        return balanced_truncation(self.G, order, gramians=self.gramians())

    def reduce(self, order: int, *, structure: str | Structure = "affine", channels: int | None = None,
               fixed_feedthrough: bool = False, method: str = "barrier", tol: float = 1e-4, maxit: int = 400,
               steps: str = "auto", starts: int = 1, seed: int = 0, perturbation: float = 0.05, frozen_points: int = 41,
               progress: Callable[[IterationRecord], None] | None = None) -> ReductionResult:
        """Reduce to ``order`` states, minimising the certified bound of ``G - G_r``.

        Parameters
        ----------
        order : int
            Reduced order, ``1 <= order < G.nx``.
        structure : {"affine", "lft", "modal"} or Structure
        channels : int, optional
            Delta channels of the reduced model per parameter (default: ``order + 1`` affine,
            ``order`` lft/modal).
        method : {"barrier", "hybrid"}
        tol, maxit : optimiser stopping rules.
        steps : {"auto", "newton", "lbfgs"}
            Inner steps of the barrier method (see :meth:`FixedStructureSynthesis.optimise`).
        starts : int
            Number of starts: the structured baseline, then (for affine models) balancing
            projections of frozen models at ``starts - 1`` parameter points, then seeded random
            perturbations of the baseline (relative size ``perturbation`` on every free entry). A
            start without a certified bound is skipped. The lowest verified bound is kept.
        seed : int
            Seed of the perturbations.
        progress : callable, optional
            Receives every :class:`IterationRecord` (iteration, current bound, step).
        """
        t0 = time.perf_counter()
        G = self.G
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order < G.nx:
            raise ModelValidationError(f"order: must be an integer in 1..{G.nx - 1} (below the model's order {G.nx}), got {order!r}")
        if method not in METHODS:
            raise ModelValidationError(f"method: must be one of {METHODS}, got {method!r}")
        struct = structure if isinstance(structure, Structure) else to_structure(G, int(order), structure, channels=channels,
                                                                                   fixed_feedthrough=fixed_feedthrough)
        if struct.shape.order != order:
            raise ModelValidationError(f"structure: has order {struct.shape.order}, but order {order} was asked")
        timings = {}
        t = time.perf_counter()
        bt = self.baseline(int(order))
        timings["gramians_and_truncation"] = time.perf_counter() - t
        # The truncated model is affine; its minimal re-factorisation (at most order + min(nu, ny)
        # channels per parameter) is the same system with a smaller LMI, so certify that one.
        affine_bt = _refactor_affine(bt.reduced)
        t = time.perf_counter()
        bt_bound = certified_l2_bound(difference(G, affine_bt))
        timings["baseline_certification"] = time.perf_counter() - t
        start = self._start(affine_bt, struct)
        # when the start is exactly the baseline, its certificate is reused (one SDP less)
        start_equals_bt = start.equals(affine_bt)
        if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
            raise ModelValidationError(f"starts: must be a positive integer, got {starts!r}")
        engine = FixedStructureSynthesis(self.plant, struct)
        t = time.perf_counter()
        syn = engine.optimise(start, method=method, tol=tol, maxit=maxit, steps=steps, progress=progress,
                              initial_bound=bt_bound if start_equals_bt else None)
        start_log = [{"start": 0, "kind": "baseline", "initial_bound": syn.initial_gamma, "final_bound": syn.bound.gamma}]
        rng = np.random.default_rng(seed)
        theta0 = start.system_matrix()
        frozen_starts = self._frozen_projection_starts(int(order), struct, max(0, int(starts) - 1))
        for i in range(1, int(starts)):
            if frozen_starts:
                kind, trial = frozen_starts.pop(0)
            else:
                kind = "perturbed"
                noise = rng.standard_normal(theta0.shape) * np.abs(theta0) * perturbation
                trial = system_from_theta(struct.project(theta0 + np.where(struct.free, noise, 0.0)), struct.shape)
            try:
                cand = engine.optimise(trial, method=method, tol=tol, maxit=maxit, steps=steps, progress=progress)
            except LPVError as exc:
                start_log.append({"start": i, "kind": kind, "error": str(exc)})
                continue
            start_log.append({"start": i, "kind": kind, "initial_bound": cand.initial_gamma, "final_bound": cand.bound.gamma})
            if cand.bound.gamma < syn.bound.gamma:
                syn = cand
        timings["optimisation"] = time.perf_counter() - t
        timings["starts"] = start_log
        t = time.perf_counter()
        frozen = frozen_hinf_grid(difference(G, syn.controller), points_per_parameter=frozen_points)
        timings["frozen_grid"] = time.perf_counter() - t
        if syn.bound.gamma < frozen.max * (1 - 1e-6):
            raise VerificationError(
                f"internal consistency: certified bound {syn.bound.gamma} is below the frozen lower bound {frozen.max}")
        return ReductionResult(reduced=syn.controller, bound=syn.bound, frozen_error=frozen, baseline=bt, baseline_bound=bt_bound,
                               synthesis=syn, structure=struct, wall_time=time.perf_counter() - t0, timings=timings)

    def _frozen_projection_starts(self, order: int, struct: Structure, count: int) -> list[tuple[str, LFTSystem]]:
        """Starts from the balancing projection of frozen models at parameter points of the box.

        A projection ``(W', V)`` applied to the whole LFT keeps its affine dependence, so the
        frozen-parameter balanced truncation at ``rho*`` gives a different, cheap start (no SDP).
        Used by ``starts > 1`` before random perturbations. Only for affine models (Dvw = 0).
        """
        G = self.G
        if count == 0 or np.any(G.Dvw != 0):
            return []
        import scipy.linalg as sla

        def psd_factor(M):
            w, U = np.linalg.eigh(0.5 * (M + M.T))
            return U * np.sqrt(np.clip(w, 0.0, None))

        points = np.linspace(-1.0, 1.0, count) if count > 1 else np.array([-1.0])
        out = []
        for d in points:
            A, B, C, _ = G.frozen_matrices_normalised([d] * G.n_parameters)
            # square-root balancing; only the leading `order` directions are needed, so the
            # (numerically singular) trailing part of the Gramians does no harm
            Lp = psd_factor(sla.solve_continuous_lyapunov(A, -B @ B.T))
            Lq = psd_factor(sla.solve_continuous_lyapunov(A.T, -C.T @ C))
            U, sv, Vt = np.linalg.svd(Lq.T @ Lp)
            if sv[order - 1] <= 1e-14 * sv[0]:
                continue
            root = np.sqrt(sv[:order])
            V = Lp @ Vt[:order].T / root
            Wt = (U[:, :order].T @ Lq.T) / root[:, None]
            proj = LFTSystem(A=Wt @ G.A @ V, Bw=Wt @ G.Bw, Bu=Wt @ G.Bu, Cv=G.Cv @ V, Dvw=G.Dvw, Dvu=G.Dvu,
                             Cy=G.Cy @ V, Dyw=G.Dyw, Dyu=G.Dyu, parameters=G.parameters, blocks=G.blocks)
            label = "frozen balancing at delta=" + f"{d:+.2f}"
            out.append((label, self._start(_refactor_affine(proj), struct)))
        return out

    def _start(self, affine: LFTSystem, struct: Structure) -> LFTSystem:
        """A structured starting model from the (minimally re-factored) balanced-truncation model."""
        if struct.name.startswith("modal"):
            return _modal_start(affine, struct)
        # pad or truncate the minimal affine factorisation to the structure's channels
        sh = struct.shape
        pieces = {}
        offs = np.cumsum([0] + [b.size for b in affine.blocks])
        for i, b in enumerate(affine.blocks):
            pieces[b.parameter] = np.arange(offs[i], offs[i + 1])
        n = sh.order
        theta = np.zeros(sh.theta_shape)
        theta[:n, :n] = affine.A
        theta[:n, n + sh.q:] = affine.Bu
        theta[n + sh.q:, :n] = affine.Cy
        theta[n + sh.q:, n + sh.q:] = affine.Dyu
        off = 0
        for b in sh.blocks:
            idx = pieces.get(b.parameter, np.zeros(0, dtype=int))
            k = min(b.size, len(idx))
            sel = idx[:k]
            theta[:n, n + off:n + off + k] = affine.Bw[:, sel]
            theta[n + sh.q:, n + off:n + off + k] = affine.Dyw[:, sel]
            theta[n + off:n + off + k, :n] = affine.Cv[sel]
            theta[n + off:n + off + k, n + sh.q:] = affine.Dvu[sel]
            off += b.size
        theta = struct.project(theta)
        return system_from_theta(theta, sh)

"""LPV systems in linear fractional transformation (LFT) form.

Convention (docs/architecture.md, docs/method.md)::

    [ xdot ]   [ A   Bw   Bu  ] [ x ]
    [ v    ] = [ Cv  Dvw  Dvu ] [ w ]        w = Delta(t) v
    [ y    ]   [ Cy  Dyw  Dyu ] [ u ]

    Delta = blkdiag(delta_{p_1} I_{r_1}, ..., delta_{p_k} I_{r_k}),  delta_j in [-1, 1]

Each scheduling parameter ``rho_j`` has a physical range ``[lo_j, hi_j]``; the LFT uses the
normalised ``delta_j = (2 rho_j - hi_j - lo_j) / (hi_j - lo_j)``. A parameter may appear in several
blocks. Public evaluation functions (:meth:`LFTSystem.freeze`) take *physical* parameter values;
:meth:`LFTSystem.delta_matrix` takes normalised ones. Interconnections of LFT systems (difference,
series, lower LFT) are in :mod:`.interconnections`.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import IllPosedError, ModelValidationError

__all__ = ["Parameter", "Block", "LFTSystem"]

MATRIX_NAMES = ("A", "Bw", "Bu", "Cv", "Dvw", "Dvu", "Cy", "Dyw", "Dyu")

# Relative tolerance for "rho lies inside its range": values produced by a denormalise/normalise
# round trip must not be rejected, anything further out is (no silent clamping).
_RANGE_TOL = 1e-9


@dataclass(frozen=True)
class Parameter:
    """A scheduling parameter with its physical range ``[lo, hi]``.

    Examples
    --------
    >>> p = Parameter("rho", -1.0, 1.0)
    >>> float(p.normalise(0.5))
    0.5
    >>> q = Parameter("k", 0.0, 4.0)
    >>> float(q.normalise(3.0)), float(q.denormalise(-1.0))
    (0.5, 0.0)
    """

    name: str
    lo: float = -1.0
    hi: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ModelValidationError(f"parameter name must be a non-empty string, got {self.name!r}")
        try:
            lo, hi = float(self.lo), float(self.hi)
        except (TypeError, ValueError) as exc:
            raise ModelValidationError(
                f"parameter {self.name!r}: range bounds must be numbers, got lo={self.lo!r}, hi={self.hi!r}"
            ) from exc
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise ModelValidationError(f"parameter {self.name!r}: range [{lo}, {hi}] must be finite")
        if not lo < hi:
            raise ModelValidationError(f"parameter {self.name!r}: range needs lo < hi, got lo={lo}, hi={hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def center(self) -> float:
        return 0.5 * (self.lo + self.hi)

    @property
    def half_width(self) -> float:
        return 0.5 * (self.hi - self.lo)

    def normalise(self, rho):
        """Map physical ``rho`` in ``[lo, hi]`` to ``delta`` in ``[-1, 1]``."""
        return (np.asarray(rho, dtype=float) - self.center) / self.half_width

    def denormalise(self, delta):
        """Map normalised ``delta`` in ``[-1, 1]`` to physical ``rho``."""
        return self.center + self.half_width * np.asarray(delta, dtype=float)

    def grid(self, n: int) -> np.ndarray:
        """``n`` equally spaced physical values from ``lo`` to ``hi``."""
        return np.linspace(self.lo, self.hi, int(n))


@dataclass(frozen=True)
class Block:
    """One diagonal block ``delta_parameter * I_size`` of Delta."""

    parameter: str
    size: int

    def __post_init__(self) -> None:
        if not isinstance(self.parameter, str) or not self.parameter:
            raise ModelValidationError(f"block parameter must be a parameter name, got {self.parameter!r}")
        if isinstance(self.size, bool) or not isinstance(self.size, (int, np.integer)) or self.size < 1:
            raise ModelValidationError(
                f"block of parameter {self.parameter!r}: size must be a positive integer, got {self.size!r}"
            )
        object.__setattr__(self, "size", int(self.size))


def _as_matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelValidationError(f"matrix {name}: not numeric ({exc})") from exc
    if arr.size == 0 and 0 in shape:
        arr = arr.reshape(shape)
    if arr.ndim != 2:
        raise ModelValidationError(f"matrix {name}: expected a 2-D array of shape {shape}, got {arr.ndim}-D")
    if arr.shape != shape:
        raise ModelValidationError(f"matrix {name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelValidationError(f"matrix {name}: contains NaN or infinite entries")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class LFTSystem:
    """A continuous-time LPV system in LFT form (see module docstring).

    Parameters
    ----------
    A, Bw, Bu, Cv, Dvw, Dvu, Cy, Dyw, Dyu : array_like
        The nine matrices. Shapes follow from ``A`` (nx), ``Bw`` (q), ``Bu`` (nu), ``Cy`` (ny).
    parameters : sequence of Parameter
        Scheduling parameters (names unique), in the order expected by :meth:`freeze`.
    blocks : sequence of Block
        Diagonal blocks of Delta, in channel order; sizes add up to ``q``.

    Raises
    ------
    ModelValidationError
        On any malformed field; the message names it.
    IllPosedError
        If ``I - Dvw Delta`` is singular at a checked point of the parameter box.

    Examples
    --------
    >>> sys = LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    >>> sys.nx, sys.nw, sys.nu, sys.ny
    (1, 0, 1, 1)
    """

    A: np.ndarray
    Bw: np.ndarray
    Bu: np.ndarray
    Cv: np.ndarray
    Dvw: np.ndarray
    Dvu: np.ndarray
    Cy: np.ndarray
    Dyw: np.ndarray
    Dyu: np.ndarray
    parameters: tuple[Parameter, ...] = ()
    blocks: tuple[Block, ...] = ()
    _block_index: tuple[int, ...] = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        params = tuple(self.parameters)
        for p in params:
            if not isinstance(p, Parameter):
                raise ModelValidationError(f"parameters: expected Parameter objects, got {type(p).__name__}")
        names = [p.name for p in params]
        if len(set(names)) != len(names):
            raise ModelValidationError(f"parameters: names must be unique, got {names}")
        blocks = tuple(self.blocks)
        for b in blocks:
            if not isinstance(b, Block):
                raise ModelValidationError(f"blocks: expected Block objects, got {type(b).__name__}")
            if b.parameter not in names:
                raise ModelValidationError(f"blocks: block refers to unknown parameter {b.parameter!r} (known: {names})")
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "blocks", blocks)

        A = np.asarray(self.A, dtype=float) if not isinstance(self.A, np.ndarray) else self.A
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ModelValidationError(f"matrix A: must be square, got shape {np.shape(A)}")
        nx = A.shape[0]
        q = sum(b.size for b in blocks)
        nu = np.shape(self.Bu)[1] if np.ndim(self.Bu) == 2 else -1
        ny = np.shape(self.Cy)[0] if np.ndim(self.Cy) == 2 else -1
        if nu < 0:
            raise ModelValidationError(f"matrix Bu: expected a 2-D array with {nx} rows, got {np.ndim(self.Bu)}-D")
        if ny < 0:
            raise ModelValidationError(f"matrix Cy: expected a 2-D array with {nx} columns, got {np.ndim(self.Cy)}-D")
        shapes = {
            "A": (nx, nx), "Bw": (nx, q), "Bu": (nx, nu),
            "Cv": (q, nx), "Dvw": (q, q), "Dvu": (q, nu),
            "Cy": (ny, nx), "Dyw": (ny, q), "Dyu": (ny, nu),
        }
        for name in MATRIX_NAMES:
            object.__setattr__(self, name, _as_matrix(name, getattr(self, name), shapes[name]))
        index = {n: i for i, n in enumerate(names)}
        object.__setattr__(self, "_block_index", tuple(index[b.parameter] for b in blocks))
        if np.any(self.Dvw != 0.0):
            self.check_well_posed()

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_lti(cls, A, B, C, D) -> "LFTSystem":
        """An LTI system (no scheduling parameters) as an LFTSystem."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        B = np.atleast_2d(np.asarray(B, dtype=float))
        C = np.atleast_2d(np.asarray(C, dtype=float))
        D = np.atleast_2d(np.asarray(D, dtype=float))
        nx = A.shape[0]
        nu = B.shape[1] if B.size else D.shape[1]
        ny = C.shape[0] if C.size else D.shape[0]
        B = B.reshape(nx, nu)
        C = C.reshape(ny, nx)
        return cls(A=A, Bw=np.zeros((nx, 0)), Bu=B, Cv=np.zeros((0, nx)), Dvw=np.zeros((0, 0)),
                   Dvu=np.zeros((0, nu)), Cy=C, Dyw=np.zeros((ny, 0)), Dyu=D)

    @classmethod
    def from_affine(cls, A: Sequence, B: Sequence, C: Sequence, D: Sequence,
                    parameters: Sequence[Parameter], *, tol: float = 1e-10) -> "LFTSystem":
        """Build an LFT from affine data ``M(rho) = M0 + sum_j rho_j M_j`` (physical rho).

        Each of ``A, B, C, D`` is a list ``[M0, M1, ..., Mk]`` with one coefficient matrix per
        parameter. The stacked coefficient ``[[A_j, B_j], [C_j, D_j]]`` of each parameter (in
        normalised coordinates) is factored by SVD; its numerical rank (singular values above
        ``tol`` times the largest coefficient norm) is the repetition of that parameter's block.
        The result has ``Dvw = 0``.
        """
        params = tuple(parameters)
        k = len(params)
        for name, coeffs in (("A", A), ("B", B), ("C", C), ("D", D)):
            if len(coeffs) != k + 1:
                raise ModelValidationError(
                    f"from_affine: {name} needs {k + 1} coefficient matrices (M0 and one per parameter), got {len(coeffs)}"
                )
        Am = [np.atleast_2d(np.asarray(m, dtype=float)) for m in A]
        Bm = [np.atleast_2d(np.asarray(m, dtype=float)) for m in B]
        Cm = [np.atleast_2d(np.asarray(m, dtype=float)) for m in C]
        Dm = [np.atleast_2d(np.asarray(m, dtype=float)) for m in D]
        nx, nu, ny = Am[0].shape[0], Bm[0].shape[1], Cm[0].shape[0]
        for name, mats, shape in (("A", Am, (nx, nx)), ("B", Bm, (nx, nu)), ("C", Cm, (ny, nx)), ("D", Dm, (ny, nu))):
            for j, m in enumerate(mats):
                if m.shape != shape:
                    raise ModelValidationError(f"from_affine: {name}[{j}] has shape {m.shape}, expected {shape}")
                if not np.all(np.isfinite(m)):
                    raise ModelValidationError(f"from_affine: {name}[{j}] contains NaN or infinite entries")
        A0, B0, C0, D0 = Am[0].copy(), Bm[0].copy(), Cm[0].copy(), Dm[0].copy()
        stacks = []
        for j, p in enumerate(params, start=1):
            A0 += p.center * Am[j]
            B0 += p.center * Bm[j]
            C0 += p.center * Cm[j]
            D0 += p.center * Dm[j]
            stacks.append(p.half_width * np.block([[Am[j], Bm[j]], [Cm[j], Dm[j]]]))
        scale = max([np.linalg.norm(s, 2) for s in stacks] + [1e-300])
        Ls, Rs, blocks = [], [], []
        for p, s in zip(params, stacks):
            if s.size == 0:
                continue
            U, sv, Vt = np.linalg.svd(s, full_matrices=False)
            r = int(np.sum(sv > tol * scale))
            if r == 0:
                continue
            root = np.sqrt(sv[:r])
            Ls.append(U[:, :r] * root)
            Rs.append(root[:, None] * Vt[:r])
            blocks.append(Block(p.name, r))
        q = sum(b.size for b in blocks)
        L = np.hstack(Ls) if Ls else np.zeros((nx + ny, 0))
        R = np.vstack(Rs) if Rs else np.zeros((0, nx + nu))
        return cls(A=A0, Bw=L[:nx], Bu=B0, Cv=R[:, :nx], Dvw=np.zeros((q, q)), Dvu=R[:, nx:],
                   Cy=C0, Dyw=L[nx:], Dyu=D0, parameters=params, blocks=tuple(blocks))

    def replace(self, **changes) -> "LFTSystem":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ sizes
    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @property
    def nw(self) -> int:
        return self.Dvw.shape[0]

    @property
    def nu(self) -> int:
        return self.Bu.shape[1]

    @property
    def ny(self) -> int:
        return self.Cy.shape[0]

    @property
    def n_parameters(self) -> int:
        return len(self.parameters)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def is_lti(self) -> bool:
        return self.nw == 0

    def matrices(self) -> dict[str, np.ndarray]:
        """The nine matrices by name."""
        return {n: getattr(self, n) for n in MATRIX_NAMES}

    def system_matrix(self) -> np.ndarray:
        """``[[A, Bw, Bu], [Cv, Dvw, Dvu], [Cy, Dyw, Dyu]]``."""
        return np.block([[self.A, self.Bw, self.Bu], [self.Cv, self.Dvw, self.Dvu], [self.Cy, self.Dyw, self.Dyu]])

    def equals(self, other: "LFTSystem", *, atol: float = 0.0) -> bool:
        """Exact (or ``atol``) equality of matrices, parameters and blocks."""
        if not isinstance(other, LFTSystem):
            return False
        if self.parameters != other.parameters or self.blocks != other.blocks:
            return False
        for n in MATRIX_NAMES:
            a, b = getattr(self, n), getattr(other, n)
            if a.shape != b.shape or not np.allclose(a, b, rtol=0.0, atol=atol):
                return False
        return True

    # ------------------------------------------------------------------ parameters
    def parameter(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise ModelValidationError(f"unknown parameter {name!r} (known: {list(self.parameter_names)})")

    def _rho_vector(self, rho) -> np.ndarray:
        if isinstance(rho, Mapping):
            missing = [n for n in self.parameter_names if n not in rho]
            extra = [n for n in rho if n not in self.parameter_names]
            if missing or extra:
                raise ModelValidationError(f"rho: missing parameters {missing}, unknown parameters {extra}")
            rho = [rho[n] for n in self.parameter_names]
        try:
            vec = np.atleast_1d(np.asarray(rho, dtype=float)).ravel()
        except (TypeError, ValueError) as exc:
            raise ModelValidationError(f"rho: values must be numbers, got {rho!r}") from exc
        if vec.size != self.n_parameters:
            raise ModelValidationError(f"rho: expected {self.n_parameters} values ({list(self.parameter_names)}), got {vec.size}")
        if not np.all(np.isfinite(vec)):
            raise ModelValidationError("rho: contains NaN or infinite values")
        return vec

    def normalise(self, rho) -> np.ndarray:
        """Physical parameter vector (or mapping name -> value) to normalised delta; range-checked."""
        vec = self._rho_vector(rho)
        delta = np.array([p.normalise(r) for p, r in zip(self.parameters, vec)], dtype=float)
        bad = np.abs(delta) > 1.0 + _RANGE_TOL
        if np.any(bad):
            j = int(np.argmax(bad))
            p = self.parameters[j]
            raise ModelValidationError(f"rho: parameter {p.name!r} = {vec[j]} is outside its range [{p.lo}, {p.hi}]")
        return np.clip(delta, -1.0, 1.0)

    def delta_matrix(self, delta) -> np.ndarray:
        """``Delta`` (q x q) for normalised parameter values ``delta`` (one per parameter)."""
        d = np.atleast_1d(np.asarray(delta, dtype=float)).ravel()
        if d.size != self.n_parameters:
            raise ModelValidationError(f"delta: expected {self.n_parameters} values, got {d.size}")
        diag = np.concatenate([np.full(b.size, d[i]) for b, i in zip(self.blocks, self._block_index)]) if self.blocks else np.zeros(0)
        return np.diag(diag)

    def delta_diagonal(self, delta) -> np.ndarray:
        """Diagonal of Delta as a vector (cheaper than :meth:`delta_matrix`)."""
        d = np.atleast_1d(np.asarray(delta, dtype=float)).ravel()
        if d.size != self.n_parameters:
            raise ModelValidationError(f"delta: expected {self.n_parameters} values, got {d.size}")
        if not self.blocks:
            return np.zeros(0)
        return np.repeat(d[list(self._block_index)], [b.size for b in self.blocks])

    # ------------------------------------------------------------------ frozen evaluation
    def frozen_matrices_normalised(self, delta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C, D)`` of ``F_u`` at normalised ``delta`` (no range check)."""
        if self.nw == 0:
            return self.A.copy(), self.Bu.copy(), self.Cy.copy(), self.Dyu.copy()
        dd = self.delta_diagonal(delta)
        M = np.eye(self.nw) - self.Dvw * dd[None, :]
        try:
            # Q = Delta (I - Dvw Delta)^{-1}  =>  Q = diag(dd) @ inv(M) ; use (I - Delta Dvw)^{-1} Delta form
            T = np.linalg.solve(M.T, np.diag(dd)).T  # Delta M^{-1}
        except np.linalg.LinAlgError as exc:
            raise IllPosedError(f"LFT is ill posed at delta={np.asarray(delta).tolist()}: I - Dvw*Delta is singular") from exc
        TC = T @ self.Cv
        TD = T @ self.Dvu
        A = self.A + self.Bw @ TC
        B = self.Bu + self.Bw @ TD
        C = self.Cy + self.Dyw @ TC
        D = self.Dyu + self.Dyw @ TD
        return A, B, C, D

    def frozen_matrices(self, rho) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C, D)`` of the LTI model at physical parameter values ``rho``."""
        return self.frozen_matrices_normalised(self.normalise(rho))

    def freeze(self, rho):
        """The LTI model at physical ``rho`` as a :class:`control.StateSpace`."""
        import control

        A, B, C, D = self.frozen_matrices(rho)
        return control.ss(A, B, C, D)

    def check_well_posed(self, *, points_per_parameter: int = 9) -> None:
        """Raise :class:`IllPosedError` if ``I - Dvw Delta`` is (near) singular on a box grid.

        This is a necessary check (vertices and a grid of the box). Sufficiency on the whole box
        follows from the certified bound: its multiplier inequality implies well-posedness.
        """
        if self.nw == 0 or not np.any(self.Dvw != 0.0):
            return
        k = self.n_parameters
        n = points_per_parameter if k <= 3 else 2
        axes = [np.linspace(-1.0, 1.0, n)] * k
        points = itertools.product(*axes) if n ** k <= 4096 else (np.random.default_rng(0).choice([-1.0, 1.0], k) for _ in range(4096))
        eye = np.eye(self.nw)
        for d in points:
            M = eye - self.Dvw * self.delta_diagonal(d)[None, :]
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= 1e-10 * max(1.0, s[0]):
                raise IllPosedError(
                    f"LFT is ill posed: I - Dvw*Delta is singular at delta={np.round(np.asarray(d, dtype=float), 6).tolist()} "
                    f"(smallest singular value {s[-1]:.3e})"
                )

    # ------------------------------------------------------------------ structure manipulation
    def merged(self) -> "LFTSystem":
        """Equivalent LFT with one repeated block per parameter (parameter order), channels permuted."""
        order = []
        blocks = []
        offsets = np.cumsum([0] + [b.size for b in self.blocks])
        for j, p in enumerate(self.parameters):
            idx = [i for i, bi in enumerate(self._block_index) if bi == j]
            if not idx:
                continue
            size = 0
            for i in idx:
                order.extend(range(offsets[i], offsets[i + 1]))
                size += self.blocks[i].size
            blocks.append(Block(p.name, size))
        perm = np.array(order, dtype=int)
        return self.permute_channels(perm, tuple(blocks))

    def permute_channels(self, perm: np.ndarray, blocks: tuple[Block, ...]) -> "LFTSystem":
        """Reorder the delta channels: new channel ``i`` is old channel ``perm[i]``."""
        perm = np.asarray(perm, dtype=int)
        return LFTSystem(
            A=self.A, Bw=self.Bw[:, perm], Bu=self.Bu, Cv=self.Cv[perm, :], Dvw=self.Dvw[np.ix_(perm, perm)],
            Dvu=self.Dvu[perm, :], Cy=self.Cy, Dyw=self.Dyw[:, perm], Dyu=self.Dyu,
            parameters=self.parameters, blocks=blocks,
        )

    def change_coordinates(self, T: np.ndarray, S: np.ndarray) -> "LFTSystem":
        """The same system in the coordinates ``x = T x~`` and ``(v~, w~) = (S v, S w)``.

        ``S`` must commute with every ``Delta`` (for repeated scalar blocks: block diagonal, one
        block per entry of ``blocks``); the input-output map is then unchanged.
        """
        T = np.asarray(T, dtype=float)
        S = np.asarray(S, dtype=float)
        if T.shape != (self.nx, self.nx) or S.shape != (self.nw, self.nw):
            raise ModelValidationError(f"change_coordinates: T must be {self.nx}x{self.nx} and S {self.nw}x{self.nw}, "
                                       f"got {T.shape} and {S.shape}")
        Ti = np.linalg.inv(T)
        Si = np.linalg.inv(S) if self.nw else S
        return self.replace(A=Ti @ self.A @ T, Bw=Ti @ self.Bw @ Si, Bu=Ti @ self.Bu, Cv=S @ self.Cv @ T,
                            Dvw=S @ self.Dvw @ Si, Dvu=S @ self.Dvu, Cy=self.Cy @ T, Dyw=self.Dyw @ Si)

    def with_parameters(self, parameters: Sequence[Parameter]) -> "LFTSystem":
        """Same system over a larger parameter list (a superset with equal ranges), e.g. for interconnection."""
        params = tuple(parameters)
        own = {p.name: p for p in self.parameters}
        names = {p.name for p in params}
        for name, p in own.items():
            if name not in names:
                raise ModelValidationError(f"with_parameters: parameter {name!r} is missing from the new list")
        for p in params:
            if p.name in own and own[p.name] != p:
                raise ModelValidationError(
                    f"parameter {p.name!r} has range [{own[p.name].lo}, {own[p.name].hi}] in one system and [{p.lo}, {p.hi}] in the other"
                )
        return dataclasses.replace(self, parameters=params)

    def block_sizes_by_parameter(self) -> dict[str, int]:
        """Total number of delta channels of each parameter."""
        out = {p.name: 0 for p in self.parameters}
        for b in self.blocks:
            out[b.parameter] += b.size
        return out

"""Structures of a fixed-structure LFT model or controller: free/fixed masks on its nine matrices.

A :class:`Structure` holds, for each of the nine matrices of K, a boolean mask of free entries and
the values of the fixed ones. It acts on the controller system matrix ``Theta`` (see
:mod:`.closed_loop`). Factories build the structures of the paper and the project:

- :func:`unstructured`: every entry free; ``parameterization="affine"`` fixes ``Dvw_K = 0`` (K is
  affine in delta), ``"lft"`` leaves it free (rational dependence); ``fixed_feedthrough`` fixes
  ``Dyu_K`` to a value and ``Dyw_K = 0`` so that ``D_K(delta)`` equals it for every delta.
- :func:`modal`: ``A_K(delta) = A0 + delta * Bw_K`` with ``Cv_K = I`` and ``Dvw_K = 0`` fixed and
  ``A0``, ``Bw_K`` block diagonal with 2x2 blocks (1x1 for a last odd state): the state matrix is
  block diagonal for every delta in the box.
- :func:`structure_from_mapping`: any masks and values given in a YAML/JSON mapping.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, ModelValidationError
from ..lft import MATRIX_NAMES, Block, Parameter
from .closed_loop import ControllerShape

__all__ = ["Structure", "unstructured", "modal", "structure_from_mapping", "block_diagonal_mask"]


def _slices(shape: ControllerShape) -> dict[str, tuple[slice, slice]]:
    n, q = shape.order, shape.q
    r = (slice(0, n), slice(n, n + q), slice(n + q, n + q + shape.n_ctrl))
    c = (slice(0, n), slice(n, n + q), slice(n + q, n + q + shape.n_meas))
    names = [["A", "Bw", "Bu"], ["Cv", "Dvw", "Dvu"], ["Cy", "Dyw", "Dyu"]]
    return {names[i][j]: (r[i], c[j]) for i in range(3) for j in range(3)}


@dataclass(frozen=True, eq=False)
class Structure:
    """Free-entry mask and fixed values of the controller system matrix ``Theta``."""

    shape: ControllerShape
    free: np.ndarray     # bool, theta_shape
    values: np.ndarray   # float, theta_shape (used where not free)
    name: str = "custom"
    kind: str = "custom"  # the registry entry it was made by (core.reduction.registry.STRUCTURES)

    def __post_init__(self) -> None:
        free = np.asarray(self.free, dtype=bool)
        values = np.asarray(self.values, dtype=float)
        if free.shape != self.shape.theta_shape or values.shape != self.shape.theta_shape:
            raise ModelValidationError(f"structure: masks must have shape {self.shape.theta_shape}")
        if not np.all(np.isfinite(values)):
            raise ModelValidationError("structure: fixed values contain NaN or infinite entries")
        if not free.any():
            raise ModelValidationError("structure: no free entries (nothing to optimise)")
        free.setflags(write=False)
        values = values.copy()
        values[free] = 0.0
        values.setflags(write=False)
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "values", values)

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    def theta(self, free_values: np.ndarray) -> np.ndarray:
        """``Theta`` from the vector of free entries (row-major order of the mask)."""
        out = self.values.copy()
        out[self.free] = free_values
        return out

    def free_values(self, theta: np.ndarray) -> np.ndarray:
        return np.asarray(theta, dtype=float)[self.free]

    def project(self, theta: np.ndarray) -> np.ndarray:
        """Force the fixed entries of ``theta`` to their values."""
        out = np.array(theta, dtype=float)
        out[~self.free] = self.values[~self.free]
        return out

    def violation(self, theta: np.ndarray) -> float:
        """Largest deviation of ``theta``'s fixed entries from their values (0 when respected)."""
        d = np.abs(np.asarray(theta, dtype=float) - self.values)[~self.free]
        return float(d.max()) if d.size else 0.0

    def matrix_mask(self, name: str) -> np.ndarray:
        rs, cs = _slices(self.shape)[name]
        return self.free[rs, cs]

    def to_dict(self) -> dict:
        out = {"name": self.name, "kind": self.kind, "order": self.shape.order,
               "blocks": [{"parameter": b.parameter, "size": b.size} for b in self.shape.blocks]}
        sl = _slices(self.shape)
        out["free"] = {k: self.free[sl[k]].astype(int).tolist() for k in MATRIX_NAMES}
        out["fixed_values"] = {k: self.values[sl[k]].tolist() for k in MATRIX_NAMES}
        return out


def _shape(order: int, parameters, blocks, n_meas: int, n_ctrl: int) -> ControllerShape:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ModelValidationError(f"order: must be a positive integer, got {order!r}")
    return ControllerShape(order=int(order), n_meas=n_meas, n_ctrl=n_ctrl, parameters=tuple(parameters), blocks=tuple(blocks))


def block_diagonal_mask(n: int, block: int = 2) -> np.ndarray:
    """Boolean n x n mask of a block-diagonal matrix with ``block`` x ``block`` blocks (last may be smaller)."""
    m = np.zeros((n, n), dtype=bool)
    for s in range(0, n, block):
        m[s:s + block, s:s + block] = True
    return m


def unstructured(order: int, *, parameters, channels: Mapping[str, int], n_meas: int = 1, n_ctrl: int = 1,
                 parameterization: str = "affine", fixed_feedthrough: np.ndarray | None = None) -> Structure:
    """Every entry free (``parameterization="lft"``) or all but ``Dvw_K = 0`` (``"affine"``)."""
    if parameterization not in ("affine", "lft"):
        raise ModelValidationError(f"parameterization: must be 'affine' or 'lft', got {parameterization!r}")
    blocks = [Block(name, int(k)) for name, k in channels.items() if int(k) > 0]
    shape = _shape(order, parameters, blocks, n_meas, n_ctrl)
    free = np.ones(shape.theta_shape, dtype=bool)
    values = np.zeros(shape.theta_shape)
    sl = _slices(shape)
    if parameterization == "affine":
        free[sl["Dvw"]] = False
    if fixed_feedthrough is not None:
        Dk = np.atleast_2d(np.asarray(fixed_feedthrough, dtype=float))
        if Dk.shape != (n_ctrl, n_meas):
            raise ModelValidationError(f"fixed_feedthrough: expected shape {(n_ctrl, n_meas)}, got {Dk.shape}")
        free[sl["Dyu"]] = False
        values[sl["Dyu"]] = Dk
        free[sl["Dyw"]] = False
    name = f"{parameterization}" + ("+fixed_D" if fixed_feedthrough is not None else "")
    return Structure(shape=shape, free=free, values=values, name=name, kind=parameterization)


def modal(order: int, *, parameter: Parameter, n_meas: int = 1, n_ctrl: int = 1,
          fixed_feedthrough: np.ndarray | None = None, feedthrough_channels: bool = False) -> Structure:
    """2x2 block-diagonal ``A_K(delta)`` for every delta (one scheduling parameter).

    The first ``order`` channels carry the state dependence: ``Cv = I`` and ``Dvw = 0`` fixed,
    ``A0`` and ``Bw`` block diagonal, so ``A_K(delta) = A0 + delta Bw`` is block diagonal for every
    delta. With those channels alone ``D_K(delta)`` is tied to the other matrices
    (``D1 = Dyw Dvu``); ``feedthrough_channels`` adds ``min(n_meas, n_ctrl)`` channels that enter
    only the feedthrough (their ``Bw`` columns and ``Cv`` rows are fixed to zero), so that ``B_K``,
    ``C_K`` and ``D_K`` are free affine functions of delta. Off by default: on the benchmark that
    start (the baseline's exact ``D1``) ended at a clearly larger bound than without them.
    """
    extra = min(n_meas, n_ctrl) if feedthrough_channels and fixed_feedthrough is None else 0
    shape = _shape(order, (parameter,), (Block(parameter.name, int(order) + extra),), n_meas, n_ctrl)
    sl = _slices(shape)
    free = np.ones(shape.theta_shape, dtype=bool)
    values = np.zeros(shape.theta_shape)
    n = int(order)
    bd = block_diagonal_mask(n, 2)
    free[sl["A"]] = bd
    bw = np.zeros((n, n + extra), dtype=bool)
    bw[:, :n] = bd
    free[sl["Bw"]] = bw
    free[sl["Cv"]] = False
    cv = np.zeros((n + extra, n))
    cv[:n] = np.eye(n)
    values[sl["Cv"]] = cv
    free[sl["Dvw"]] = False
    if fixed_feedthrough is not None:
        Dk = np.atleast_2d(np.asarray(fixed_feedthrough, dtype=float))
        free[sl["Dyu"]] = False
        values[sl["Dyu"]] = Dk
        free[sl["Dyw"]] = False
    return Structure(shape=shape, free=free, values=values, name="modal" + ("+fixed_D" if fixed_feedthrough is not None else ""),
                     kind="modal")


def structure_from_mapping(data: Mapping, *, parameters, n_meas: int = 1, n_ctrl: int = 1) -> Structure:
    """A structure from a mapping (e.g. parsed YAML)::

        order: 4
        blocks: [{parameter: rho_1, size: 4}]
        free:            # 1 = free, 0 = fixed; matrices not listed are entirely free
          A: [[1,1,0,0],[1,1,0,0],[0,0,1,1],[0,0,1,1]]
          Dvw: 0         # a scalar applies to the whole matrix
        fixed_values:    # values of fixed entries (default 0)
          Cv: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]
    """
    if not isinstance(data, Mapping):
        raise ConfigError("structure: expected a mapping")
    params = {p.name: p for p in parameters}
    try:
        order = data["order"]
    except KeyError as exc:
        raise ConfigError("structure.order: missing") from exc
    blocks_raw = data.get("blocks", [{"parameter": p.name, "size": order} for p in parameters])
    if not isinstance(blocks_raw, list):
        raise ConfigError("structure.blocks: expected a list")
    blocks = []
    for i, b in enumerate(blocks_raw):
        if not isinstance(b, Mapping) or "parameter" not in b or "size" not in b:
            raise ConfigError(f"structure.blocks[{i}]: expected {{parameter, size}}")
        if b["parameter"] not in params:
            raise ConfigError(f"structure.blocks[{i}].parameter: unknown parameter {b['parameter']!r} (known: {list(params)})")
        try:
            blocks.append(Block(b["parameter"], b["size"]))
        except ModelValidationError as exc:
            raise ConfigError(f"structure.blocks[{i}]: {exc}") from exc
    try:
        used = tuple(dict.fromkeys(params[b.parameter] for b in blocks))
        shape = _shape(order, used, blocks, n_meas, n_ctrl)
    except ModelValidationError as exc:
        raise ConfigError(f"structure: {exc}") from exc
    sl = _slices(shape)
    free = np.ones(shape.theta_shape, dtype=bool)
    values = np.zeros(shape.theta_shape)
    for key, target, conv in (("free", free, bool), ("fixed_values", values, float)):
        section = data.get(key, {}) or {}
        if not isinstance(section, Mapping):
            raise ConfigError(f"structure.{key}: expected a mapping of matrix names")
        for mname, val in section.items():
            if mname not in sl:
                raise ConfigError(f"structure.{key}.{mname}: unknown matrix (expected one of {list(MATRIX_NAMES)})")
            rs, cs = sl[mname]
            want = (rs.stop - rs.start, cs.stop - cs.start)
            arr = np.asarray(val, dtype=float) if not isinstance(val, (int, float)) else np.full(want, float(val))
            if arr.shape != want:
                raise ConfigError(f"structure.{key}.{mname}: expected shape {want}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f"structure.{key}.{mname}: non-finite entries")
            if conv is bool and not np.all(np.isin(arr, (0.0, 1.0))):
                raise ConfigError(f"structure.{key}.{mname}: mask entries must be 0 or 1")
            target[rs, cs] = arr.astype(conv)
    try:
        return Structure(shape=shape, free=free, values=values, name=str(data.get("name", "custom")))
    except ModelValidationError as exc:
        raise ConfigError(f"structure: {exc}") from exc

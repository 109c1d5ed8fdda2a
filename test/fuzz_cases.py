"""Hostile inputs for the document loader and the controller node's validator (issue 13).

Shared by test/test_fuzz.py (bounded budget, every CI run) and bench/bench_fuzz.py (a larger
budget, a committed report). Three sources of cases:

- :func:`texts`: arbitrary text and bytes (including lone surrogates, deep brackets, huge numbers);
- :func:`mutated_documents`: a valid document with random structural mutations (a field replaced
  by any JSON value, deleted, a duplicate key, deep nesting, a huge integer, a truncation), with a
  recomputed content hash half of the time so that validation beyond the hash is reached;
- :data:`ISSUE_CASES`: the hostile documents of issue 13, by name.

:func:`classify` runs one target on one case and says what happened; :func:`accepted_is_valid`
re-checks an accepted document independently of the validator ("bad data accepted").
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import scipy.linalg
from hypothesis import strategies as st

from lpv_reduction_ros.core.document import DEFAULT_LIMITS, SystemDocument, dumps_system, loads_system
from lpv_reduction_ros.core.errors import DocumentError, LPVError
from lpv_reduction_ros.core.integrity import check_integrity, with_integrity
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from lpv_reduction_ros.nodes.controller_guard import ControllerContract, scheduling_grid, validate_controller_text

RHO = Parameter("rho_1", -1.0, 1.0)
CONTRACT = ControllerContract(parameter_names=("rho_1",), scheduling_ranges=((-1.0, 1.0),), sample_time=0.01)
SURROGATES = ["\ud800", "\udbff", "\udc00", "\udfff"]


def _pid(kp=1.0, ki=0.5, kd=1.0, tau=0.1, kp_rho=0.2) -> LFTSystem:
    A = [np.array([[0.0, 0.0], [0.0, -1.0 / tau]]), np.zeros((2, 2))]
    B = [np.array([[1.0], [1.0 / tau]]), np.zeros((2, 1))]
    C = [np.array([[ki, -kd / tau]]), np.zeros((1, 2))]
    D = [np.array([[kp + kd / tau]]), np.array([[kp_rho]])]
    return LFTSystem.from_affine(A, B, C, D, [RHO])


def base_documents() -> dict[str, str]:
    """Valid documents the mutations start from."""
    lti = LFTSystem.from_lti([[-1.0, 0.5], [0.0, -2.0]], [[1.0], [0.5]], [[1.0, 0.0]], [[0.1]]).replace(parameters=(RHO,))
    return {
        "controller_pid": dumps_system(_pid(), kind="controller", name="pid", provenance={"p": [1, {"q": None}]}),
        "controller_lti": dumps_system(lti, kind="controller", name="lti"),
        "plant_benchmark": dumps_system(mass_spring_damper(n_masses=3, n_rho=2), kind="plant", name="G3",
                                        provenance={"producer": "fuzz"}),
    }


BASES = base_documents()
CONTROLLER_BASES = {k: v for k, v in BASES.items() if k.startswith("controller")}

json_scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-(10 ** 6), max_value=10 ** 6),
    st.sampled_from([0, -1, 1, 2 ** 63, -(2 ** 63), 10 ** 30, 10 ** 400, 10 ** 12, 1001, 65, 17]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([5e-324, 1e300, -1e300, 1.7976931348623157e308, 1e12, 1e13, -0.0]),
    st.text(max_size=12),
    st.sampled_from(SURROGATES + ["", "controller", "plant", "rho_1", "lpv-lft-system", "x" * 300]),
)
json_values = st.recursive(json_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=5)), max_leaves=20)


def texts():
    """Arbitrary text and bytes."""
    return st.one_of(
        st.text(max_size=200),
        st.binary(max_size=200),
        st.builds(lambda n, c: c * n, st.integers(0, 3000), st.sampled_from(["[", "{\"a\":", "[[", "\"\\ud800\""])),
        st.builds(lambda v: json.dumps(v, allow_nan=True), json_values),
    )


def _paths(value, prefix=()):
    """Every path into a JSON value (dict keys / list indices)."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value[:4]):  # a few rows/entries are enough
            yield from _paths(v, prefix + (i,))


def _parent(doc, path):
    target = doc
    for key in path[:-1]:
        target = target[key]
    return target


@st.composite
def mutated_documents(draw, bases=None):
    """(base name, text) of a valid document with 1-3 random mutations."""
    bases = bases or BASES
    name = draw(st.sampled_from(sorted(bases)))
    doc = json.loads(bases[name])
    raw_ops = []
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if p]
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["replace", "replace", "delete", "deep", "huge_int", "number", "duplicate",
                                   "truncate", "surrogate", "grow_dimension"]))
        parent = _parent(doc, path)
        key = path[-1]
        if op == "replace":
            parent[key] = draw(json_values)
        elif op == "delete":
            del parent[key]
        elif op == "deep":
            parent[key] = "@@DEEP@@"
            raw_ops.append(("deep", draw(st.integers(20, 2000))))
        elif op == "huge_int":
            parent[key] = "@@HUGE@@"
            raw_ops.append(("huge", draw(st.integers(19, 5000))))
        elif op == "number":
            parent[key] = draw(st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10 ** 20, 10 ** 20))
        elif op == "duplicate" and isinstance(parent, dict):
            raw_ops.append(("duplicate", key, draw(json_scalars)))
        elif op == "truncate":
            raw_ops.append(("truncate", draw(st.floats(0.0, 1.0))))
        elif op == "surrogate":
            parent[key] = draw(st.sampled_from(SURROGATES)) + "x"
        elif op == "grow_dimension":
            dims = doc.get("dimensions")
            if isinstance(dims, dict) and dims:
                dim = draw(st.sampled_from(sorted(dims)))
                dims[dim] = draw(st.sampled_from([0, 1, 2, 3, 1000, 1001, 10 ** 6, 10 ** 12, -1]))
    if isinstance(doc, dict) and draw(st.booleans()):
        try:
            doc = with_integrity(doc)  # a matching hash: the checks beyond it are reached
        except ValueError:  # NaN/Infinity cannot be hashed canonically: leave the old hash
            pass
    text = json.dumps(doc, allow_nan=True)
    for raw in raw_ops:
        if raw[0] == "deep":
            text = text.replace('"@@DEEP@@"', "[" * raw[1] + "]" * raw[1], 1)
        elif raw[0] == "huge":
            text = text.replace('"@@HUGE@@"', "9" * raw[1], 1)
        elif raw[0] == "duplicate":
            needle = json.dumps(raw[1]) + ":"
            at = text.find(needle)
            if at >= 0:
                text = text[:at] + needle + json.dumps(raw[2], allow_nan=True) + ", " + text[at:]
        elif raw[0] == "truncate":
            text = text[:int(len(text) * raw[1])]
    return name, text


@functools.lru_cache(maxsize=1)
def issue_cases() -> dict[str, str]:
    """The hostile documents of issue 13 (defects 1, 3, 4, 10, 11, 13), as controller documents."""
    good = json.loads(BASES["controller_pid"])
    good.pop("integrity")
    m = good["matrices"]

    def doc(**changes):
        return json.dumps(with_integrity({**good, **changes}))

    big = 1_000_000
    million = json.dumps(dict(good, dimensions=dict(good["dimensions"], nx=big))).replace(
        json.dumps(m["A"]), "[" + ",".join(["[]"] * big) + "]", 1)
    tiny = {"format": "lpv-lft-system", "version": 1, "kind": "plant", "parameters": [], "blocks": [],
            "dimensions": {"nx": 0, "nw": 0, "nu": 10 ** 12, "ny": 1}, "matrices": {k: [] for k in m}}
    unstable = LFTSystem.from_lti(np.diag([5.0, 3.0]), [[1.0], [1.0]], [[1.0, 1.0]], [[0.0]]).replace(parameters=(RHO,))
    return {
        "provenance nested 1000 deep": doc(provenance={"p": "@@"}).replace('"@@"', "[" * 1000 + "]" * 1000),
        "400-digit integer in a matrix": json.dumps(good).replace(json.dumps(m["Dyu"]), "[[" + "4" * 400 + "]]", 1),
        "400-digit integer in a range": doc(parameters=[{"name": "rho_1", "lo": "@@", "hi": 1.0}]).replace(
            '"@@"', "-" + "9" * 400),
        "nx 1e6 with empty rows (4 MB)": million,
        "nu 1e12 in 300 bytes": json.dumps(tiny),
        "name with a lone surrogate": doc(name="@@").replace('"@@"', '"\\ud800"'),
        "20000 unused parameters": doc(parameters=good["parameters"] + [
            {"name": f"p{i}", "lo": 0, "hi": 1} for i in range(20_000)]),
        "lo true": doc(parameters=[{"name": "rho_1", "lo": True, "hi": 1.0}]),
        "duplicate keys": json.dumps(good).replace('"kind": "controller"', '"kind": "plant", "kind": "controller"'),
        "hi 5e-324": doc(parameters=[{"name": "rho_1", "lo": 0.0, "hi": 5e-324}]),
        "all-zero dimensions": json.dumps(dict(tiny, dimensions={"nx": 0, "nw": 0, "nu": 0, "ny": 0})),
        "range not covering the scheduling": dumps_system(
            _pid().replace(parameters=(Parameter("rho_1", 0.0, 0.5),)), kind="controller"),
        "gain 1e300": dumps_system(LFTSystem.from_lti([[-1.0]], [[1.0]], [[1e300]], [[0.0]]).replace(parameters=(RHO,)),
                                   kind="controller"),
        "unstable (eigenvalues 5 and 3)": dumps_system(unstable, kind="controller"),
        "truncated": BASES["controller_pid"][:300],
        "200 MB of white space": BASES["controller_pid"] + " " * (DEFAULT_LIMITS.max_bytes + 1),
    }


# ---------------------------------------------------------------------------------------------
# Targets and verdicts

def load_target(text):
    return loads_system(text)


def controller_target(text):
    return validate_controller_text(text, CONTRACT)


TARGETS = {"document loader": load_target, "controller validator": controller_target}


def classify(target, text) -> tuple[str, object]:
    """``("accepted", result)``, ``("typed", DocumentError)`` or ``("untyped", exception)``."""
    try:
        return "accepted", target(text)
    except DocumentError as exc:
        return "typed", exc
    except Exception as exc:  # noqa: BLE001 - exactly what the fuzzing looks for
        return "untyped", exc


def _raw(text):
    """The text parsed permissively (duplicate keys kept as lists of pairs), or None."""
    if isinstance(text, (bytes, bytearray)):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            return None
    try:
        return json.loads(text, object_pairs_hook=lambda pairs: pairs)
    except (ValueError, RecursionError):
        return None


def _has_duplicate_keys(value) -> bool:
    if isinstance(value, list) and value and all(isinstance(p, tuple) and len(p) == 2 for p in value):
        keys = [k for k, _ in value]
        return len(keys) != len(set(keys)) or any(_has_duplicate_keys(v) for _, v in value)
    if isinstance(value, list):
        return any(_has_duplicate_keys(v) for v in value)
    return False


def accepted_is_valid(target_name: str, text, result) -> str:
    """Empty if an accepted document satisfies every rule of the format (checked here without the
    validator's code), else the rule it breaks."""
    doc: SystemDocument = result if isinstance(result, SystemDocument) else result.document
    s = doc.system
    lim = DEFAULT_LIMITS
    if _has_duplicate_keys(_raw(text)):
        return "duplicate keys accepted"
    if not (s.nx <= lim.max_states and s.nw <= lim.max_channels and 1 <= s.nu <= lim.max_signals
            and 1 <= s.ny <= lim.max_signals and s.n_parameters <= lim.max_parameters):
        return f"dimensions beyond the limits: {s.nx, s.nw, s.nu, s.ny, s.n_parameters}"
    for name in ("A", "Bw", "Bu", "Cv", "Dvw", "Dvu", "Cy", "Dyw", "Dyu"):
        if not np.all(np.isfinite(getattr(s, name))):
            return f"non-finite {name}"
    for p in s.parameters:
        if isinstance(p.lo, bool) or not (math.isfinite(p.lo) and math.isfinite(p.hi) and p.lo < p.hi):
            return f"bad range {p}"
    for label in [doc.name, doc.kind, *s.parameter_names, *doc.input_names, *doc.output_names]:
        try:
            label.encode("utf-8")
        except UnicodeEncodeError:
            return "invalid Unicode text accepted"
    raw = json.loads(text) if isinstance(text, str) else json.loads(text.decode("utf-8"))
    for p in raw.get("parameters", []):
        if isinstance(p.get("lo"), bool) or isinstance(p.get("hi"), bool):
            return "boolean accepted as a number"
    if "integrity" in raw:
        try:
            check_integrity(raw)
        except LPVError:
            return "content hash mismatch accepted"
    back = loads_system(doc.dumps())
    for name in ("A", "Bu", "Cy", "Dyu"):
        if not np.array_equal(getattr(back.system, name), getattr(s, name)):
            return "round trip changed the system"
    if target_name == "controller validator":
        if doc.kind != "controller" or s.nu != 1 or s.ny != 1 or s.parameter_names != ("rho_1",):
            return "controller incompatible with the loop accepted"
        if "integrity" not in raw:
            return "controller without content hash accepted"
        for p in s.parameters:
            if p.lo > -1.0 or p.hi < 1.0:
                return "controller range not covering the scheduling range accepted"
        if s.nx > CONTRACT.max_states or max((float(np.max(np.abs(getattr(s, n)))) if getattr(s, n).size else 0.0)
                                             for n in ("A", "Bw", "Bu", "Cv", "Dvw", "Dvu", "Cy", "Dyw", "Dyu")) > 1e12:
            return "controller beyond the controller limits accepted"
        for rho in scheduling_grid(CONTRACT.scheduling_ranges):
            A, B, _, _ = s.frozen_matrices(rho)
            n = A.shape[0]
            if n:
                M = np.zeros((n + B.shape[1], n + B.shape[1]))
                M[:n, :n], M[:n, n:] = A * 0.01, B * 0.01
                Ad = scipy.linalg.expm(M)[:n, :n]
                if np.max(np.abs(np.linalg.eigvals(Ad))) > 1.0 + 1e-6:
                    return f"unstable controller accepted (rho={rho.tolist()})"
    return ""


ISSUE_CASES_NAMES = sorted(issue_cases())

"""Hostile configuration files for the config loaders (issue 13): reduction, synthesis, demo, node parameters.

Shared by test/test_fuzz.py (bounded budget) and bench/bench_fuzz.py (the committed report). Two
sources of cases per target: arbitrary text and bytes, and a bundled config with random mutations
(a value replaced by any YAML value, deleted, an unknown key, a duplicate key, an alias, deep
nesting, a huge integer, NaN or infinity, a truncation). :func:`classify_config` runs one loader
on one text (written to a file, as the tools read them); :func:`accepted_config_is_valid`
re-checks an accepted config without the loaders' code ("bad data accepted").
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path
from types import SimpleNamespace

import yaml
from hypothesis import strategies as st

from lpv_reduction_ros.core.errors import LPVError

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"
BASES = {
    "reduction config": (CONFIG / "quick" / "reduction_affine.yaml").read_text(),
    "synthesis config": (CONFIG / "synthesis.yaml").read_text(),
    "demo config": (CONFIG / "demo.yaml").read_text(),
    "node parameter file": (CONFIG / "quick" / "reduced.yaml").read_text() + (CONFIG / "plant.yaml").read_text(),
}

yaml_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10 ** 6, 10 ** 6),
    st.sampled_from([0, -1, 1, 2, 2 ** 63, 10 ** 400, 10 ** 8, 100_000, 2001, 10 ** 12]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([5e-324, 1e300, -0.0, 1e-3, 0.5]),
    st.text(max_size=12),
    st.sampled_from(["", "../../x", "/tmp/x", "full", "affine", "barrier", "inf", ".inf", "rho_1", "x" * 5000,
                     "\ud800", "quick/full.yaml", "plant.yaml", "2001-01-01"]),
)
yaml_values = st.recursive(yaml_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=4)), max_leaves=12)


def config_texts():
    """Arbitrary text and bytes, and YAML of arbitrary values."""
    return st.one_of(
        st.text(max_size=200), st.binary(max_size=200),
        st.builds(lambda n, c: c * n, st.integers(0, 3000), st.sampled_from(["[", "{a: ", "- ", "&a [*a, ", "a: &x 1\n"])),
        st.builds(lambda v: yaml.safe_dump(v) if _dumpable(v) else "", yaml_values),
    )


def _dumpable(value) -> bool:
    try:
        yaml.safe_dump(value)
    except (yaml.YAMLError, UnicodeEncodeError):
        return False
    return True


def _paths(value, prefix=()):
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value[:4]):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated_configs(draw, target: str):
    """The text of the bundled config of ``target`` with 1-3 random mutations."""
    data = yaml.safe_load(BASES[target])
    text_ops = []
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(data) if p]
        if not paths:  # everything deleted already
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        op = draw(st.sampled_from(["replace", "replace", "replace", "delete", "unknown", "duplicate", "alias", "deep",
                                   "huge", "number", "truncate"]))
        if op == "replace":
            parent[key] = draw(yaml_values)
        elif op == "delete":
            del parent[key]
        elif op == "unknown" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["speed", "order2", "extra", "ros__parameter"]))] = draw(yaml_scalars)
        elif op == "number":
            parent[key] = draw(st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10 ** 20, 10 ** 20)
                               | st.booleans())
        elif op in ("deep", "huge", "alias"):
            parent[key] = f"@@{op.upper()}@@"
            text_ops.append((op, draw(st.integers(10, 2000))))
        elif op == "duplicate" and isinstance(parent, dict):
            text_ops.append(("duplicate", key))
        elif op == "truncate":
            text_ops.append(("truncate", draw(st.floats(0.0, 1.0))))
    if not _dumpable(data):
        return BASES[target]
    text = yaml.safe_dump(data, default_flow_style=False, allow_unicode=False)
    for op, arg in text_ops:
        if op == "deep":
            text = text.replace("'@@DEEP@@'", "[" * arg + "]" * arg, 1)
        elif op == "huge":
            text = text.replace("'@@HUGE@@'", "9" * arg, 1)
        elif op == "alias":
            text = "anchor: &a [1, 2]\n" + text.replace("'@@ALIAS@@'", "*a", 1)
        elif op == "duplicate" and isinstance(arg, str):
            at = text.find(f"\n{arg}:")
            if at >= 0:
                text = text[:at] + f"\n{arg}: 1" + text[at:]
        elif op == "truncate":
            text = text[:int(len(text) * arg)]
    return text


# ---------------------------------------------------------------------------------------------
# Targets: each reads the text as a file, exactly as the tools and nodes do

@functools.lru_cache(maxsize=1)
def _folder() -> Path:
    return Path(tempfile.mkdtemp(prefix="lpv-fuzz-config-"))


def _file(text, name: str) -> Path:
    path = _folder() / name
    path.write_bytes(text if isinstance(text, (bytes, bytearray)) else text.encode("utf-8", "surrogatepass"))
    return path


def reduction_target(text):
    from lpv_reduction_ros.core.reduction.config import load_reduction_config

    return load_reduction_config(_file(text, "reduction.yaml"))


def synthesis_target(text):
    from lpv_reduction_ros.core.sources import model_source_from_mapping
    from lpv_reduction_ros.tools import synthesise

    path = _file(text, "synthesis.yaml")
    cfg = synthesise.load_config(path)
    settings = synthesise.settings_from_config(cfg)
    source = model_source_from_mapping(cfg.get("plant") or {"benchmark": {}}, base_dir=cfg["_base_dir"], where="config plant")
    # the controller checks use the plant's order only: no plant is built here
    synthesise.check_controllers(cfg, SimpleNamespace(system=SimpleNamespace(nx=8)))
    return SimpleNamespace(cfg=cfg, settings=settings, source=source)


def demo_target(text):
    from lpv_reduction_ros.tools.demo.settings import load_demo_settings

    return load_demo_settings(_file(text, "demo.yaml"), variant="quick")


def node_parameters_target(text):
    from lpv_reduction_ros.nodes.runner import check_parameter_files
    from lpv_reduction_ros.tools.demo.settings import node_parameters

    path = _file(text, "params.yaml")
    check_parameter_files(["--ros-args", "--params-file", str(path)])
    return {node: node_parameters(path, node) for node in ("reduction_node", "controller_node", "plant_node")}


CONFIG_TARGETS = {"reduction config": reduction_target, "synthesis config": synthesis_target, "demo config": demo_target,
                  "node parameter file": node_parameters_target}


def classify_config(target, text) -> tuple[str, object]:
    """``("accepted", result)``, ``("typed", LPVError)`` or ``("untyped", exception)``."""
    try:
        return "accepted", target(text)
    except LPVError as exc:
        return "typed", exc
    except Exception as exc:  # noqa: BLE001 - exactly what the fuzzing looks for
        return "untyped", exc


class _Recording(yaml.SafeLoader):
    """A permissive loader that notes duplicate keys and aliases (independent of core.config_limits)."""

    problems: list


def _construct_mapping(loader, node, deep=False):
    keys = [loader.construct_object(k, deep=True) for k, _ in node.value]
    hashable = [k for k in keys if isinstance(k, (str, int, float, bool, type(None)))]
    if len(hashable) != len(set(hashable)):
        loader.problems.append("duplicate keys accepted")
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_Recording.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _raw(text):
    if isinstance(text, (bytes, bytearray)):
        text = bytes(text).decode("utf-8")
    loader = _Recording(text)
    loader.problems = []
    if any(isinstance(event, yaml.AliasEvent) for event in yaml.parse(text, Loader=yaml.SafeLoader)):
        loader.problems.append("alias accepted")
    try:
        return loader.get_single_data(), loader.problems
    finally:
        loader.dispose()


def _walk(value):
    stack = [value]
    while stack:
        item = stack.pop()
        yield item
        if isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)


def accepted_config_is_valid(target_name: str, text, result) -> str:
    """Empty if an accepted config keeps the rules of docs/configuration.md (checked here without the loaders)."""
    data, problems = _raw(text)
    if problems:
        return problems[0]
    for item in _walk(data):
        if isinstance(item, float) and math.isnan(item):
            return "NaN accepted"
        if isinstance(item, int) and not isinstance(item, bool) and abs(item) > 2 ** 63:
            return "huge integer accepted"
    if target_name == "reduction config":
        s, red = result.settings, data.get("reduction", {})
        for key, value in red.items():
            if isinstance(value, bool) and key != "fixed_feedthrough":
                return f"boolean accepted as reduction.{key}"
        if not (0 < s.tol < 1 and 1 <= s.maxit <= 10_000 and 2 <= s.frozen_points <= 2000 and 0 <= s.seed < 2 ** 32
                and 1 <= result.order <= 1000 and 0 <= s.perturbation <= 10 and 1 <= s.starts <= 100):
            return f"reduction settings out of range accepted: {s}"
    if target_name == "synthesis config":
        names = list(result.cfg["controllers"])
        for name in names:
            if "/" in name or name.startswith(".") or name in ("", "..") or len(name) > 100:
                return f"controller name {name!r} accepted"
        ev = result.settings[1]
        if not (2 <= len(ev.omega) <= 10_000 and all(0 < w < math.inf for w in ev.omega) and 1 <= len(ev.plot_rho) <= 101):
            return "evaluation grid out of range accepted"
        spec = getattr(result.source, "spec", None)
        if spec is not None and not 2 <= spec.n_masses <= 500:
            return "benchmark beyond the limits accepted"
    if target_name == "demo config":
        if not (2 <= result.frozen_points <= 2000 and 2 <= result.figures.omega[2] <= 10_000
                and 2 <= result.benchmark.n_masses <= 500):
            return "demo settings out of range accepted"
        if set(data["quick"]) - {"benchmark", "frozen_points", "designs", "figures", "evaluation", "ros_loops"}:
            return "unknown key accepted"
    return ""

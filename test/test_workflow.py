"""The design workflow, its one cache, the settings objects and the solver layer (public API only)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lpv_reduction_ros.core import mass_spring_damper
from lpv_reduction_ros.core.benchmark import MassSpringDamperSpec
from lpv_reduction_ros.core.cache import ResultCache
from lpv_reduction_ros.core.control_design import EvaluationSettings, SynthesisOptions, SynthesisSettings
from lpv_reduction_ros.core.control_design.weights import WeightSpec
from lpv_reduction_ros.core.design_process import DesignProcess
from lpv_reduction_ros.core.errors import CacheMissError, ConfigError, InfeasibleError, ModelValidationError, SolverError
from lpv_reduction_ros.core.reduction import STRUCTURES, FixedStructureReductor, ReductionSettings
from lpv_reduction_ros.core.reduction.config import reduction_config_from_mapping
from lpv_reduction_ros.core.scheduling import ProfileSpec
from lpv_reduction_ros.core.settings import settings_data, settings_from_mapping
from lpv_reduction_ros.core.solvers import (SYNTHESIS_SOLVERS, SolverAttempt, SolverSettings, solve_sdp)
from lpv_reduction_ros.core.sources import model_sha256, model_source, model_source_from_mapping
from lpv_reduction_ros.core.workflow import DesignWorkflow, controller_key, evaluation_key, reduction_key

# ------------------------------------------------------------------ every field changes the key
#: A valid other value for the string fields (a new string field must be listed here: the test says so).
_OTHER_STRINGS = {("ReductionSettings", "structure"): ("lft", "affine"), ("ReductionSettings", "method"): ("hybrid", "barrier"),
                  ("ReductionSettings", "steps"): ("newton", "auto"),
                  ("ReductionSettings", "schedule"): ("fixed", "adaptive"), ("ReductionSettings", "analysis"): ("sdp", "riccati"),
                  ("ReductionSettings", "gramians"): ("riccati", "sdp"), ("ReductionSettings", "final_multipliers"): ("full-block", "dg"),
                  ("ReductionSettings", "polish"): ("other", "none"), ("ReductionSettings", "starts_analysis"): ("sdp", "route"),
                  ("SynthesisOptions", "method"): ("lmi", "riccati"),
                  ("SolverAttempt", "solver"): ("scs", "clarabel"), ("SolverAttempt", "label"): ("other", "another")}


def _other(owner, name: str, value):
    """Another valid value of a settings field, or None when the value is a nested dataclass (recurse)."""
    key = (type(owner).__name__, name)
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return 10.0 if math.isinf(value) else value * 1.5
    if isinstance(value, str):
        assert key in _OTHER_STRINGS, f"add another valid value of the string field {key} to _OTHER_STRINGS"
        return next(v for v in _OTHER_STRINGS[key] if v != value)
    if value is None:
        return {("ReductionSettings", "channels"): 7, ("ReductionSettings", "multiplier_cap"): 50.0}[key]
    if isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
        return None  # a chain of attempts: each attempt's fields are varied below
    if isinstance(value, tuple):
        if value and isinstance(value[0], tuple):  # profiles (name, spec)
            return value[:-1] if len(value) > 1 else value + (("extra", ProfileSpec(kind="constant", value=0.5)),)
        return value[:-1] if len(value) > 1 else value + (value[0] * 2 if value else 1.0,)
    if isinstance(value, dict) or hasattr(value, "items"):
        return {**dict(value), "extra_option": 1}
    if dataclasses.is_dataclass(value):
        return None
    raise AssertionError(f"no other value known for field {key} of type {type(value).__name__}")


def _variants(obj, path=()):
    """``(path, changed object)`` for every leaf field of a (nested) settings dataclass."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        new = _other(obj, f.name, value)
        if new is not None:
            yield path + (f.name,), dataclasses.replace(obj, **{f.name: new})
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                for sub, changed in _variants(item, path + (f.name, i)):
                    items = list(value)
                    items[i] = changed
                    yield sub, dataclasses.replace(obj, **{f.name: tuple(items)})
        else:
            for sub, changed in _variants(value, path + (f.name,)):
                yield sub, dataclasses.replace(obj, **{f.name: changed})


def _all_variants(base, key):
    base_key = key(base).sha256
    seen = 0
    for path, changed in _variants(base):
        assert key(changed).sha256 != base_key, f"changing {'.'.join(map(str, path))} does not change the cache key"
        seen += 1
    return seen


def test_every_reduction_setting_changes_the_key():
    n = _all_variants(ReductionSettings(), lambda s: reduction_key("0" * 64, 4, s))
    assert n == len(dataclasses.fields(ReductionSettings))
    assert reduction_key("0" * 64, 4, ReductionSettings()).sha256 != reduction_key("0" * 64, 5, ReductionSettings()).sha256
    assert reduction_key("0" * 64, 4, ReductionSettings()).sha256 != reduction_key("1" * 64, 4, ReductionSettings()).sha256


def test_every_synthesis_setting_changes_the_key():
    n = _all_variants(SynthesisSettings(), lambda s: controller_key("0" * 64, s))
    # the weights' num/den, every option, and every field of every solver attempt
    assert n >= 2 * 2 + len(dataclasses.fields(SynthesisOptions)) - 1 + 3 * len(SYNTHESIS_SOLVERS.chain)
    # regression: lyapunov_bound was used but missing from the controller cache key
    s = SynthesisSettings()
    other = dataclasses.replace(s, options=dataclasses.replace(s.options, lyapunov_bound=2e4))
    assert controller_key("0" * 64, s).sha256 != controller_key("0" * 64, other).sha256


def test_every_evaluation_setting_changes_the_key():
    syn = SynthesisSettings()
    n = _all_variants(EvaluationSettings(), lambda e: evaluation_key("0" * 64, "1" * 64, syn, e))
    assert n >= len(dataclasses.fields(EvaluationSettings))


def test_settings_data_holds_every_field():
    for cls in (ReductionSettings, SynthesisOptions, EvaluationSettings, SynthesisSettings):
        assert set(settings_data(cls())) == {f.name for f in dataclasses.fields(cls)}


# ------------------------------------------------------------------ settings from YAML
def test_reduction_config_reads_every_field_and_rejects_unknown_keys():
    cfg = reduction_config_from_mapping({"model": {"benchmark": {"n_masses": 3}},
                                         "reduction": {"order": 2, "structure": "modal", "maxit": 7, "multiplier_cap": None,
                                                       "first_stage_factor": 2, "perturbation": 0.1}})
    assert cfg.order == 2 and cfg.settings.structure == "modal" and cfg.settings.maxit == 7
    assert cfg.settings.engine_options() == {"method": "auto", "tol": 1e-4, "maxit": 7, "steps": "auto",
                                             "multiplier_cap": None, "first_stage_factor": 2, "penalty": 1.0,
                                             "schedule": "auto", "final_analysis": True, "analysis": "auto",
                                             "stage_gain_tol": 3e-3}
    with pytest.raises(ConfigError, match=r"unknown keys \['maxiter'\]"):
        reduction_config_from_mapping({"reduction": {"order": 2, "maxiter": 3}})
    with pytest.raises(ConfigError, match="reduction.maxit: expected an integer"):
        reduction_config_from_mapping({"reduction": {"order": 2, "maxit": "many"}})
    with pytest.raises(ConfigError, match="structure"):
        reduction_config_from_mapping({"reduction": {"order": 2, "structure": "unstructured"}})
    assert set(STRUCTURES) == {"affine", "lft", "modal"}


def test_synthesis_settings_from_yaml():
    s = SynthesisSettings.from_mapping({"weights": {"W_S": {"gain": 2.0}, "W_KS": {"gain": 0.1}},
                                        "synthesis": {"backoff": 1.1, "lyapunov_bound": 5e3, "solvers": {
                                            "chain": [{"solver": "scs", "options": {"eps": 1e-7}}]}}})
    assert s.W_S == WeightSpec(num=(2.0,), den=(1.0,)) and s.options.backoff == 1.1 and s.options.lyapunov_bound == 5e3
    assert s.options.solvers.chain == (SolverAttempt(solver="scs", options={"eps": 1e-7}),)
    with pytest.raises(ConfigError, match="unknown keys"):
        SynthesisSettings.from_mapping({"synthesis": {"solver": "clarabel"}})
    with pytest.raises(ConfigError, match="exact integrator"):
        SynthesisSettings.from_mapping({"weights": {"W_S": {"num": [1.0], "den": [1.0, 0.0]}, "W_KS": {"gain": 0.1}}})
    e = EvaluationSettings.from_mapping({"omega": [0.1, 10.0, 5], "stability_points": 11})
    assert len(e.omega) == 5 and e.stability_points == 11
    with pytest.raises(ConfigError):
        settings_from_mapping(EvaluationSettings, {"t_final": "long"}, where="evaluation")


def test_one_model_source_resolver(tmp_path):
    from lpv_reduction_ros.core.document import save_system

    G = mass_spring_damper(n_masses=3)
    save_system(tmp_path / "G.json", G, kind="plant", name="named", provenance={"any": "thing"})
    bench = model_source_from_mapping({"benchmark": {"n_masses": 3}})
    doc = model_source_from_mapping({"file": "G.json"}, base_dir=tmp_path)
    # the model's identity is its document content, not where it came from
    assert model_sha256(bench.load()) == model_sha256(doc.load()) == model_sha256(G)
    assert model_source(model_file=str(tmp_path / "G.json")).to_dict() == {"file": str(tmp_path / "G.json")}
    assert model_source(benchmark=MassSpringDamperSpec(n_masses=3)) == bench
    with pytest.raises(ConfigError, match="exactly one of"):
        model_source_from_mapping({"benchmark": {}, "file": "x"})


def test_reduce_takes_the_settings_object_or_overrides():
    G = mass_spring_damper(n_masses=3)
    red = FixedStructureReductor(G)
    a = red.reduce(2, settings=ReductionSettings(maxit=3, frozen_points=5))
    b = red.reduce(2, maxit=3, frozen_points=5)
    assert a.reduced.equals(b.reduced) and a.bound.gamma == b.bound.gamma
    with pytest.raises(ModelValidationError, match="unknown options"):
        red.reduce(2, max_iterations=3)


# ------------------------------------------------------------------ the workflow and its cache
@pytest.fixture(scope="module")
def small():
    reduction = reduction_config_from_mapping({"model": {"benchmark": {"n_masses": 2}},
                                               "reduction": {"order": 2, "maxit": 3, "frozen_points": 5}})
    return model_source(benchmark=MassSpringDamperSpec(n_masses=2)), reduction, SynthesisSettings()


def test_second_run_hits_the_cache_with_the_same_matrices(tmp_path, small):
    source, reduction, synthesis = small
    cache = ResultCache(tmp_path / "cache")
    with DesignWorkflow(cache=cache) as wf:
        first = wf.design(source, reduction=reduction, synthesis=synthesis)
    assert not first.reduction.cached and not first.controller.cached
    lines = []
    with DesignWorkflow(cache=cache, progress=lines.append) as wf:
        second = wf.design(source, reduction=reduction, synthesis=synthesis)
    assert second.reduction.cached and second.controller.cached
    assert sum("cache hit" in line for line in lines) == 2
    assert second.controller.system.equals(first.controller.system)
    assert second.reduction.document.system.equals(first.reduction.document.system)
    assert second.bounds() == first.bounds()
    # a computation without the cache gives the same controller, matrix for matrix
    with DesignWorkflow(cache=None) as wf:
        fresh = wf.design(source, reduction=reduction, synthesis=synthesis)
    assert fresh.controller.system.equals(first.controller.system)
    # a damaged entry is never used: computed again
    (cache.entry(first.controller.key) / "key.json").write_text("{}")
    with DesignWorkflow(cache=cache) as wf:
        again = wf.design(source, reduction=reduction, synthesis=synthesis)
    assert again.reduction.cached and not again.controller.cached
    # another setting: another key, computed
    other = dataclasses.replace(reduction, settings=dataclasses.replace(reduction.settings, maxit=4))
    with DesignWorkflow(cache=cache) as wf:
        assert not wf.design(source, reduction=other, synthesis=synthesis).reduction.cached
    # cache_only reads and never computes; DesignProcess reads a cached design without its child process
    with DesignWorkflow(cache=cache, cache_only=True) as wf:
        assert wf.design(source, reduction=reduction, synthesis=synthesis).controller.system.equals(first.controller.system)
        unseen = dataclasses.replace(reduction, settings=dataclasses.replace(reduction.settings, maxit=5))
        with pytest.raises(CacheMissError, match=r"reduction: reduction \w+ is not in the cache"):
            wf.design(source, reduction=unseen, synthesis=synthesis)
    with pytest.raises(ConfigError, match="cache_only needs a cache"):
        DesignWorkflow(cache=None, cache_only=True)
    job, said = DesignProcess(cache.root, source, reduction=reduction, synthesis=synthesis), []
    assert job.run(progress=said.append).controller.system.equals(first.controller.system)
    assert job._process is None and not job.computed and sum("cache hit" in line for line in said) == 2
    # the evaluation is cached too: the second one is read back bit for bit
    cheap = EvaluationSettings(stability_points=5, omega=(0.1, 1.0), t_final=4.0, dt=0.1, sample_time=0.05,
                               profiles=(("sine", ProfileSpec(kind="sine", amplitude=0.5, period=2.0)),))
    lines.clear()
    with DesignWorkflow(cache=cache, progress=lines.append) as wf:
        ev1 = wf.evaluate(first.plant, first.controller, synthesis, cheap)
        ev2 = wf.evaluate(first.plant, first.controller, synthesis, cheap)
    assert sum("cache hit" in line for line in lines) == 1
    assert ev2.summary() == ev1.summary() and ev2.bound.gamma == ev1.bound.gamma
    for name in ("sigma_T", "sigma_K", "y_step", "u_step", "rho_plot"):
        assert np.array_equal(getattr(ev1, name), getattr(ev2, name)), name
    assert np.array_equal(ev1.time_varying[0].trace.y, ev2.time_varying[0].trace.y)


def test_reduction_reports_its_time_varying_lower_bound(tmp_path, small):
    """Issue 15 item 4: every reduction result has the time-varying lower bound of G - G_red, between the
    frozen and the certified bounds, in the summary, the provenance, result.json and the cache; 0 switches it off."""
    import json

    source, reduction, _ = small
    cache = ResultCache(tmp_path / "cache")
    with DesignWorkflow(cache=cache) as wf:
        plant = wf.plant(source)
        red = wf.reduce(plant, reduction.order, reduction.settings)
        back = wf.reduce(plant, reduction.order, reduction.settings)
    s = red.summary
    assert s["frozen_lower_bound"] <= s["time_varying_lower_bound"] <= s["certified_bound"]
    assert back.cached and back.summary["time_varying_lower_bound"] == s["time_varying_lower_bound"]
    data = json.loads((back.folder / "result.json").read_text())
    assert data["time_varying"]["lower_bound"] == s["time_varying_lower_bound"]
    assert data["time_varying"]["settings"]["max_steps"] == reduction.settings.tv_max_steps
    assert back.document.provenance["time_varying_lower_bound"] == s["time_varying_lower_bound"]
    off = dataclasses.replace(reduction.settings, tv_max_steps=0)
    with DesignWorkflow(cache=None) as wf:
        red_off = wf.reduce(plant, reduction.order, off)
        assert red_off.summary["time_varying_lower_bound"] is None
        assert json.loads((red_off.folder / "result.json").read_text())["time_varying"] == {"skipped": True}
    assert red_off.key.sha256 != red.key.sha256
    assert red_off.document.system.equals(red.document.system)  # only the report differs
    with pytest.raises(ModelValidationError, match="tv_max_steps"):
        ReductionSettings(tv_max_steps=4)


def test_time_varying_bound_above_a_certificate_is_a_verification_error():
    from lpv_reduction_ros.core.errors import VerificationError
    from lpv_reduction_ros.core.reduction.reductor import error_time_varying_bound

    G = mass_spring_damper(n_masses=2)
    result = FixedStructureReductor(G).reduce(2, settings=ReductionSettings(maxit=2, frozen_points=5))
    tv = error_time_varying_bound(G, result, max_steps=256)
    assert result.frozen_error.max <= tv.lower_bound <= result.bound.gamma
    wrong = dataclasses.replace(result.bound, gamma=0.5 * tv.lower_bound)
    with pytest.raises(VerificationError, match="time-varying lower bound"):
        error_time_varying_bound(G, dataclasses.replace(result, bound=wrong, final_bound=wrong), max_steps=256)


def test_designs_on_each_design_model(small):
    source, reduction, synthesis = small
    modal = dataclasses.replace(reduction, settings=dataclasses.replace(reduction.settings, structure="modal"))
    with DesignWorkflow(cache=None) as wf:
        for red in (None, reduction, modal):
            d = wf.design(source, reduction=red, synthesis=synthesis)
            K = d.controller.system
            assert d.controller.document.kind == "controller" and K.parameter_names == ("rho_1",)
            assert d.bounds()["synthesis"]["certified_bound_on_design_model"] > 0
            if red is not None:
                assert d.design_model.kind == "reduced_model" and d.design_model.system.nx == 2
                assert d.bounds()["reduction"]["certified_bound"] >= d.bounds()["reduction"]["frozen_lower_bound"]
        with pytest.raises(ConfigError, match="not the plant"):
            wf.design(model_source(benchmark=MassSpringDamperSpec(n_masses=3)), reduction=reduction, synthesis=synthesis)


def test_result_files_are_readable_by_the_group(tmp_path, small):
    source, reduction, synthesis = small
    cache = ResultCache(tmp_path / "cache")
    with DesignWorkflow(cache=cache) as wf:
        d = wf.design(source, reduction=reduction, synthesis=synthesis)
    folder = cache.entry(d.reduction.key)
    assert folder.stat().st_mode & 0o777 == 0o755
    assert all(f.stat().st_mode & 0o777 == 0o644 for f in folder.iterdir()), [oct(f.stat().st_mode) for f in folder.iterdir()]


# ------------------------------------------------------------------ the solver layer
def _problem():
    import cvxpy as cp

    X = cp.Variable((2, 2), symmetric=True)
    return X, cp.Problem(cp.Minimize(cp.trace(X)), [X >> np.eye(2)])


def test_solver_chain_falls_back_and_records_every_attempt():
    X, prob = _problem()
    settings = SolverSettings(chain=(SolverAttempt(solver="nosuchsolver"),
                                     SolverAttempt(solver="clarabel", options={"no_such_option": 1}, label="bad-clarabel"),
                                     SolverAttempt(solver="scs", options={"eps": 1e-9})))
    result = solve_sdp(prob, settings, what="test")
    assert result.stats.solver == "scs" and result.status == "optimal"
    assert [a.label for a in result.attempts] == ["nosuchsolver", "bad-clarabel", "scs"]
    assert result.attempts[0].status == "not installed" and result.attempts[1].status == "error"
    assert np.allclose(X.value, np.eye(2), atol=1e-5)
    with pytest.raises(SolverError, match="bad-clarabel"):
        solve_sdp(prob, SolverSettings(chain=settings.chain[:2]), what="test")


def test_solver_layer_reports_infeasibility():
    import cvxpy as cp

    x = cp.Variable()
    with pytest.raises(InfeasibleError, match="infeasible"):
        solve_sdp(cp.Problem(cp.Minimize(x), [x >= 1, x <= 0]), SYNTHESIS_SOLVERS, what="test")
    assert SYNTHESIS_SOLVERS.primary().chain == SYNTHESIS_SOLVERS.chain[:2]
    tight = SYNTHESIS_SOLVERS.with_options("clarabel", max_iter=5)
    assert all(a.options["max_iter"] == 5 for a in tight.chain if a.solver == "clarabel")


def test_lpv_reduce_after_the_workflow_hits_the_cache(tmp_path, capsys):
    """lpv-reduce on the quick reduction config after the workflow (any other entry point) reduced it."""
    from lpv_reduction_ros.core.reduction import load_reduction_config
    from lpv_reduction_ros.resources import config_path
    from lpv_reduction_ros.tools import reduce as lpv_reduce

    path = config_path("quick/reduction_affine.yaml")
    cfg = load_reduction_config(path)
    cache = ResultCache(tmp_path / "cache")
    with DesignWorkflow(cache=cache) as wf:
        stored = wf.reduce(wf.plant(cfg.model), cfg.order, cfg.settings)
    out = tmp_path / "out"
    assert lpv_reduce.main([str(path), "--out", str(out), "--cache-dir", str(cache.root), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "(cached)" in printed
    assert f"time-varying lower bound {stored.summary['time_varying_lower_bound']:.6g}" in printed
    assert stored.summary["frozen_lower_bound"] <= stored.summary["time_varying_lower_bound"] <= stored.summary["certified_bound"]
    from lpv_reduction_ros.core.document import load_system

    assert load_system(out / "reduced_model.json").system.equals(stored.document.system)
    assert (out / "error_sigma.png").is_file()
    # --no-cache computes again, to the same model
    assert lpv_reduce.main([str(path), "--out", str(tmp_path / "out2"), "--no-cache", "--quiet"]) == 0
    assert "(cached)" not in capsys.readouterr().out
    assert load_system(tmp_path / "out2" / "reduced_model.json").system.equals(stored.document.system)

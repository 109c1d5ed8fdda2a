"""Reduction node: precomputed documents, the settings-exact cache, latched publication."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

import rosproc
from lpv_reduction_ros.core.benchmark import MassSpringDamperSpec, mass_spring_damper
from lpv_reduction_ros.core.document import dumps_system, loads_system
from lpv_reduction_ros.core.errors import ConfigError
from lpv_reduction_ros.nodes.common import PlantSource
from lpv_reduction_ros.nodes.reduction_node import (DesignResult, ReductionConfig, cache_load, cache_store,
                                                   canonical_settings, load_precomputed, settings_digest)
from nodes_helpers import CONFIG, controller_text, node_module, pid_controller, receive_latched

TOPICS = ["/lpv/controller", "/lpv/design_model", "/lpv/bounds"]


def _cfg(**kw) -> ReductionConfig:
    base = ReductionConfig(plant=PlantSource(model_file="", benchmark=MassSpringDamperSpec()), design_model="reduced",
                           order=4, structure="unstructured", weights_file="", cache_dir="", controller_file="",
                           design_model_file="", bounds_file="")
    return replace(base, **kw)


@pytest.fixture(scope="module")
def result() -> DesignResult:
    G = mass_spring_damper()
    K = pid_controller(G.parameters[0], kp=1.0, ki=0.6, kd=2.0, tau=0.05, kp_rho=0.3)
    return DesignResult(controller=loads_system(controller_text(K, "reduced")),
                        design_model=loads_system(dumps_system(G, kind="reduced_model")),
                        bounds={"gamma_design": 1.25, "gamma_error": 0.03})


def test_canonical_settings_are_exact_and_content_based(tmp_path):
    a = canonical_settings(_cfg())
    assert a == canonical_settings(_cfg())
    assert json.loads(a)["plant"]["benchmark"]["n_masses"] == 10
    assert a != canonical_settings(_cfg(order=5))
    assert a != canonical_settings(_cfg(plant=PlantSource("", MassSpringDamperSpec(damping=0.7500001))))
    w1, w2 = tmp_path / "w1.yaml", tmp_path / "sub" / "w1.yaml"
    w2.parent.mkdir()
    w1.write_text("S: 1\n")
    w2.write_text("S: 1\n")
    # The same weights content in another folder gives the same settings; other content does not.
    assert canonical_settings(_cfg(weights_file=str(w1))) == canonical_settings(_cfg(weights_file=str(w2)))
    w2.write_text("S: 2\n")
    assert canonical_settings(_cfg(weights_file=str(w1))) != canonical_settings(_cfg(weights_file=str(w2)))
    # For the full model, order and structure do not matter.
    assert canonical_settings(_cfg(design_model="full", order=3)) == canonical_settings(_cfg(design_model="full"))
    with pytest.raises(ConfigError, match="weights_file"):
        canonical_settings(_cfg(weights_file=str(tmp_path / "missing.yaml")))


def test_cache_reuses_only_exactly_matching_settings(tmp_path, result):
    settings = canonical_settings(_cfg())
    assert cache_load(tmp_path, settings) is None
    folder = cache_store(tmp_path, settings, result)
    assert folder.name == settings_digest(settings)
    assert (folder / "settings.sha256").read_text().strip() == settings_digest(settings)
    hit = cache_load(tmp_path, settings)
    assert hit is not None
    assert hit.controller.system.equals(result.controller.system)
    assert hit.bounds == result.bounds
    assert cache_load(tmp_path, canonical_settings(_cfg(order=5))) is None
    # A stored settings text that differs (e.g. edited by hand) is not a match.
    (folder / "settings.json").write_text(settings.replace('"order":4', '"order":4 '))
    assert cache_load(tmp_path, settings) is None


def test_precomputed_controller_must_match_the_design_model(tmp_path, result):
    path = tmp_path / "K.json"
    path.write_text(result.controller.dumps())
    assert load_precomputed(_cfg(controller_file=str(path))).controller.kind == "controller"
    with pytest.raises(ConfigError, match="designed on the 'reduced' model"):
        load_precomputed(_cfg(controller_file=str(path), design_model="modal"))
    model = tmp_path / "G.json"
    model.write_text(result.design_model.dumps())
    with pytest.raises(Exception, match="kind is 'reduced_model'"):
        load_precomputed(_cfg(controller_file=str(model)))


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_node_publishes_cached_result_latched(tmp_path, result, ros_domain_id, start_node):
    """A matching cache entry is published without computing; late subscribers get all three."""
    cache = tmp_path / "cache"
    cache_store(cache, canonical_settings(_cfg()), result)
    node = start_node(rosproc.module_command(node_module("reduction_node"), "--ros-args", "--params-file",
                                             str(CONFIG / "reduced.yaml"), "-p", f"cache_dir:={cache}"))
    rosproc.wait_for_output(node, "published controller", timeout=30)
    assert "cache hit" in node.output()
    got = receive_latched(ros_domain_id, TOPICS)
    assert loads_system(got["/lpv/controller"]).system.equals(result.controller.system)
    assert loads_system(got["/lpv/design_model"]).kind == "reduced_model"
    bounds = json.loads(got["/lpv/bounds"])
    assert bounds == {"design_model": "reduced", **result.bounds}
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_node_computes_reduction_and_controller_through_the_core(tmp_path, ros_domain_id, start_node):
    """No cache, no file: the node reduces a small benchmark and synthesises the controller."""
    cache = tmp_path / "cache"
    node = start_node(rosproc.module_command(node_module("reduction_node"), "--ros-args", "--params-file",
                                             str(CONFIG / "reduced.yaml"), "-p", "benchmark.n_masses:=2", "-p", "order:=2",
                                             "-p", f"cache_dir:={cache}"))
    rosproc.wait_for_output(node, "published controller", timeout=150)
    got = receive_latched(ros_domain_id, TOPICS)
    K = loads_system(got["/lpv/controller"])
    model = loads_system(got["/lpv/design_model"])
    assert K.kind == "controller" and K.system.parameter_names == ("rho_1",)
    assert model.kind == "reduced_model" and model.system.nx == 2
    bounds = json.loads(got["/lpv/bounds"])
    assert bounds["reduction"]["certified_bound"] >= bounds["reduction"]["frozen_lower_bound"] > 0
    assert node.stop() == 0
    # the result was cached under its exact settings
    assert any(cache.iterdir())

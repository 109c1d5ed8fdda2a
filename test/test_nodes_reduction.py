"""Reduction node: precomputed documents, the design workflow with the shared cache, latched publication.

The node reads the same reduction and synthesis configs as the tools; its controller is the one
lpv-synthesise (and lpv-demo, test_demo.py) design for the same settings, matrix for matrix.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.benchmark import MassSpringDamperSpec, mass_spring_damper
from lpv_reduction_ros.core.cache import ResultCache
from lpv_reduction_ros.core.control_design import load_synthesis_settings
from lpv_reduction_ros.core.document import dumps_system, load_system, loads_system
from lpv_reduction_ros.core.errors import ConfigError
from lpv_reduction_ros.core.reduction import load_reduction_config
from lpv_reduction_ros.core.sources import model_source
from lpv_reduction_ros.core.workflow import DesignWorkflow
from lpv_reduction_ros.nodes.reduction_node import Publication, ReductionNodeConfig, load_precomputed
from nodes_helpers import CONFIG, REPO, controller_text, node_module, pid_controller, receive_latched

TOPICS = ["/lpv/controller", "/lpv/design_model", "/lpv/bounds"]


def _cfg(**kw) -> ReductionNodeConfig:
    base = dict(plant=model_source(benchmark=MassSpringDamperSpec()), design_model="reduced",
                reduction_config="reduction_affine.yaml", synthesis_config="synthesis.yaml", cache_dir="", use_cache=True,
                controller_file="", design_model_file="", bounds_file="")
    return ReductionNodeConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def publication() -> Publication:
    G = mass_spring_damper()
    K = pid_controller(G.parameters[0], kp=1.0, ki=0.6, kd=2.0, tau=0.05, kp_rho=0.3)
    return Publication(controller=loads_system(controller_text(K, "reduced")),
                       design_model=loads_system(dumps_system(G, kind="reduced_model")),
                       bounds={"gamma_design": 1.25, "gamma_error": 0.03})


def test_precomputed_controller_must_match_the_design_model(tmp_path, publication):
    path = tmp_path / "K.json"
    path.write_text(publication.controller.dumps())
    assert load_precomputed(_cfg(controller_file=str(path))).controller.kind == "controller"
    with pytest.raises(ConfigError, match="designed on the 'reduced' model"):
        load_precomputed(_cfg(controller_file=str(path), design_model="modal"))
    model = tmp_path / "G.json"
    model.write_text(publication.design_model.dumps())
    with pytest.raises(Exception, match="kind is 'reduced_model'"):
        load_precomputed(_cfg(controller_file=str(model)))


def _node(start_node, params: str, *extra: str, **kwargs):
    return start_node(rosproc.module_command(node_module("reduction_node"), "--ros-args", "--params-file", params, *extra),
                      **kwargs)


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_node_publishes_a_cached_design_latched(tmp_path, ros_domain_id, start_node):
    """The quick design stored by the workflow is published without computing; late subscribers get all three."""
    cache = ResultCache(tmp_path / "cache")
    red = load_reduction_config(CONFIG / "quick" / "reduction_affine.yaml")
    with DesignWorkflow(cache=cache) as wf:
        design = wf.design(red.model, reduction=red, synthesis=load_synthesis_settings(CONFIG / "synthesis.yaml"))
    node = _node(start_node, str(CONFIG / "quick" / "reduced.yaml"), "-p", f"cache_dir:={cache.root}")
    rosproc.wait_for_output(node, "published controller", timeout=60)
    assert node.output().count("cache hit") == 2 and "from cache" in node.output()
    got = receive_latched(ros_domain_id, TOPICS)
    K = loads_system(got["/lpv/controller"])
    assert K.system.equals(design.controller.system) and K.provenance["design_model"] == "reduced"
    assert loads_system(got["/lpv/design_model"]).system.equals(design.reduction.document.system)
    assert json.loads(got["/lpv/bounds"]) == {"design_model": "reduced", **design.bounds()}
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_node_computes_what_the_workflow_computes(tmp_path, ros_domain_id, start_node):
    """With empty caches, the node (one BLAS thread for its loop) and this process (the default threads)
    design the same controller from config/quick/reduced.yaml, matrix for matrix: the workflow pins its
    BLAS threads, whose rounding would otherwise change the optimiser's path."""
    node = _node(start_node, str(CONFIG / "quick" / "reduced.yaml"), "-p", f"cache_dir:={tmp_path / 'node-cache'}")
    red = load_reduction_config(CONFIG / "quick" / "reduction_affine.yaml")
    with DesignWorkflow(cache=ResultCache(tmp_path / "own-cache")) as wf:
        design = wf.design(red.model, reduction=red, synthesis=load_synthesis_settings(CONFIG / "synthesis.yaml"))
    rosproc.wait_for_output(node, "published controller", timeout=150)
    assert "from computation" in node.output()
    got = receive_latched(ros_domain_id, TOPICS)
    assert loads_system(got["/lpv/controller"]).system.equals(design.controller.system)
    assert loads_system(got["/lpv/design_model"]).system.equals(design.reduction.document.system)
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_node_rejects_inconsistent_settings_at_start(tmp_path, start_node):
    other = tmp_path / "red.yaml"
    other.write_text(yaml.safe_dump({"model": {"benchmark": {"n_masses": 3}}, "reduction": {"order": 2}}))
    for extra, needle in ((["-p", "reduction_config:=no_such_file.yaml"], "parameter reduction_config"),
                          (["-p", "design_model:=full"], "not used with design_model 'full'"),
                          (["-p", "synthesis_config:=/nonexistent.yaml"], "parameter synthesis_config")):
        node = _node(start_node, str(CONFIG / "quick" / "reduced.yaml"), *extra)
        assert node.wait(timeout=60) == 2, node.output()
        assert needle in node.output(), node.output()
    node = _node(start_node, str(CONFIG / "quick" / "reduced.yaml"), "-p", f"reduction_config:={other}",
                 "-p", f"cache_dir:={tmp_path / 'cache'}")
    assert node.wait(timeout=60) == 1 and "not the plant" in node.output(), node.output()


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_shipped_parameter_files_give_the_controllers_of_lpv_synthesise(tmp_path, ros_domain_id, start_node):
    """reduction_node with config/reduced.yaml and config/modal.yaml (the paper's settings, empty cache),
    then lpv-synthesise on the same reduction and synthesis configs: a cache hit, the same matrices.

    The three computations (the two nodes, each on its own domain, and this process's own design of the
    reduced controller with no cache) run at the same time: each pins its BLAS threads, so they share the
    cores without changing each other's rounding, and the test takes about half of their sum."""
    cache = tmp_path / "cache"
    modal_lease = rosproc.acquire_domain_id()
    try:
        domains = {"reduced": ros_domain_id, "modal": modal_lease.domain_id}
        nodes = {name: _node(start_node, str(CONFIG / f"{name}.yaml"), "-p", f"cache_dir:={cache}",
                             env=rosproc.make_ros_env(domain, tmp_path / f"roslog-{name}"))
                 for name, domain in domains.items()}
        # computed independently here (no cache, this process's BLAS threads) while the nodes compute
        red = load_reduction_config(CONFIG / "reduction_affine.yaml")
        with DesignWorkflow(cache=None) as wf:
            design = wf.design(red.model, reduction=red, synthesis=load_synthesis_settings(CONFIG / "synthesis.yaml"))
        published = {}
        for name, node in nodes.items():
            rosproc.wait_for_output(node, "published controller", timeout=800)
            assert "from computation" in node.output()
            got = receive_latched(domains[name], ["/lpv/controller"])
            published[name] = loads_system(got["/lpv/controller"]).system
            assert node.stop() == 0
    finally:
        modal_lease.release()
    assert design.controller.system.equals(published["reduced"])
    syn = yaml.safe_load((CONFIG / "synthesis.yaml").read_text())
    syn["controllers"] = {"K_red": {"design_model": {"reduction": str(CONFIG / "reduction_affine.yaml")}},
                          "K_red_modal": {"design_model": {"reduction": str(CONFIG / "reduction_modal.yaml")}}}
    # a cheap evaluation: it does not enter the controllers
    syn["evaluation"] = {"stability_points": 11, "t_final": 10.0, "dt": 0.1, "sample_time": 0.05, "omega": [0.1, 1.0, 5],
                         "profiles": {}}
    (tmp_path / "syn.yaml").write_text(yaml.safe_dump(syn))
    proc = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.synthesise", str(tmp_path / "syn.yaml"), "--out",
                           str(tmp_path / "out"), "--cache-dir", str(cache)], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ), cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.count("cache hit") == 4, proc.stderr[-3000:]  # two reductions, two controllers
    for name, cname in (("reduced", "K_red"), ("modal", "K_red_modal")):
        assert load_system(tmp_path / "out" / "controllers" / f"{cname}.json").system.equals(published[name]), cname
    rows = json.loads((tmp_path / "out" / "metrics.json").read_text())["controllers"]
    assert rows["K_red"]["cached"] is True and rows["K_red_modal"]["cached"] is True


# ------------------------------------------------------------- the generalized-plant route (issue 15 item 1)
def _small_generalized_plant(tmp_path):
    """A one-state plant scheduled by k_s, its mixed-sensitivity generalized plant (two states) and the
    lpv-synthesise config of the generalized-plant route: a synthesis of a few seconds."""
    import numpy as np

    from lpv_reduction_ros.core import save_system
    from lpv_reduction_ros.core.control_design import mixed_sensitivity_plant, weights_from_config
    from lpv_reduction_ros.core.lft import LFTSystem, Parameter

    G = LFTSystem.from_affine([np.array([[-1.0]]), np.array([[-0.5]])], [np.array([[1.0]]), np.zeros((1, 1))],
                              [np.array([[1.0]]), np.zeros((1, 1))], [np.zeros((1, 1)), np.zeros((1, 1))],
                              [Parameter("k_s", 0.5, 1.5)])
    P = mixed_sensitivity_plant(G, weights_from_config({"W_S": {"num": [0.5, 0.3], "den": [1.0, 1e-2]},
                                                        "W_KS": {"gain": 0.1}}))
    save_system(tmp_path / "G.json", G, kind="plant", name="one-state plant")
    save_system(tmp_path / "gp.json", P, kind="generalized_plant", name="its mixed-sensitivity plant",
                input_names=("r", "force"), output_names=("z_S", "z_KS", "deflection"))
    cfg = {"generalized_plant": {"file": "gp.json", "n_meas": 1, "n_ctrl": 1}, "synthesis": {"backoff": 1.05},
           "evaluation": {"grid_points": 2, "omega": [0.1, 1.0, 10.0], "t_final": 2.0, "dt": 0.1, "tv_max_steps": 64}}
    (tmp_path / "gp.yaml").write_text(yaml.safe_dump(cfg))
    params = {"reduction_node": {"ros__parameters": {"model_file": str(tmp_path / "G.json"), "design_model": "full",
                                                     "synthesis_config": str(tmp_path / "gp.yaml")}}}
    (tmp_path / "node.yaml").write_text(yaml.safe_dump(params))
    return P


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_node_designs_on_a_generalized_plant_as_lpv_synthesise_does(tmp_path, ros_domain_id, start_node):
    """A parameter file naming an lpv-synthesise config of the generalized-plant route: the node designs
    (empty cache) the controller lpv-synthesise designs from the same config (another empty cache), matrix
    for matrix, under the generalized plant's measurement and control names; it publishes the generalized
    plant as the design model and the synthesis bounds."""
    from lpv_reduction_ros.tools import synthesise

    P = _small_generalized_plant(tmp_path)
    node = _node(start_node, str(tmp_path / "node.yaml"), "-p", f"cache_dir:={tmp_path / 'node-cache'}")
    out = tmp_path / "out"
    assert synthesise.main([str(tmp_path / "gp.yaml"), "--out", str(out), "--cache-dir", str(tmp_path / "own-cache")]) == 0
    rosproc.wait_for_output(node, "published controller", timeout=150)
    assert "from computation" in node.output()
    got = receive_latched(ros_domain_id, TOPICS)
    ours, theirs = loads_system(got["/lpv/controller"]), load_system(out / "controllers" / "K.json")
    assert ours.system.equals(theirs.system)
    assert (ours.input_names, ours.output_names) == (theirs.input_names, theirs.output_names) == (("deflection",), ("force",))
    assert ours.provenance["design_model"] == "full" and ours.provenance["cache_key"] == theirs.provenance["cache_key"]
    model = loads_system(got["/lpv/design_model"])
    assert model.kind == "generalized_plant" and model.system.equals(P) and model.output_names[-1] == "deflection"
    bounds = json.loads(got["/lpv/bounds"])
    assert bounds["design_model"] == "full"
    assert bounds["synthesis"]["certified_bound_on_design_model"] == theirs.provenance["synthesis"]["certified_bound"]["gamma"]
    assert node.stop() == 0


def test_quarter_car_parameter_file_designs_the_shipped_controller_through_the_generalized_plant():
    """config/quarter_car/reduction_node.yaml reads config/quarter_car/synthesis.yaml into the settings
    whose controller is the shipped K.json (lpv-synthesise's cache key of that config: the node's design is
    that cache entry, minutes of synthesis cold, so not computed here); inconsistent settings are refused at start."""
    from lpv_reduction_ros.core.sources import model_sha256
    from lpv_reduction_ros.core.workflow import controller_key
    from lpv_reduction_ros.nodes.common import NodeConfigError
    from lpv_reduction_ros.nodes.reduction_node import ReductionNode

    qc = CONFIG / "quarter_car"
    params = yaml.safe_load((qc / "reduction_node.yaml").read_text())["reduction_node"]["ros__parameters"]
    cfg = _cfg(plant=model_source(model_file=str(REPO / params["model_file"])), design_model=params["design_model"],
               reduction_config="", synthesis_config=str(REPO / params["synthesis_config"]))
    general = ReductionNode._generalized_plant(cfg)
    shipped = load_system(qc / "K.json")
    key = controller_key(model_sha256(general.source.load()), general.settings)
    assert key.sha256 == shipped.provenance["cache_key"]
    assert general.names()[2:] == (shipped.input_names, shipped.output_names)
    with pytest.raises(NodeConfigError, match="design_model 'full'"):
        ReductionNode._generalized_plant(_cfg(plant=cfg.plant, synthesis_config=cfg.synthesis_config))
    with pytest.raises(NodeConfigError, match=r"scheduled by \['k_s', 'c_s'\]"):
        ReductionNode._generalized_plant(_cfg(synthesis_config=cfg.synthesis_config, design_model="full", reduction_config=""))

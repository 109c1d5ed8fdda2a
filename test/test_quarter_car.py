"""The second example model (core/quarter_car.py, config/quarter_car/): equations, documents, analysis, reduction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lpv_reduction_ros.core import difference, load_system
from lpv_reduction_ros.core.analysis import certified_l2_bound, frozen_hinf_grid
from lpv_reduction_ros.core.quarter_car import QuarterCarSpec, quarter_car, quarter_car_generalized_plant
from lpv_reduction_ros.core.reduction import balanced_truncation
from lpv_reduction_ros.tools import analyse

CONFIG = Path(__file__).resolve().parent.parent / "config" / "quarter_car"


@pytest.mark.parametrize("ks, cs", [(12000.0, 600.0), (16000.0, 1000.0), (20000.0, 1400.0), (13000.0, 1300.0)])
def test_frozen_model_is_the_quarter_car_equations(ks, cs):
    ms, mu, kt = 250.0, 35.0, 160000.0
    A = np.array([[0, 1, 0, -1], [-ks / ms, -cs / ms, 0, cs / ms], [0, 0, 0, 1], [ks / mu, cs / mu, -kt / mu, -cs / mu]])
    B = np.array([[0, 0], [0, 1000 / ms], [-1, 0], [0, -1000 / mu]])
    C = np.array([A[1], [100.0, 0, 0, 0]])
    D = np.array([[0, 1000 / ms], [0, 0]])
    for got, want in zip(quarter_car().frozen_matrices([ks, cs]), (A, B, C, D)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


def test_shipped_documents_are_the_builder_output():
    G = quarter_car()
    doc = load_system(CONFIG / "quarter_car.json")
    assert doc.system.equals(G, atol=1e-12) and doc.provenance["spec"] == json.loads(json.dumps(QuarterCarSpec().to_dict()))
    gp = load_system(CONFIG / "quarter_car_generalized_plant.json")
    assert gp.kind == "generalized_plant" and gp.system.equals(quarter_car_generalized_plant(G), atol=1e-12)
    assert (G.nu, G.ny, G.parameter_names) == (2, 2, ("k_s", "c_s"))


def test_lpv_analyse_on_the_document(capsys):
    assert analyse.main(["--model", str(CONFIG / "quarter_car.json"), "--json", "--grid-points", "5",
                         "--tv-max-steps", "1024"]) == 0
    report = json.loads(capsys.readouterr().out)
    frozen, tv = report["frozen_lower_bound"]["max"], report["time_varying_lower_bound"]["lower_bound"]
    assert frozen <= tv <= report["certified_bound"]["gamma"]


def test_structured_gramians_of_the_badly_scaled_model():
    """The Gramian SDP's solution missed its numpy check by 3.2e-9 (no rescaling): balanced truncation failed."""
    G = quarter_car()
    bt = balanced_truncation(G, 2)
    assert bt.reduced.nx == 2 and bt.reduced.parameter_names == G.parameter_names
    E = difference(G, bt.reduced)
    assert frozen_hinf_grid(E, points_per_parameter=3).max <= certified_l2_bound(E).gamma

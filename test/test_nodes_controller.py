"""Controller-document validation of the controller node (pure function, no processes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.errors import DocumentError
from lpv_reduction_ros.core.integrity import with_integrity
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from lpv_reduction_ros.nodes.controller_guard import ControllerContract, validate_controller_text
from nodes_helpers import controller_text, pid_controller

NAMES = ("rho_1",)
LOOP = ControllerContract(parameter_names=NAMES, scheduling_ranges=((-1.0, 1.0),), sample_time=0.01)


@pytest.fixture(scope="module")
def good() -> str:
    return controller_text(pid_controller(mass_spring_damper().parameters[0], kp=1, ki=0.5, kd=1, tau=0.1,
                                          kp_rho=0.2), "full")


def test_valid_document_is_accepted(good):
    doc = validate_controller_text(good, LOOP).document
    assert doc.kind == "controller" and doc.system.nx == 2 and doc.system.parameter_names == NAMES


def test_each_invalid_field_is_named(good):
    data = json.loads(good)
    # the mutated documents carry a matching hash: they are rejected for their fields
    cases = {
        "kind: expected 'controller'": json.dumps(with_integrity(dict(data, kind="plant"))),
        "unknown document version 2": json.dumps(with_integrity(dict(data, version=2))),
        "format: expected": json.dumps(with_integrity(dict(data, format="something-else"))),
        "non-finite": good.replace(json.dumps(data["matrices"]["Dyu"][0][0]), "NaN", 1),
        "invalid JSON": good[:-5],
        "matrices.A": json.dumps(with_integrity(dict(data, matrices=dict(data["matrices"], A=[[1.0]])))),
    }
    for needle, text in cases.items():
        with pytest.raises(DocumentError, match=needle.replace("(", r"\(")):
            validate_controller_text(text, LOOP)
    with pytest.raises(DocumentError, match="the loop's scheduling names are"):
        validate_controller_text(good, ControllerContract(parameter_names=("rho_1", "rho_2"),
                                                          scheduling_ranges=((-1, 1), (-1, 1)), sample_time=0.01))
    two_out = LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0], [1.0]], np.zeros((2, 1))).replace(
        parameters=(Parameter("rho_1"),))
    with pytest.raises(DocumentError, match="ny=2"):
        validate_controller_text(controller_text(two_out, "full"), LOOP)

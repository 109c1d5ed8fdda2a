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


def test_loop_compatibility_and_signatures(good):
    """Issue 13: ranges must cover the scheduling range, the discretisation must be stable (unless
    allowed), the hash must be present, and with a key the signature must match."""
    from lpv_reduction_ros.core.integrity import sign_document

    narrow = controller_text(pid_controller(Parameter("rho_1", 0.0, 0.5), kp=1, ki=0.5, kd=0, tau=1), "full")
    with pytest.raises(DocumentError, match=r"parameters\[0\]: the controller's range of 'rho_1' \[0.0, 0.5\] does "
                                            r"not cover the scheduling range \[-1.0, 1.0\]"):
        validate_controller_text(narrow, LOOP)
    unstable = controller_text(LFTSystem.from_lti(np.diag([5.0, 3.0]), [[1.0], [1.0]], [[1.0, 1.0]], [[0.0]]).replace(
        parameters=(Parameter("rho_1"),)), "full")
    with pytest.raises(DocumentError, match=r"discretisation: unstable at rho=\[-1.0\] \(spectral radius 1.05127"):
        validate_controller_text(unstable, LOOP)
    allowing = ControllerContract(parameter_names=NAMES, scheduling_ranges=((-1.0, 1.0),), sample_time=0.01,
                                  allow_unstable=True)
    assert validate_controller_text(unstable, allowing).document.system.nx == 2
    data = json.loads(good)
    del data["integrity"]
    with pytest.raises(DocumentError, match="integrity: missing"):
        validate_controller_text(json.dumps(data), LOOP)
    key = b"a shared key of enough bytes"
    signed = ControllerContract(parameter_names=NAMES, scheduling_ranges=((-1.0, 1.0),), sample_time=0.01, key=key)
    with pytest.raises(DocumentError, match="integrity.hmac_sha256: missing"):
        validate_controller_text(good, signed)
    with pytest.raises(DocumentError, match="the signature does not match"):
        validate_controller_text(sign_document(good, b"some other key of 16+ bytes"), signed)
    accepted = validate_controller_text(sign_document(good, key), signed)
    assert accepted.sha256 == json.loads(good)["integrity"]["sha256"]


def test_output_guard():
    from lpv_reduction_ros.nodes.controller_guard import OutputGuard

    guard = OutputGuard(output_limit=10.0, state_limit=100.0, safe_output=0.5)
    assert guard.fault(np.array([9.0]), np.ones(3)) == ""
    assert "non-finite output" in guard.fault(np.array([np.inf]), np.ones(3))
    assert "beyond the output limit" in guard.fault(np.array([-11.0]), np.ones(3))
    assert "non-finite controller state" in guard.fault(np.array([1.0]), np.array([np.nan]))
    assert "state norm" in guard.fault(np.array([1.0]), np.full(2, 80.0))
    assert guard.trip("first") and not guard.trip("second") and guard.reason == "first"
    guard.reset()
    assert not guard.tripped
    with pytest.raises(ValueError, match="safe_output"):
        OutputGuard(output_limit=1.0, state_limit=1.0, safe_output=2.0)

"""The versioned document format: exact round trips, one clear error per malformed field, atomic saves."""

from __future__ import annotations

import copy
import re
import json
import os
from pathlib import Path

import numpy as np
import pytest

from lpv_reduction_ros.core import (Block, DocumentError, LFTSystem, LPVError, Parameter, dumps_system, load_system,
                                    loads_system, mass_spring_damper, save_system)
from lpv_reduction_ros.core import document as document_module
from lpv_reduction_ros.core.document import (FORMAT_NAME, FORMAT_VERSION, SystemDocument, atomic_write_text,
                                             system_from_dict, system_to_dict)


def awkward_system() -> LFTSystem:
    """Values that expose lossy float printing, two parameters, a parameter in two blocks, Dvw != 0."""
    rng = np.random.default_rng(42)
    nx, nu, ny = 3, 2, 1
    blocks = (Block("alpha", 1), Block("beta", 2), Block("alpha", 1))
    q = 4
    Dvw = rng.standard_normal((q, q))
    Dvw *= 0.3 / np.linalg.norm(Dvw, 2)
    mats = dict(A=rng.standard_normal((nx, nx)) - 3 * np.eye(nx), Bw=rng.standard_normal((nx, q)),
                Bu=rng.standard_normal((nx, nu)), Cv=rng.standard_normal((q, nx)), Dvw=Dvw,
                Dvu=rng.standard_normal((q, nu)), Cy=rng.standard_normal((ny, nx)), Dyw=rng.standard_normal((ny, q)),
                Dyu=rng.standard_normal((ny, nu)))
    mats["A"][0, 1] = 1e-310  # subnormal
    mats["Bu"][1, 0] = 0.1 + 0.2  # 0.30000000000000004
    mats["Cy"][0, 2] = -0.0
    mats["Dyu"][0, 1] = 1.7976931348623157e308
    return LFTSystem(**mats, parameters=(Parameter("alpha", -1.0, 1.0), Parameter("beta", 1.0 / 3.0, 7.25)),
                     blocks=blocks)


PROVENANCE = {"producer": "test", "settings": {"order": 4, "tol": 1e-7, "flags": [True, False, None]},
              "bound": np.float64(0.3056), "grid": np.array([[-1.0, 0.0], [1.0, 2.0]]), "count": np.int64(3)}


def assert_bitwise_equal(a: LFTSystem, b: LFTSystem) -> None:
    for name, x in a.matrices().items():
        y = getattr(b, name)
        assert x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name  # also distinguishes -0.0 from 0.0
    assert a.parameters == b.parameters
    assert a.blocks == b.blocks


def test_round_trip_text_is_exact():
    G = awkward_system()
    text = dumps_system(G, kind="reduced_model", name="order-4 model", provenance=PROVENANCE,
                        input_names=["F_u", "d"], output_names=["y"])
    doc = loads_system(text)
    assert_bitwise_equal(G, doc.system)
    assert (doc.kind, doc.name) == ("reduced_model", "order-4 model")
    assert doc.input_names == ("F_u", "d") and doc.output_names == ("y",)
    assert doc.provenance == {"producer": "test", "settings": {"order": 4, "tol": 1e-7, "flags": [True, False, None]},
                              "bound": 0.3056, "grid": [[-1.0, 0.0], [1.0, 2.0]], "count": 3}
    # a second round trip produces the same text
    assert doc.dumps() == text
    assert loads_system(text.encode("utf-8")).system.equals(G)


def test_round_trip_file_is_exact(tmp_path):
    G = awkward_system()
    path = save_system(tmp_path / "sub" / "model.json", G, kind="controller", provenance={"bound": 1.5},
                       input_names=["e", "f"], output_names=["u"])
    assert path == tmp_path / "sub" / "model.json"
    doc = load_system(path)
    assert_bitwise_equal(G, doc.system)
    assert doc.kind == "controller" and doc.provenance == {"bound": 1.5}
    assert doc.input_names == ("e", "f") and doc.output_names == ("u",)
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT_NAME and data["version"] == FORMAT_VERSION
    assert data["dimensions"] == {"nx": 3, "nw": 4, "nu": 2, "ny": 1}


def test_round_trip_of_lti_and_benchmark(tmp_path):
    lti = LFTSystem.from_lti([[-1.0, 2.0], [0.0, -3.0]], [[1.0], [0.5]], [[1.0, 0.0]], [[0.25]])
    doc = loads_system(dumps_system(lti))
    assert_bitwise_equal(lti, doc.system)
    assert doc.system.nw == 0 and doc.kind == "plant" and doc.name == ""
    G = mass_spring_damper(n_masses=5, n_rho=2, coupling="symmetric")
    back = load_system(save_system(tmp_path / "g.json", G, provenance={"benchmark": {"n_masses": 5}}))
    assert_bitwise_equal(G, back.system)


def valid_dict() -> dict:
    return system_to_dict(awkward_system(), kind="plant", name="n", provenance={"a": 1},
                          input_names=["u1", "u2"], output_names=["y"])


def _set(path, value):
    def mutate(d):
        *head, last = path
        target = d
        for key in head:
            target = target[key]
        target[last] = value
    return mutate


def _delete(path):
    def mutate(d):
        *head, last = path
        target = d
        for key in head:
            target = target[key]
        del target[last]
    return mutate


MALFORMED = [
    ("wrong format name", _set(["format"], "lpv-lft"), "format"),
    ("no format", _delete(["format"]), "format"),
    ("unknown version", _set(["version"], 2), "version: unknown document version 2"),
    ("version as text", _set(["version"], "1"), "version"),
    ("version as bool", _set(["version"], True), "version"),
    ("unknown kind", _set(["kind"], "robot"), "kind"),
    ("kind missing", _delete(["kind"]), "kind: missing"),
    ("name not text", _set(["name"], 3), "name"),
    ("parameters not a list", _set(["parameters"], {"alpha": 1}), "parameters"),
    ("parameter not an object", _set(["parameters", 0], "alpha"), "parameters[0]"),
    ("parameter without name", _delete(["parameters", 1, "name"]), "parameters[1].name: missing"),
    ("parameter lo as text", _set(["parameters", 0, "lo"], "-1"), "parameters[0].lo"),
    ("parameter hi missing", _delete(["parameters", 0, "hi"]), "parameters[0].hi: missing"),
    ("lo equal hi", _set(["parameters", 1, "lo"], 7.25), "parameters[1]: parameter 'beta': range needs lo < hi"),
    ("lo above hi", _set(["parameters", 0, "lo"], 5.0), "parameters[0]"),
    ("duplicate parameter", _set(["parameters", 1, "name"], "alpha"), "parameters: names must be unique"),
    ("blocks not a list", _set(["blocks"], "alpha"), "blocks"),
    ("block size zero", _set(["blocks", 0, "size"], 0), "blocks[0]"),
    ("block size float", _set(["blocks", 0, "size"], 1.0), "blocks[0].size"),
    ("block without parameter", _delete(["blocks", 2, "parameter"]), "blocks[2].parameter: missing"),
    ("unknown block parameter", _set(["blocks", 1, "parameter"], "gamma"), "unknown parameter 'gamma'"),
    ("blocks not summing to nw", _set(["blocks", 1, "size"], 3), "blocks: sizes add up to 5 but dimensions.nw is 4"),
    ("dimensions missing", _delete(["dimensions"]), "dimensions: missing"),
    ("dimension missing", _delete(["dimensions", "nu"]), "dimensions.nu: missing"),
    ("negative dimension", _set(["dimensions", "nx"], -1), "dimensions.nx"),
    ("dimension as float", _set(["dimensions", "ny"], 1.0), "dimensions.ny"),
    ("matrices missing", _delete(["matrices"]), "matrices: missing"),
    ("missing matrix", _delete(["matrices", "Cv"]), "matrices.Cv: missing"),
    ("unknown matrix", _set(["matrices", "E"], [[1.0]]), "matrices: unknown entries ['E']"),
    ("too few rows", _set(["matrices", "A"], [[1.0, 2.0, 3.0]]), "matrices.A: expected 3 rows"),
    ("short row", _set(["matrices", "Bw", 1], [1.0, 2.0]), "matrices.Bw: row 1"),
    ("matrix not a list", _set(["matrices", "Dyu"], 1.0), "matrices.Dyu"),
    ("string entry", _set(["matrices", "Dvu", 2, 1], "0.5"), "matrices.Dvu[2][1]: expected a number"),
    ("bool entry", _set(["matrices", "Cy", 0, 0], True), "matrices.Cy[0][0]"),
    ("null entry", _set(["matrices", "Dyw", 0, 3], None), "matrices.Dyw[0][3]"),
    ("ill-posed", _set(["matrices", "Dvw"], [[1.0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]), "ill posed"),
    ("provenance not an object", _set(["provenance"], [1, 2]), "provenance"),
    ("signals not an object", _set(["signals"], ["u"]), "signals"),
    ("signal names not strings", _set(["signals", "inputs"], [1, 2]), "signals.inputs"),
    ("wrong number of signal names", _set(["signals", "outputs"], ["y1", "y2"]), "signals.outputs: expected 1 names"),
]


@pytest.mark.parametrize("label, mutate, message", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_field_is_named(label, mutate, message):
    data = valid_dict()
    mutate(data)
    with pytest.raises(DocumentError) as info:
        system_from_dict(copy.deepcopy(data))
    assert message in str(info.value)
    # the same through JSON text
    with pytest.raises(DocumentError) as info:
        loads_system(json.dumps(data))
    assert message in str(info.value)


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_in_json_name_the_field(token):
    text = json.dumps(valid_dict())
    data = json.loads(text)
    data["matrices"]["Bu"][1][0] = "@@"
    bad = json.dumps(data).replace('"@@"', token)
    with pytest.raises(DocumentError, match=r"matrices\.Bu\[1\]\[0\]: non-finite value"):
        loads_system(bad)
    data = json.loads(text)
    data["parameters"][1]["hi"] = "@@"
    with pytest.raises(DocumentError, match=r"parameters\[1\]"):
        loads_system(json.dumps(data).replace('"@@"', token))
    data = json.loads(text)
    data["provenance"] = {"bound": {"gamma": "@@"}}
    with pytest.raises(DocumentError, match=r"provenance\.bound\.gamma: non-finite"):
        loads_system(json.dumps(data).replace('"@@"', token))


@pytest.mark.parametrize("text, message", [
    ("", "invalid JSON at line 1"),
    ("{\"format\": ", "invalid JSON"),
    ("not json", "invalid JSON"),
    ("[1, 2]", "document: expected a JSON object, got list"),
    ("null", "document: expected a JSON object"),
])
def test_non_json_text(text, message):
    with pytest.raises(DocumentError, match=message):
        loads_system(text)


def test_non_utf8_and_non_text():
    with pytest.raises(DocumentError, match="not UTF-8"):
        loads_system(b"\xff\xfe{}")
    with pytest.raises(DocumentError, match="expected text"):
        loads_system(12)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(DocumentError, match="document file not found: .*nothing.json"):
        load_system(tmp_path / "nothing.json")
    with pytest.raises(DocumentError, match="cannot be read"):
        load_system(tmp_path)  # a directory
    bad = tmp_path / "bad.json"
    bad.write_text("{\"format\": \"lpv-lft-system\", \"version\": 9}")
    with pytest.raises(DocumentError, match=f"{bad}: version: unknown document version 9"):
        load_system(bad)


def test_document_errors_are_lpv_and_value_errors():
    with pytest.raises(ValueError):
        loads_system("[]")
    with pytest.raises(LPVError):
        loads_system("[]")


def test_document_object_validation():
    G = awkward_system()
    with pytest.raises(DocumentError, match="kind"):
        SystemDocument(G, kind="plantish")
    with pytest.raises(DocumentError, match="signals.inputs: expected 2 names, got 1"):
        SystemDocument(G, input_names=("u",))
    with pytest.raises(DocumentError, match="provenance.bad: value of type set"):
        dumps_system(G, provenance={"bad": {1, 2}})
    with pytest.raises(DocumentError, match=r"provenance.x\[1\]: non-finite"):
        dumps_system(G, provenance={"x": [1.0, float("nan")]})


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir())


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path):
    G = awkward_system()
    save_system(tmp_path / "m.json", G)
    save_system(tmp_path / "m.json", G, name="second")  # overwrite
    assert _leftovers(tmp_path) == ["m.json"]
    assert load_system(tmp_path / "m.json").name == "second"


def test_failing_save_leaves_no_file(tmp_path):
    G = awkward_system()
    # fails before writing: not JSON data
    with pytest.raises(DocumentError):
        save_system(tmp_path / "a.json", G, provenance={"x": object()})
    assert _leftovers(tmp_path) == []


def test_failing_write_keeps_old_file_and_removes_temporary(tmp_path, monkeypatch):
    G = awkward_system()
    target = tmp_path / "m.json"
    save_system(target, G, name="old")
    old_text = target.read_text()

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(document_module.os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="No space left"):
        save_system(target, G, name="new")
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / "fresh.json", "{}")
    monkeypatch.undo()
    assert _leftovers(tmp_path) == ["m.json"]
    assert target.read_text() == old_text


def test_atomic_write_text_replaces_content(tmp_path):
    p = atomic_write_text(tmp_path / "deep" / "x.txt", "hello")
    assert p.read_text() == "hello"
    atomic_write_text(p, "world")
    assert p.read_text() == "world"
    assert _leftovers(p.parent) == ["x.txt"]
    assert not any(name.endswith(".tmp") for name in os.listdir(p.parent))


DOC_PAGE = Path(__file__).resolve().parent.parent / "docs" / "document-format.md"


def _code_blocks(language: str) -> list[str]:
    text = DOC_PAGE.read_text()
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def test_documented_example_loads_and_reader_snippet_agrees(tmp_path, monkeypatch):
    """docs/document-format.md: the example is a valid document, and the numpy-only reader on the
    page gives the same frozen models as the library (for the example and a multi-block model)."""
    example = _code_blocks("json")[0]
    doc = loads_system(example)
    assert doc.system.parameters == (Parameter("rho", 0.0, 2.0),)
    A, *_ = doc.system.frozen_matrices([2.0])
    np.testing.assert_allclose(A, [[0.0, 1.0], [-(0.5 + 0.3 * 2.0), -0.75]], atol=1e-15)
    snippet = _code_blocks("python")[0]
    monkeypatch.chdir(tmp_path)
    for system, rho in ((doc.system, [0.7]), (awkward_system(), [0.2, 5.0])):
        save_system(tmp_path / "model.json", system)
        namespace: dict = {}
        exec(snippet, namespace)
        for got, expected in zip(namespace["frozen"](rho), system.frozen_matrices(rho)):
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)

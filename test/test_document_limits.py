"""The document validation boundary (issue 13, defects 1, 10, 11, 13): limits checked before anything
is allocated, strict JSON, and a typed error naming the field for every malformed input."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.document import dumps_system, load_system, loads_system
from lpv_reduction_ros.core.errors import DocumentError
from lpv_reduction_ros.core.lft import LFTSystem, Parameter

# Imported inside the tests that use them, so that this file also runs against the code before
# the validation boundary (each test must fail there): core.document_limits, core.integrity.
MAX_BYTES = 64 * 2 ** 20

MATRICES = ("A", "Bw", "Bu", "Cv", "Dvw", "Dvu", "Cy", "Dyw", "Dyu")


def small_doc() -> dict:
    """A valid one-parameter document (dict), without its integrity field."""
    G = LFTSystem.from_affine([np.array([[-1.0]]), np.array([[0.5]])], [np.array([[1.0]]), np.zeros((1, 1))],
                              [np.array([[1.0]]), np.zeros((1, 1))], [np.zeros((1, 1)), np.zeros((1, 1))],
                              [Parameter("rho_1", -1.0, 1.0)])
    data = json.loads(dumps_system(G, kind="controller", name="k"))
    data.pop("integrity", None)
    return data


def rejects(text, needle: str, **kw) -> DocumentError:
    with pytest.raises(DocumentError) as info:
        loads_system(text, **kw)
    assert needle in str(info.value), str(info.value)
    return info.value


@pytest.mark.parametrize("depth", [100, 600, 1000, 5000])
def test_deep_nesting_is_rejected_before_parsing(depth):
    # defect 1: provenance nested ~500-1000 deep raised RecursionError out of the loader
    text = json.dumps(small_doc())[:-1] + ', "extra": ' + "[" * depth + "]" * depth + "}"
    rejects(text, "nested deeper than the limit of 32 levels")
    data = small_doc()
    data["provenance"] = {"p": "@@"}
    rejects(json.dumps(data).replace('"@@"', "{\"a\": " * depth + "1" + "}" * depth), "nested deeper")


def test_nesting_depth_counts_brackets_outside_strings_across_chunks():
    """The vectorised depth scan equals a bracket-by-bracket count, brackets in strings (escaped quotes
    too) not counted, also where the depth peaks across the scan's megabyte chunks."""
    import re

    from lpv_reduction_ros.core.document_limits import nesting_depth

    def reference(text):
        depth = deepest = 0
        for tok in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text, re.DOTALL):
            depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(tok.group(), 0)
            deepest = max(deepest, depth)
        return deepest

    rng = np.random.default_rng(1)
    pieces = ["[", "]", "{", "}", '"[[{"', '"a\\"[["', " ", "1,", "\u00e9"]
    for _ in range(200):
        text = "".join(rng.choice(pieces, size=int(rng.integers(0, 60))))
        assert nesting_depth(text, 10**6) == reference(text), text
    pad = " " * ((1 << 20) - 3)
    assert nesting_depth(pad + "[[[[[" + "]" * 5, 100) == 5 and nesting_depth("[[[" + pad + "[[]]]]]", 100) == 5
    assert nesting_depth("[" * 40 + "]" * 40, 32) > 32


def test_moderate_provenance_nesting_is_accepted():
    data = small_doc()
    data["provenance"] = {"p": "@@"}
    assert loads_system(json.dumps(data).replace('"@@"', "[" * 20 + "]" * 20)).provenance["p"] == [[[[[[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]]]]]


def test_huge_integers_are_rejected_naming_the_field():
    # defect 1/10: a 400-digit integer in a matrix or a range raised OverflowError
    huge = "9" * 400
    data = small_doc()
    data["matrices"]["A"][0][0] = "@@"
    rejects(json.dumps(data).replace('"@@"', huge), "matrices.A[0][0]: integer of 400 digits is out of range")
    data = small_doc()
    data["parameters"][0]["hi"] = "@@"
    rejects(json.dumps(data).replace('"@@"', huge), "parameters[0].hi: integer of 400 digits")
    data = small_doc()
    data["provenance"] = {"n": "@@"}
    rejects(json.dumps(data).replace('"@@"', "-" + "1" * 5000), "provenance.n: integer of 5000 digits")
    data = small_doc()
    data["dimensions"]["nx"] = "@@"
    rejects(json.dumps(data).replace('"@@"', huge), "dimensions.nx")


def test_claimed_dimensions_are_checked_before_allocation():
    # defect 1/11: nx = 1000000 with empty rows (4 MB) raised MemoryError; nu = 10**12 in 300 bytes
    data = small_doc()
    n = 1_000_000
    data["dimensions"]["nx"] = n
    text = json.dumps(data).replace('"A": [[-1.0]]', '"A": [' + ",".join(["[]"] * n) + "]")
    assert len(text) > 3_000_000
    rejects(text, "dimensions.nx: 1000000 exceeds the limit of 1000")  # main: MemoryError (8 TB array)
    tiny = {"format": "lpv-lft-system", "version": 1, "kind": "plant", "parameters": [], "blocks": [],
            "dimensions": {"nx": 0, "nw": 0, "nu": 10 ** 12, "ny": 1}, "matrices": {m: [] for m in MATRICES}}
    assert len(json.dumps(tiny)) < 300
    rejects(json.dumps(tiny), "dimensions.nu: 1000000000000 exceeds the limit of 64")


def test_many_parameters_are_rejected():
    # defect 11: 20,000 unused parameters ran > 150 s
    data = small_doc()
    data["parameters"] += [{"name": f"p{i}", "lo": 0, "hi": 1} for i in range(20_000)]
    t0 = time.process_time()
    rejects(json.dumps(data), "parameters: 20001 parameters exceed the limit of 16")
    assert time.process_time() - t0 < 5.0  # generous: about 0.1 s here; main needed > 150 s


def test_oversized_text_and_file_are_rejected(tmp_path):
    # defect 11: a 200 MB document was accepted (white space costs the parser little)
    from lpv_reduction_ros.core.document import DocumentLimits

    text = json.dumps(small_doc()) + " " * (MAX_BYTES + 1)
    rejects(text, "exceed the limit of 67108864")
    rejects(text.encode(), "bytes exceed the limit")
    path = tmp_path / "big.json"
    path.write_text(json.dumps(small_doc()) + " " * 5000)
    with pytest.raises(DocumentError, match="bytes exceed the limit of 4096 bytes"):
        load_system(path, limits=DocumentLimits(max_bytes=4096))
    assert load_system(path).kind == "controller"


def test_lone_surrogates_and_undecodable_text_are_rejected():
    # defect 1: a name "\ud800" was accepted and rclpy's logging then raised TypeError
    data = small_doc()
    data["name"] = "@@"
    rejects(json.dumps(data).replace('"@@"', '"\\ud800"'), "name: not valid Unicode text")
    data = small_doc()
    data["parameters"][0]["name"] = "@@"
    rejects(json.dumps(data).replace('"@@"', '"rho\\udfff"'), "parameters[0].name: not valid Unicode")
    data = small_doc()
    data["provenance"] = {"\ud800key": 1}
    rejects(json.dumps(data), "not valid Unicode")
    rejects(json.dumps(small_doc()).encode()[:-3] + b"\xc3\x28}", "not UTF-8 text")
    # a proper pair of surrogate escapes is one valid character
    data = small_doc()
    data["name"] = "@@"
    assert loads_system(json.dumps(data).replace('"@@"', '"\\ud83d\\ude00"')).name == "\U0001F600"


@pytest.mark.parametrize("field, value, needle", [
    ("lo", True, "parameters[0].lo: expected int/float, got bool"),
    ("hi", False, "parameters[0].hi: expected int/float, got bool"),
])
def test_booleans_are_not_numbers(field, value, needle):
    # defect 13: "lo": true was accepted as 1.0
    data = small_doc()
    data["parameters"][0][field] = value
    rejects(json.dumps(data), needle)


def test_duplicate_keys_are_rejected():
    # defect 13: duplicate keys were accepted (last wins)
    text = json.dumps(small_doc())
    rejects(text.replace('"kind": "controller"', '"kind": "plant", "kind": "controller"'), "kind: duplicate key")
    rejects(text.replace('"lo": -1.0', '"lo": -1.0, "lo": 0.5'), "lo: duplicate key")


def test_degenerate_ranges_and_dimensions_are_typed_errors():
    # defect 10: hi = 5e-324 raised LinAlgError; all-zero dimensions an IndexError downstream
    data = small_doc()
    data["parameters"][0].update(lo=0.0, hi=5e-324)
    rejects(json.dumps(data), "parameters[0]: range [0.0, 5e-324] is too narrow")
    data = small_doc()
    data["parameters"][0].update(lo=-1e300, hi=1e300)
    rejects(json.dumps(data), "parameters[0].lo: magnitude 1e+300 exceeds the limit 1e+12")
    zero = {"format": "lpv-lft-system", "version": 1, "kind": "plant", "parameters": [], "blocks": [],
            "dimensions": {"nx": 0, "nw": 0, "nu": 0, "ny": 0}, "matrices": {m: [] for m in MATRICES}}
    rejects(json.dumps(zero), "dimensions.nu: must be at least 1, got 0")


def test_entry_magnitude_limit_is_a_reader_option():
    from lpv_reduction_ros.core.document import DocumentLimits

    data = small_doc()
    data["matrices"]["Cy"][0][0] = 1e300
    text = json.dumps(data)
    assert loads_system(text).system.Cy[0, 0] == 1e300  # documents keep any finite float
    rejects(text, "matrices.Cy[0][0]: magnitude 1e+300 exceeds the limit 1e+12",
            limits=DocumentLimits(max_abs_entry=1e12))


def test_costly_well_posedness_checks_are_refused():
    data = small_doc()
    nw = 600
    data["dimensions"]["nw"] = nw
    data["blocks"] = [{"parameter": "rho_1", "size": nw}]
    data["matrices"].update(Bw=[[0.0] * nw], Cv=[[0.0]] * nw, Dvu=[[0.0]] * nw, Dyw=[[0.0] * nw],
                            Dvw=[[0.5 if i == j else 0.0 for j in range(nw)] for i in range(nw)])
    t0 = time.process_time()
    rejects(json.dumps(data), "matrices.Dvw: the well-posedness check of nw=600 channels")
    assert time.process_time() - t0 < 10.0


def test_written_documents_carry_their_content_hash_and_readers_check_it():
    from lpv_reduction_ros.core.integrity import content_sha256

    G = mass_spring_damper(n_masses=3)
    text = dumps_system(G, kind="plant", name="g")
    data = json.loads(text)
    assert data["integrity"] == {"sha256": content_sha256(data)}
    assert loads_system(text).content_sha256 == data["integrity"]["sha256"]
    tampered = json.loads(text)
    tampered["matrices"]["A"][1][0] += 1e-9
    rejects(json.dumps(tampered), "integrity.sha256: does not match the document's content")
    tampered["integrity"] = {"sha256": "nothex"}
    rejects(json.dumps(tampered), "integrity.sha256: expected 64 lower-case hex digits")
    # without the field (documents written before it) the hash is computed
    del data["integrity"]
    assert loads_system(json.dumps(data)).content_sha256 == content_sha256(data)


def test_signed_documents(tmp_path):
    from lpv_reduction_ros.core.integrity import check_integrity, read_key_file, sign_document

    key = b"0123456789abcdef-secret"
    signed = sign_document(json.dumps(small_doc()), key)
    data = json.loads(signed)
    assert check_integrity(data, key=key) == data["integrity"]["sha256"]
    assert loads_system(signed).kind == "controller"  # readers without the key check the hash only
    with pytest.raises(DocumentError, match="integrity.hmac_sha256: the signature does not match"):
        check_integrity(data, key=b"another key of 16+ bytes")
    with pytest.raises(DocumentError, match="integrity: missing"):
        check_integrity(small_doc(), key=key)
    unsigned = json.loads(dumps_system(mass_spring_damper(n_masses=2), kind="plant"))
    with pytest.raises(DocumentError, match="integrity.hmac_sha256: missing"):
        check_integrity(unsigned, key=key)
    (tmp_path / "k").write_bytes(b"short\n")
    with pytest.raises(DocumentError, match="at least 16"):
        read_key_file(tmp_path / "k")
    with pytest.raises(DocumentError, match="cannot be read"):
        read_key_file(tmp_path / "missing")


@pytest.mark.parametrize("label, text, needle", [
    ("deep", '{"format": "lpv-lft-system", "version": 1, "p": ' + "[" * 2000 + "]" * 2000 + "}", "nested deeper"),
    ("huge integer", json.dumps({**small_doc(), "parameters": [{"name": "rho_1", "lo": "@@", "hi": 1}]}).replace(
        '"@@"', "-" + "9" * 400), "integer of 400 digits"),
    ("nu 1e12", json.dumps({"format": "lpv-lft-system", "version": 1, "kind": "plant", "parameters": [], "blocks": [],
                            "dimensions": {"nx": 0, "nw": 0, "nu": 10 ** 12, "ny": 1},
                            "matrices": {m: [] for m in MATRICES}}), "exceeds the limit of 64"),
])
def test_cli_reading_a_hostile_document_exits_2_with_one_line(tmp_path, label, text, needle):
    # defect 10: RecursionError/OverflowError became exit 1 with a traceback; nu = 10**12 grew lpv-analyse to 7.6 GB
    import subprocess
    import sys

    path = tmp_path / "model.json"
    path.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.analyse", "--model", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ") and needle in proc.stderr
    assert "Traceback" not in proc.stderr

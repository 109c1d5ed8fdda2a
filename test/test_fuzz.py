"""Property-based fuzzing of the document loader, the controller node's validator and the config loaders (issue 13).

For every generated input (test/fuzz_cases.py) the target either accepts a document that satisfies
every rule of the format, re-checked independently (fuzz_cases.accepted_is_valid), or raises
DocumentError; nothing else may escape. The config loaders (test/fuzz_config_cases.py: reduction,
synthesis and demo configs, node parameter files) accept a config that keeps the rules of
docs/configuration.md, re-checked independently, or raise a typed error (LPVError). The budget is bounded for CI (about a minute in all, the
examples derandomised so that every run tries the same cases); bench/bench_fuzz.py runs a larger
budget and writes bench/results/fuzz.md.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from fuzz_cases import ISSUE_CASES_NAMES, TARGETS, accepted_is_valid, classify, issue_cases, mutated_documents, texts
from fuzz_cases import CONTROLLER_BASES
from fuzz_config_cases import CONFIG_TARGETS, accepted_config_is_valid, classify_config, config_texts, mutated_configs
from hypothesis import strategies as st

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _check(target_name: str, text) -> None:
    verdict, result = classify(TARGETS[target_name], text)
    assert verdict != "untyped", f"{type(result).__name__}: {result} for {text[:300]!r}"
    if verdict == "accepted":
        broken = accepted_is_valid(target_name, text, result)
        assert not broken, f"{broken}: {text[:300]!r}"


@pytest.mark.parametrize("target", sorted(TARGETS))
@FUZZ
@given(text=texts())
def test_arbitrary_text(target, text):
    _check(target, text)


@FUZZ
@given(case=mutated_documents())
def test_mutated_documents_loader(case):
    _check("document loader", case[1])


@FUZZ
@given(case=mutated_documents(CONTROLLER_BASES))
def test_mutated_documents_controller_validator(case):
    _check("controller validator", case[1])


@pytest.mark.parametrize("name", ISSUE_CASES_NAMES)
def test_issue_cases_are_typed_errors_for_the_controller(name):
    text = issue_cases()[name]
    for target in TARGETS:
        _check(target, text)
    verdict, _ = classify(TARGETS["controller validator"], text)
    assert verdict == "typed", name


# ---------------------------------------------------------------------------------------------
# Config loaders (a smaller budget: each case writes a file and reads it as the tools do)

CONFIG_FUZZ = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                       suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _check_config(target_name: str, text) -> None:
    verdict, result = classify_config(CONFIG_TARGETS[target_name], text)
    assert verdict != "untyped", f"{type(result).__name__}: {result} for {text[:300]!r}"
    if verdict == "accepted":
        broken = accepted_config_is_valid(target_name, text, result)
        assert not broken, f"{broken}: {text[:300]!r}"


@pytest.mark.parametrize("target", sorted(CONFIG_TARGETS))
@CONFIG_FUZZ
@given(text=config_texts())
def test_config_loaders_arbitrary_text(target, text):
    _check_config(target, text)


@pytest.mark.parametrize("target", sorted(CONFIG_TARGETS))
@CONFIG_FUZZ
@given(data=st.data())
def test_config_loaders_mutated_configs(target, data):
    _check_config(target, data.draw(mutated_configs(target)))

"""The named mutations of ``scripts/mutate.py`` follow the code: each one's snippet is
in its file (a renamed module or an edited line makes a mutation stale, which the
mutation run reports but only when someone runs it), and each test it names exists."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _mutate_module():
    spec = importlib.util.spec_from_file_location("mutate_script", REPO / "scripts" / "mutate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


NAMED = _mutate_module().NAMED


@pytest.mark.parametrize("mutation", NAMED, ids=[m.name for m in NAMED])
def test_a_named_mutation_applies_to_its_file_and_names_tests_that_exist(mutation):
    path = REPO / mutation.path
    assert path.is_file(), f"{mutation.name}: {mutation.path} does not exist"
    text = path.read_text()
    mutated = mutation.apply(text)
    assert mutated is not None, f"{mutation.name}: its snippet is not in {mutation.path}"
    assert mutated != text, f"{mutation.name}: the mutation changes nothing"
    assert mutation.tests, f"{mutation.name}: no test is named to catch it"
    for target in mutation.tests:
        file, _, node = target.partition("::")
        test_file = REPO / file
        assert test_file.is_file(), f"{mutation.name}: {file} does not exist"
        if node:
            function = node.split("[")[0].split("::")[-1]
            assert re.search(rf"^def {re.escape(function)}\(", test_file.read_text(), re.M), \
                f"{mutation.name}: {file} has no test {function}"


def test_the_names_are_unique():
    names = [m.name for m in NAMED]
    assert len(names) == len(set(names))

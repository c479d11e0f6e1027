"""The ``>>>`` examples in the environment's docstrings run and print what they say."""

import doctest

import pytest

import dzenv.env
import dzenv.vector
import dzenv.wrappers

# Every public view and the vector env must carry an example, so a reader can start from it.
DOCUMENTED = {
    dzenv.env: ("DisasterZoneEnv",),
    dzenv.wrappers: ("FlatObservation", "SymbolicObservation", "StateKeyObservation",
                     "EgocentricObservation"),
    dzenv.vector: ("DisasterZoneVectorEnv",),
}


@pytest.mark.parametrize("module", list(DOCUMENTED), ids=lambda m: m.__name__)
def test_docstring_examples_pass(module):
    finder = doctest.DocTestFinder()
    tests = {t.name.rsplit(".", 1)[-1]: t for t in finder.find(module) if t.examples}
    missing = [name for name in DOCUMENTED[module] if name not in tests]
    assert not missing, f"{module.__name__}: no docstring example in {missing}"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in tests.values():
        runner.run(test)
    results = runner.summarize(verbose=False)
    assert results.failed == 0
    assert results.attempted >= len(DOCUMENTED[module])

"""The ``Examples:`` of the public docstrings run and print what they show, and so does the API
reference's quick start (``docs/api/quickstart.rst``)."""
import doctest
import importlib
import logging
from pathlib import Path

import pytest

MODULES = ["ks_torchrl.solver.grid", "ks_torchrl.solver.actuation", "ks_torchrl.solver.solver",
           "ks_torchrl.plant.initial", "ks_torchrl.envs.ks", "ks_torchrl.envs.burgers", "ks_torchrl.plant.symmetry",
           "ks_torchrl.transforms.noise", "ks_torchrl.transforms.delay", "ks_torchrl.agents.linear",
           "ks_torchrl.agents.param_noise", "ks_torchrl.agents.nstep", "ks_torchrl.agents.apg",
           "ks_torchrl.analysis.optimal", "ks_torchrl.plant.plant", "ks_torchrl.envs.gym", "ks_torchrl.pipeline.run",
           "ks_torchrl.pipeline.stages.ddpg", "ks_torchrl.pipeline.stages.apg", "ks_torchrl.pipeline.stages.shac",
           "ks_torchrl.pipeline.stages.distill", "ks_torchrl.pipeline.schema", "ks_torchrl.pipeline.config",
           "ks_torchrl.pipeline.shipped", "ks_torchrl.pipeline.progress", "ks_torchrl.pipeline.starts",
           "ks_torchrl.pipeline.faults", "ks_torchrl.agents.mpc", "ks_torchrl.agents.dagger",
           "ks_torchrl.agents.shac", "ks_torchrl.agents.mhe", "ks_torchrl.envs.spectral", "ks_torchrl.envs.systems",
           "ks_torchrl.envs.make", "ks_torchrl.transforms.symmetry", "ks_torchrl.pipeline.evaluate"]
QUICKSTART = Path(__file__).resolve().parent.parent / "docs" / "api" / "quickstart.rst"


def run_examples(tests, what: str) -> None:
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    examples = sum(len(t.examples) for t in tests)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert examples > 0, f"no examples found in {what}"
    assert result.failed == 0, f"{result.failed} of {examples} examples failed in {what}"


@pytest.fixture(autouse=True)
def quiet_torchrl(monkeypatch):
    # torchrl's INFO lines (check_env_specs) go to its own stream handler, not the example's output
    monkeypatch.setattr(logging.getLogger("torchrl"), "disabled", True)


@pytest.mark.parametrize("name", MODULES)
def test_examples(name):
    module = importlib.import_module(name)
    run_examples(doctest.DocTestFinder(exclude_empty=True).find(module, globs={**vars(module)}), name)


def test_quick_start_of_the_api_reference():
    text = QUICKSTART.read_text()
    run_examples([doctest.DocTestParser().get_doctest(text, {}, "quickstart", str(QUICKSTART), 0)], QUICKSTART.name)

"""The ``Examples:`` of the public docstrings run and print what they show."""
import doctest
import importlib
import logging

import pytest

MODULES = ["ks_torchrl.solver.grid", "ks_torchrl.solver.actuation", "ks_torchrl.solver.solver",
           "ks_torchrl.plant.initial", "ks_torchrl.envs.ks", "ks_torchrl.envs.burgers", "ks_torchrl.plant.symmetry",
           "ks_torchrl.transforms.noise", "ks_torchrl.transforms.delay", "ks_torchrl.agents.linear",
           "ks_torchrl.agents.param_noise", "ks_torchrl.agents.nstep", "ks_torchrl.agents.apg", "ks_torchrl.analysis.optimal",
           "ks_torchrl.plant.plant", "ks_torchrl.envs.gym", "ks_torchrl.pipeline.run", "ks_torchrl.pipeline.train",
           "ks_torchrl.pipeline.faults", "ks_torchrl.agents.mpc", "ks_torchrl.agents.dagger", "ks_torchrl.pipeline.distill",
           "ks_torchrl.agents.shac", "ks_torchrl.agents.mhe", "ks_torchrl.envs.spectral", "ks_torchrl.envs.systems",
           "ks_torchrl.envs.make", "ks_torchrl.transforms.symmetry", "ks_torchrl.pipeline.evaluate"]


@pytest.mark.parametrize("name", MODULES)
def test_examples(name, monkeypatch):
    module = importlib.import_module(name)
    # torchrl's INFO lines (check_env_specs) go to its own stream handler, not the example's output
    monkeypatch.setattr(logging.getLogger("torchrl"), "disabled", True)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    globs = {**vars(module)}
    tests = finder.find(module, globs=globs)
    examples = sum(len(t.examples) for t in tests)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert examples > 0, f"no examples found in {name}"
    assert result.failed == 0, f"{result.failed} of {examples} examples failed in {name}"

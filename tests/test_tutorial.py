"""The tutorial's code runs as written."""
import re
from pathlib import Path

import pytest

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial.md"


@pytest.mark.parametrize("block, system, run", [(0, "swift_hohenberg", "tutorial"),
                                               (1, "swift_hohenberg_box", "tutorial_box")])
def test_tutorial_code_runs_and_trains(tmp_path, monkeypatch, capsys, block, system, run):
    blocks = re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), flags=re.S)
    assert len(blocks) == 2
    code = blocks[block]
    assert len([line for line in code.splitlines() if line.strip() and not line.strip().startswith("#")]) <= 50
    monkeypatch.chdir(tmp_path)
    try:
        exec(compile(code, str(TUTORIAL), "exec"), {"__name__": "tutorial"})
        out = capsys.readouterr().out
        assert re.search(r"\d+/3 successes", out)
        assert (tmp_path / "runs" / run / "smoke" / "policy.pt").exists()
    finally:
        from ks_torchrl.envs import SYSTEMS
        SYSTEMS.pop(system, None)

"""The tutorial's code runs as written."""
import re
from pathlib import Path

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial.md"


def test_tutorial_code_runs_and_trains(tmp_path, monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), flags=re.S)
    assert len(blocks) == 1
    code = blocks[0]
    assert len([line for line in code.splitlines() if line.strip() and not line.strip().startswith("#")]) <= 50
    monkeypatch.chdir(tmp_path)
    try:
        exec(compile(code, str(TUTORIAL), "exec"), {"__name__": "tutorial"})
        out = capsys.readouterr().out
        assert re.search(r"\d+/3 successes", out)
        assert (tmp_path / "runs" / "tutorial" / "smoke" / "policy.pt").exists()
    finally:
        from ks_torchrl.envs import SYSTEMS
        SYSTEMS.pop("swift_hohenberg", None)

"""The package as a cluster node gets it: a wheel, installed into a fresh venv, run outside the
repository. It must hold every command's data (the recipes, the shipped policies and solutions,
the per-start references), and say which version made a run where there is no git checkout.

The fresh venv takes the pinned stack from this venv (a ``.pth`` line naming its site-packages,
which does not run this venv's own ``.pth`` files, so the editable install of the repository is
not on its path); installing the pinned torch again would take minutes."""
import json
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(300)


def _source_tree(dest: Path) -> Path:
    """What a clone holds for the build (the package, its metadata, the references the package
    links to), copied so that the build writes nothing into the repository."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "ks_torchrl", dest / "ks_torchrl", symlinks=True, ignore=ignore)
    shutil.copytree(ROOT / "docs" / "optimal", dest / "docs" / "optimal")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dest / name)
    return dest


def test_an_installed_wheel_has_the_recipes_and_trains_outside_the_repository(tmp_path):
    source = _source_tree(tmp_path / "src")
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(tmp_path / "dist"), str(source)], capture_output=True, text=True, timeout=240)
    assert built.returncode == 0, built.stderr[-3000:]
    wheel, = (tmp_path / "dist").glob("ks_torchrl-*.whl")
    fresh = tmp_path / "fresh"
    venv.create(fresh, with_pip=False)
    py = fresh / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "pinned_stack.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q",
                              str(wheel)], capture_output=True, text=True, timeout=240)
    assert install.returncode == 0, install.stderr[-3000:]

    away = tmp_path / "elsewhere"
    away.mkdir()
    # where its import finds the package (without running it: the commands below do)
    find = "import importlib.util; print(importlib.util.find_spec('ks_torchrl').origin)"
    where = subprocess.run([str(py), "-c", find], capture_output=True, text=True, cwd=away, check=True).stdout.strip()
    assert where.startswith(str(site)), where   # the wheel's copy, not the repository's
    names = {p.stem for p in (site / "ks_torchrl" / "recipes").glob("*.yaml")}
    assert {p.stem for p in (ROOT / "recipes").glob("*.yaml")} == names and "paper" in names
    assert (site / "ks_torchrl" / "data" / "optimal" / "E1_best_n128.json").is_file()

    # a recipe read from the package (smoke, on its base recipe), trained and evaluated outside the repository
    cli = fresh / "bin" / "ks-torchrl"
    train = subprocess.run([str(cli), "train", "recipe=smoke", f"run_dir={away / 'runs'}", "logger.backend=none",
                            "--json"], capture_output=True, text=True, cwd=away, timeout=240)
    assert train.returncode == 0, train.stderr[-3000:]
    result = json.loads(train.stdout)
    assert result["frames"] == 400 and result["commit"].startswith("ks_torchrl ")
    assert (away / "runs" / "smoke" / "policy.pt").is_file()

"""The package as pip builds it: a wheel, installed in a fresh venv outside the checkout.

An editable install finds every module through the checkout, so it hides a wheel that
lacks a sub-package (``sim.wire`` was missing from it once, and ``vesselguide sitl``
failed from every real install). Here the wheel is built from a copy of the project,
installed with ``--no-deps`` into a new venv whose only other packages are this
environment's third-party ones (a ``.pth`` line, so nothing is downloaded and the
checkout is not on the path), and a short lockstep ``sitl`` runs from it in a folder of
its own. ``.ci/run`` also installs the wheel with its dependencies from the registry.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("controller", "sim", "bridge", "benchmarks")

pytestmark = pytest.mark.slow


def _project_modules() -> set[str]:
    return {p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                        "--no-build-isolation", "--disable-pip-version-check", str(src),
                        "-w", str(out)], capture_output=True, text=True, timeout=300)
    if r.returncode != 0 and "No module named" in r.stderr:  # no setuptools/wheel here
        pytest.skip(f"cannot build a wheel in this environment: {r.stderr.strip()[-200:]}")
    assert r.returncode == 0, r.stderr
    (whl,) = out.glob("vesselguide-*.whl")
    return whl


def test_the_wheel_holds_every_module_of_the_project_and_nothing_else(wheel):
    with zipfile.ZipFile(wheel) as z:
        shipped = {n for n in z.namelist() if n.endswith(".py")}
    assert shipped == _project_modules(), (
        f"missing from the wheel: {sorted(_project_modules() - shipped)[:10]}; "
        f"not ours: {sorted(shipped - _project_modules())[:10]}")
    assert not any(n.startswith("tests/") for n in shipped)


def test_a_sitl_run_from_the_installed_wheel(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.check_output(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True)
        .strip())
    # this environment's third-party packages, after the venv's own (so the wheel wins);
    # a .pth line adds the folder without running the editable finder it holds
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet",
                        "--no-deps", "--disable-pip-version-check", str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(ROOT / "configs" / "paper.toml", run_dir / "paper.toml")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    where = subprocess.check_output(
        [py, "-c", "import bridge.cli.main, sim.wire.codecs; print(bridge.cli.main.__file__)"],
        cwd=run_dir, env=env, text=True).strip()
    assert Path(where).is_relative_to(site), f"bridge imported from {where}, not the wheel"
    r = subprocess.run([env_dir / "bin" / "vesselguide", "sitl", "paper.toml", "--duration",
                        "10", "--out", "run.csv", "--summary", "summary.json", "--log",
                        "run.tlog"], cwd=run_dir, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = (run_dir / "run.csv").read_text().splitlines()
    assert len(rows) > 5 and summary["duration_s"] == pytest.approx(10.0, abs=1.0)

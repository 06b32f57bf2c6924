import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
sys.path.insert(0, str(Path(__file__).resolve().parent))  # for tests/reference.py


@pytest.fixture(scope="session")
def paper_config():
    from sim.config import load
    return load(PAPER)


@pytest.fixture(scope="session")
def paper(paper_config):
    return paper_config.scenario


@pytest.fixture(scope="session")
def continuous_run(paper):
    """The paper example, 600 s, plant and controller integrated together (reference)."""
    from sim.runner import Mode, run
    return run(paper, mode=Mode.CONTINUOUS, duration_s=600.0, sample_period_s=1.0)


@pytest.fixture(scope="session")
def sampled_run(paper):
    """The paper example, 600 s, plant RK4 at 100 Hz, controller at 20 Hz with ZOH."""
    from sim.runner import Mode, run
    return run(paper, mode=Mode.SAMPLED, duration_s=600.0, sample_period_s=1.0)

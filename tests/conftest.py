import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
sys.path.insert(0, str(Path(__file__).resolve().parent))  # for tests/reference.py


#: Files whose tests depend on the wall clock: realtime runs, firmware at a speedup (its
#: physics does not wait for the bridge), ground stations on their own clocks, timing
#: benchmarks, floods. They are marked ``serial``: `make test` runs them after the rest
#: (`-m serial`), so a worker of the CPU-bound part never competes with them for the two
#: cores. They mostly wait on a clock (1.4-1.5 of the 2 cores busy in two measured runs),
#: so they run three at a time (`-n 3`), with each other only; one that fails there is run
#: again alone, once (the Makefile's `test`). Lockstep runs are deterministic and run in
#: the first part (`-n 2 -m "not serial"`).
SERIAL_FILES = frozenset({
    "test_faults.py", "test_sitl_interrupts.py", "test_plant_endpoint.py",
    "test_hostile.py", "test_benchmarks.py", "test_signing.py",
    "test_link.py", "test_bridge_daemon.py", "test_mavproxy.py", "test_mavsdk.py",
    "test_ardupilot.py", "test_ardusub_mission.py", "test_calibration.py",
    "test_walkthrough.py", "test_ardurover_firmware.py", "test_stock.py",
    "test_firmware_faults.py",
    "test_firmware_restart.py",
})
#: A test marked ``lockstep`` in one of those files waits on no clock (deterministic,
#: CPU-bound): it runs in the first part.
#: Files whose lockstep runs go in parallel, but whose realtime tests (named so) do not.
REALTIME_NAMED = frozenset({"test_sitl.py"})
#: Module-scoped fixtures that cost seconds (a SITL run, a benchmark run): under
#: `--dist loadgroup` the tests that use one go to the same worker, so it is made once
#: per run, not once per worker; xdist starts these groups first.
SHARED_FIXTURES = frozenset({"float_sitl", "sitl_log", "quick", "paper_run", "inline",
                             "wheel", "oracle_rows", "unsigned_run"})
#: The longest files (measured), started first so that no worker is left finishing one
#: long test alone at the end; the rest keep their order.
LONG_FIRST = ("test_faults.py", "test_firmware_faults.py", "test_mavproxy.py", "test_stock.py",
              "test_ardurover_firmware.py", "test_walkthrough.py", "test_benchmarks.py",
              "test_batch.py", "test_hostile_core.py",
              "test_replay.py", "test_sitl.py", "test_observer.py", "test_replay_gcs.py",
              "test_disturbance.py", "test_report.py", "test_calibration.py",
              "test_signing.py", "test_hostile.py", "test_ardupilot.py")


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name
        if item.get_closest_marker("lockstep") is None and (
                name in SERIAL_FILES or (name in REALTIME_NAMED and "realtime" in item.name)):
            item.add_marker(pytest.mark.serial)
        shared = SHARED_FIXTURES.intersection(getattr(item, "fixturenames", ()))
        if shared:
            item.add_marker(pytest.mark.xdist_group(f"{name}:{min(shared)}"))
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable


def firmware_dir_or_skip(autopilot: str = "ardusub") -> Path:
    """The ArduPilot SITL folder (``$VESSELGUIDE_ARDUPILOT_DIR``, else ``../shared/
    ardupilot-sitl``: :func:`bridge.sitl.firmware.default_dir`) if its ``bin/<autopilot>``
    passes :func:`bridge.sitl.firmware.firmware_binary`'s check; else the test is skipped
    with that check's reason."""
    from bridge.sitl.firmware import FirmwareError, default_dir, firmware_binary
    d = default_dir()
    try:
        firmware_binary(d, autopilot)
    except FirmwareError as exc:
        pytest.skip(str(exc))
    return d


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

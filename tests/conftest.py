"""Shared fixtures: the validated default params."""

import pytest

from foundation.params import load_gait, load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture(scope="session")
def gait_params():
    return load_gait()


# ``make test`` runs the suite on two workers (pytest-xdist, ``--dist loadgroup``). The tests
# that keep real time (real processes and sockets, the 200 Hz loop on the emulator, MAVSDK and
# MAVProxy against the served stub) share one group, so they run one after another on one
# worker, as they would alone, while the other worker takes the computations. The sweeps on a
# process pool and on a local Ray, which take both cores while they run, join that group too.
REAL_TIME = (
    "tests/e2e/",
    "tests/companion/test_body.py",
    "tests/companion/leg_loop/",
    "tests/companion/servo/test_servo_driver.py",
    "tests/mav_sim_stub/dynamixel/",
    "tests/mav_sim_stub/fc/test_mavsdk.py",
    "tests/morphogear/test_client.py",          # MAVSDK against the router and the real-time FC stub
    "tests/mav_sim_stub/fc/test_mavproxy.py",
    "tests/mav_sim_stub/experiments/test_sweep_runs.py",
    "tests/mav_sim_stub/experiments/test_identify.py",
    "tests/mav_sim_stub/experiments/test_trials_pool.py",   # a two-process pool, as the sweeps'
)


def pytest_collection_modifyitems(config, items):
    root = config.rootpath
    for item in items:
        rel = item.path.relative_to(root).as_posix()
        if rel.startswith(REAL_TIME):
            item.add_marker(pytest.mark.xdist_group("real_time"))


def _plain(value):
    """A property value as a plain Python value (pytest-xdist sends reports between processes
    with execnet, which refuses numpy scalars)."""
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    item = getattr(value, "item", None)
    return item() if callable(item) else str(value)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    report.user_properties = [(str(k), _plain(v)) for k, v in report.user_properties]

"""Test set-up: DDS on loopback, a ROS domain of this run's own, rclpy initialised once."""
from __future__ import annotations

import os

import pytest

# Before any rclpy import creates a participant: keep discovery on this machine and away from
# other runs (a domain from the pid, unless the caller chose one). pytest-xdist's workers
# inherit the controller's domain: each moves to one of its own beside it (gw0 +1, gw1 +2).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 80))
if (_worker := os.environ.get('PYTEST_XDIST_WORKER', '')).startswith('gw'):
    os.environ['ROS_DOMAIN_ID'] = str(int(os.environ['ROS_DOMAIN_ID']) + 1 + int(_worker[2:]))

# (imported only now: the DDS settings above come first)
from ehs_episodes import forked
from ehs_episodes.dds_shm import clean_dead_segments

clean_dead_segments()  # what earlier runs' killed processes left
# The CLI too, forked from the server the graphs' nodes are (tests/cli_process.py).
forked.preload('ehs_app.cli')


@pytest.fixture(scope='session')
def ros():
    """rclpy initialised for the session (the graph tests' runner node lives in it)."""
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def context():
    """A context of the test's own, destroyed after it with every node the test dropped."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    _release_dropped_nodes()
    rclpy.try_shutdown(context=ctx)
    ctx.destroy()


def _release_dropped_nodes() -> None:
    # A node whose constructor refused its parameters has already created its publishers
    # (a bridge refused for its key holds /ehs/measurement), and nodes sit in reference cycles:
    # until the collector frees them, their endpoints stay in the ROS graph and a later graph
    # in this domain counts a second plant.
    import gc
    gc.collect()


@pytest.fixture(autouse=True)
def _dropped_nodes_released(request):
    """After a test with in-process nodes, release the ones it dropped (see above)."""
    yield
    if 'ros' in request.fixturenames:
        _release_dropped_nodes()


# Test tiers (pytest.ini): a test marked with one keeps it; a module below has one for all its
# tests; elsewhere a test that takes the ``ros`` or ``nodes`` fixture gets its module's ROS tier
# (``node`` unless listed) and every other test is ``pure``.
TIERS = ('pure', 'node', 'graph')
WHOLE_MODULE_TIER = {'test_cli': 'graph', 'test_faults': 'graph', 'test_graph': 'graph',
                     'test_interrupt': 'graph', 'test_realtime': 'graph', 'test_bridge': 'node',
                     'test_nodes': 'node'}
ROS_TIER = {'test_replay': 'graph', 'test_tuning': 'graph'}  # their ROS tests start processes
# Judged on what a realtime link delivered (pytest.ini's ``serial``): ./ehs test runs them
# alone, after the rest, not beside a second worker (the commissioning's fit over the bridge
# came out 8 % off once with two workers and a busy core; it allows 3 %).
SERIAL_MODULES = {'test_commission', 'test_realtime'}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.module.__name__.rpartition('.')[2] in SERIAL_MODULES:  # type: ignore[attr-defined]
            item.add_marker(pytest.mark.serial)
        if any(item.get_closest_marker(t) for t in TIERS):
            continue
        module = item.module.__name__.rpartition('.')[2]  # type: ignore[attr-defined]
        tier = WHOLE_MODULE_TIER.get(module)
        if tier is None:
            uses_ros = {'ros', 'nodes'} & set(getattr(item, 'fixturenames', ()))
            tier = ROS_TIER.get(module, 'node') if uses_ros else 'pure'
        item.add_marker(getattr(pytest.mark, tier))

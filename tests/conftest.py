"""Shared fixtures: every test that talks DDS gets its own ROS domain, localhost only; a test
that starts node processes must be marked ``graph`` (``make test-fast`` leaves those out)."""

import os
import re
import subprocess
from collections import Counter

import pytest

from cndsc_tools import supervision
from cndsc_tools.supervision import DomainLease, ros_environment


@pytest.fixture
def ros_env():
    """Environment for child processes: a leased ROS_DOMAIN_ID, localhost discovery."""
    with DomainLease() as lease:
        yield ros_environment(lease.domain_id)


@pytest.fixture(autouse=True)
def _no_inherited_domain(monkeypatch):
    """Tests never fall back to the default domain 0 or the user's own domain."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' in os.environ:
        monkeypatch.delenv('ROS_DOMAIN_ID')


#: Modules that are ROS node processes when started with ``python -m``.
NODE_MODULE = re.compile(r'^cndsc_\w+\.(\w+_node|replay)$')


@pytest.fixture(autouse=True)
def _graph_tests_are_marked(request, monkeypatch):
    """A test outside the graph tier that starts a node process (supervised, or directly with
    ``python -m <node module>``) fails at once; supervised stub processes that are no node
    may run there."""
    if request.node.get_closest_marker('graph'):
        return

    def refuse(*_args, **_kwargs):
        raise AssertionError(f'{request.node.nodeid} starts node processes: mark it '
                             'pytest.mark.graph')
    child = supervision.Child.__init__

    def checked_child(self, name, role, command, *rest, **kwargs):
        # A supervised command naming a cndsc module or a node script (also inside a launch
        # prefix's command line) is a node; a plain stub process is not.
        if any('cndsc_' in str(arg) or '_node' in str(arg) for arg in command):
            refuse()
        child(self, name, role, command, *rest, **kwargs)
    monkeypatch.setattr(supervision.Child, '__init__', checked_child)
    popen = subprocess.Popen.__init__

    def checked_popen(self, args, *rest, **kwargs):
        if not isinstance(args, (str, bytes)) and any(
                NODE_MODULE.match(str(arg)) for arg in args):
            refuse()
        popen(self, args, *rest, **kwargs)
    monkeypatch.setattr(subprocess.Popen, '__init__', checked_popen)


def _tier(item):
    """0 for a build test, 1 for a graph or slow one, 2 for the rest."""
    if item.get_closest_marker('build'):
        return 0
    return 1 if item.get_closest_marker('graph') or item.get_closest_marker('slow') else 2


def pytest_collection_modifyitems(items):
    """Modules with the longest tests first: build, then graph and slow ones (those with more
    such tests first), then the rest (more tests first). Side-by-side test processes (make
    test; the Makefile keeps this order, --no-loadscope-reorder) then share the long modules
    and end together on the short ones; within a module the order stays as written."""
    tier: dict[str, int] = {}
    long_tests: Counter[str] = Counter()
    tests: Counter[str] = Counter()
    for item in items:
        module = item.nodeid.split('::')[0]
        tier[module] = min(tier.get(module, 2), _tier(item))
        long_tests[module] += _tier(item) < 2
        tests[module] += 1

    def order(item):
        module = item.nodeid.split('::')[0]
        return tier[module], -long_tests[module], -tests[module]
    items.sort(key=order)

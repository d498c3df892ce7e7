"""Shared test configuration.

* Hypothesis runs derandomized (seeded from the test itself), so a CI run is
  reproducible; the profile 'thorough' (HYPOTHESIS_PROFILE=thorough) searches more.
* ``ros_env`` gives each integration test its own ROS_DOMAIN_ID and keeps DDS on
  loopback; subprocesses get the whole environment (the ROS wheels re-exec Python
  to set LD_LIBRARY_PATH, so a clean environment would break them).
"""
import itertools
import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile('ci', derandomize=True, max_examples=200, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile('thorough', derandomize=False, max_examples=5000, deadline=None)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

# Domain ids 1..100 (Linux: ids <= 101 keep the DDS port range valid). Spread by
# pid so two pytest runs on one machine are unlikely to collide.
_domain_ids = itertools.count()


def next_domain_id() -> int:
    return 1 + (os.getpid() * 7 + next(_domain_ids)) % 100


@pytest.fixture
def ros_env():
    """Environment for a test's ROS processes: unique domain, localhost only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(next_domain_id())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env

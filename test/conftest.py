"""Shared test configuration.

* Hypothesis runs derandomized (seeded from the test itself), so a CI run is
  reproducible; the profile 'thorough' (HYPOTHESIS_PROFILE=thorough) searches more.
* ``ros_env`` gives each integration test its own ROS_DOMAIN_ID and keeps DDS on
  loopback (the pytest process itself starts with the project's middleware settings); subprocesses get the whole environment (the ROS wheels re-exec Python
  to set LD_LIBRARY_PATH, so a clean environment would break them).
"""
import fcntl
import os
import tempfile

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile('ci', derandomize=True, max_examples=200, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile('thorough', derandomize=False, max_examples=5000, deadline=None)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))

# The middleware settings of the project's own processes (quad_ros.common
# default_ros_environment: localhost discovery, the Fast DDS profile with a 50 ms
# heartbeat) for the test's in-process nodes too: a test publisher stands for a node of
# the stack. Without the profile, a sample lost in transport on a busy machine was
# repaired only at Fast DDS's 3 s heartbeat, holding every later sample of that reliable
# stream back (seen: a recorder killed 1 s after such a loss had received nothing
# since it, though it flushed every 0.5 s).
from quad_ros.common import default_ros_environment  # noqa: E402

default_ros_environment()

# Domain ids 1..100 (Linux: ids <= 101 keep the DDS port range valid). Several test
# runs may share a machine (a soak run beside the suite, two checkouts): an id is only
# handed out when no live process has it in its environment (/proc/*/environ) and no
# other test run holds its lock file (flock; a run holds the locks of its latest
# _HOLD ids, so that the moment between choosing an id and starting the processes,
# and an in-process probe on it, are covered without starving other runs).
_LOCK_DIR = os.path.join(tempfile.gettempdir(), 'quad_flight_ros_domains')
# 45: two runs side by side hold at most 90 of the 100 ids. With 20, a run that had
# allocated 20 more ids since released the lock of an id whose in-process nodes (no trace
# in /proc/*/environ) were still alive, and the other run took it (seen with two
# fresh-clone suites side by side: a foreign /imu subscriber in a start-gate test).
_HOLD = 45
_held: dict = {}     # id -> fd, oldest first
_cursor = [os.getpid() * 7]


# This process's own rclpy contexts: an in-process node leaves no trace in /proc/*/environ,
# and one still alive (a module-scoped fixture's probe, say) on an id whose lock this run
# has since released would meet the next test given that id (seen twice: a second /odom
# publisher in test_recorder's channel metadata). Every Context.init is noted, and an id
# stays busy while a context on it is ok(). Strong references: a context never shut down
# can be collected while an executor never shut down keeps its participant alive (a
# loaded CI run: another test's 'tester' node still publishing /motor_speeds on the id).
_contexts: list = []    # every rclpy Context this process initialised and has not seen shut


def _track_contexts() -> None:
    from rclpy.context import Context
    real_init = Context.init
    if getattr(real_init, '_quad_flight_tracked', False):
        return

    def init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        _contexts.append(self)
    init._quad_flight_tracked = True
    Context.init = init


_track_contexts()


def _ids_of_live_contexts() -> set:
    busy = set()
    for ctx in list(_contexts):
        try:
            if ctx.ok():
                busy.add(ctx.get_domain_id())
                continue
        except Exception:  # noqa: BLE001 - a context half torn down: not in use
            pass
        _contexts.remove(ctx)
    return busy


def _ids_in_use() -> set:
    busy = _ids_of_live_contexts()
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/environ', 'rb') as f:
                env = f.read()
        except OSError:
            continue
        i = env.find(b'ROS_DOMAIN_ID=')
        if i >= 0 and (i == 0 or env[i - 1] == 0):
            value = env[i + len(b'ROS_DOMAIN_ID='):].split(b'\0', 1)[0]
            if value.isdigit():
                busy.add(int(value))
    return busy


def _lock(d: int) -> bool:
    if d in _held:
        return True
    os.makedirs(_LOCK_DIR, exist_ok=True)
    fd = os.open(os.path.join(_LOCK_DIR, f'{d}.lock'), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _held[d] = fd
    while len(_held) > _HOLD:
        os.close(_held.pop(next(iter(_held))))
    return True


def next_domain_id() -> int:
    busy = _ids_in_use()
    for k in range(100):
        d = 1 + (_cursor[0] + k) % 100
        if d not in busy and _lock(d):
            _cursor[0] += k + 1
            return d
    raise RuntimeError('no free ROS_DOMAIN_ID in 1..100: live processes or other test '
                       'runs hold them all')


@pytest.fixture
def ros_env():
    """Environment for a test's ROS processes: unique domain, localhost only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(next_domain_id())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env

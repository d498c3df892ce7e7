"""Node plumbing shared by every quad_flight node: the middleware defaults, the main
runner (signals, executor, orderly teardown) and a throttled rejection counter.
Parameters are declared from one table by quad_ros.params.

Executor (measured on this machine, rclpy 7.1.6 / Fast DDS wheels, a two-process
Odometry -> JointState ping-pong): ``rclpy.experimental.EventsExecutor`` gave
2150-3550 round trips/s against 1190-1460 for ``SingleThreadedExecutor`` at half
the CPU time. Its ``spin()`` is broken in these wheels: it never runs timers or
delivers messages, burns ~20 % CPU and ignores SIGINT. ``spin_once(timeout)``
works (timers, subscriptions, services, parameter services, shutdown), so
:func:`spin_node` loops over ``spin_once``. ``QUAD_FLIGHT_EXECUTOR=single`` selects
the SingleThreadedExecutor instead.

Signals: rclpy's own SIGINT/SIGTERM handling (rclpy.init's default
SignalHandlerOptions.ALL) shuts every context down from a helper thread at once
and, for SIGINT, also lets Python raise KeyboardInterrupt in the main thread. A
callback running at that moment (the sim publishes several messages per command)
then fails with "publisher's context is invalid" or KeyboardInterrupt, and the
executor logs a FATAL "Exception in '...' callback" traceback (seen with the
EventsExecutor; the exit status could even become 1). :func:`run_node` therefore
calls rclpy.init with SignalHandlerOptions.NO and installs handlers that only
*request* the stop (:class:`StopRequest`): the spin loop ends between callbacks,
then the node is destroyed and the context shut down in order. A signal while
blocked in spin_once wakes it at once: signal.set_wakeup_fd points at a pipe read
by a small thread, which gives the executor a no-op task (spin_once returns after
running it; executor.wake() alone does not end a spin_once). Further SIGINT/SIGTERM
during the orderly shutdown are ignored (a launch system and the terminal may each
deliver one); SIGKILL still ends a hung process. Measured: the spin loop ends
0.6-7 ms after the signal, idle or busy, with either executor.
"""
from __future__ import annotations

import gc
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from quad_ros.params import ParamSpec, StartupError, parameter_help

__all__ = ['default_localhost_discovery', 'default_ros_environment', 'RejectionCounter', 'StopRequest', 'install_early_stop',
           'freeze_startup_objects', 'spin_node', 'run_node', 'DISCOVERY_ENV',
           'TeardownGuard', 'TEARDOWN_TIMEOUT_S', 'flush_publishers',
           'FLUSH_TIMEOUT_S', 'STACKS_SIGNAL']

DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'


def default_localhost_discovery() -> str:
    """Keep DDS discovery on this host unless the user chose otherwise: set
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST if it is unset (or empty). Must run
    before rclpy.init(): rcl reads the variable there (os.environ writes go to the C
    environment through putenv, so rmw sees them; tested in test_dynamics_node).
    Returns the value in force."""
    if not os.environ.get(DISCOVERY_ENV):
        os.environ[DISCOVERY_ENV] = 'LOCALHOST'
    return os.environ[DISCOVERY_ENV]


#: Fast DDS reads its default XML profile from these (2.x: FASTRTPS_, 3.x: FASTDDS_).
FASTDDS_PROFILE_ENVS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: The project's profile: reliable writers' heartbeat every 50 ms (why: in the file).
FASTDDS_PROFILE = Path(__file__).with_name('fastdds_profile.xml')


def default_ros_environment() -> None:
    """The middleware settings every quad_flight process starts with, unless the user
    chose otherwise; call before rclpy.init(). Discovery on this host only
    (default_localhost_discovery), and, with Fast DDS (the default RMW), the project's
    profile (FASTDDS_PROFILE) when no profile file is set: quick repair of a sample lost
    in transport, and a teardown whose flush (flush_publishers) is acknowledged within
    about 50 ms instead of Fast DDS's 3 s heartbeat period."""
    default_localhost_discovery()
    rmw = os.environ.get('RMW_IMPLEMENTATION', '')
    if (rmw in ('', 'rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')
            and not any(os.environ.get(k) for k in FASTDDS_PROFILE_ENVS)):
        for k in FASTDDS_PROFILE_ENVS:
            os.environ[k] = str(FASTDDS_PROFILE)


# ---------------------------------------------------------------------------
# rejected input: counted, logged throttled
# ---------------------------------------------------------------------------


class RejectionCounter:
    """Counts rejected messages per kind and logs a warning at most once per
    ``period_s`` (wall time) per kind, with the running count.

    ``logger``: an rclpy logger (or anything with .warning(str)); ``what``: the
    input's name for the log line (e.g. 'motor_speeds')."""

    def __init__(self, logger, what: str, period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self.what = what
        self.period_s = float(period_s)
        self._clock = clock
        self._counts: dict[str, int] = {}
        self._last: dict[str, float] = {}

    def reject(self, kind: str, detail: str = '') -> None:
        n = self._counts.get(kind, 0) + 1
        self._counts[kind] = n
        now = self._clock()
        last = self._last.get(kind)
        if last is None or now - last >= self.period_s:
            self._last[kind] = now
            self._logger.warning(f'rejected {self.what} ({kind}): {detail} '
                                 f'[{n} {kind} rejection{"s" if n > 1 else ""} so far]')

    @property
    def counts(self) -> dict:
        """{kind: count} (a copy)."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        return sum(self._counts.values())


# ---------------------------------------------------------------------------
# spinning and main
# ---------------------------------------------------------------------------


def _make_executor(kind: str | None = None):
    kind = kind or os.environ.get('QUAD_FLIGHT_EXECUTOR', 'events')
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    if kind != 'events':
        raise StartupError(f"QUAD_FLIGHT_EXECUTOR must be 'events' or 'single', got {kind!r}")
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


class StopRequest:
    """SIGINT / SIGTERM as a request to stop spinning, never an exception inside a
    callback nor a context shutdown behind a running callback (module docstring).

    ``install()`` (main thread only; returns False elsewhere and does nothing)
    replaces the Python handlers of SIGINT and SIGTERM and points
    signal.set_wakeup_fd at a pipe read by a daemon thread, which calls the
    registered wakers (executor.wake) so a spin_once blocked in C++ returns at
    once; ``uninstall()`` restores the previous handlers and wakeup fd. Also a
    context manager. ``requested`` / ``signum`` tell whether / which signal came;
    :meth:`request` requests the stop without a signal."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._requested = False
        self._wakers: list[Callable[[], Any]] = []
        self._lock = threading.Lock()
        self._saved = None

    @property
    def requested(self) -> bool:
        return self._requested

    def request(self, signum: int | None = None) -> None:
        """Request the stop (idempotent) and wake the executors."""
        with self._lock:
            if self.signum is None:
                self.signum = signum
            self._requested = True
            wakers = list(self._wakers)
        for wake in wakers:
            try:
                wake()
            except Exception:  # noqa: BLE001 - an executor already shut down
                pass

    def add_waker(self, wake: Callable[[], Any]) -> None:
        with self._lock:
            self._wakers.append(wake)
        if self._requested:      # a signal before the executor existed
            wake()

    def remove_waker(self, wake: Callable[[], Any]) -> None:
        with self._lock:
            if wake in self._wakers:
                self._wakers.remove(wake)

    def _handler(self, signum, frame) -> None:   # runs in the main thread
        self.request(signum)

    def _watch(self, fd: int) -> None:
        while True:
            try:
                data = os.read(fd, 64)
            except OSError:
                return
            if not data:           # write end closed: uninstalled
                return
            for signum in data:    # one byte per signal Python handles
                if signum in self.SIGNALS:
                    self.request(signum)

    def install(self) -> bool:
        if self._saved is not None:
            return True
        if threading.current_thread() is not threading.main_thread():
            return False
        r, w = os.pipe()
        os.set_blocking(w, False)
        old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        old = {sig: signal.signal(sig, self._handler) for sig in self.SIGNALS}
        thread = threading.Thread(target=self._watch, args=(r,), daemon=True,
                                  name='quad_flight-signals')
        thread.start()
        self._saved = (old, old_fd, r, w, thread)
        return True

    def uninstall(self) -> None:
        if self._saved is None:
            return
        old, old_fd, r, w, thread = self._saved
        self._saved = None
        for sig, handler in old.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        signal.set_wakeup_fd(old_fd)
        os.close(w)
        thread.join(1.0)
        os.close(r)

    def __enter__(self):
        self.install()
        return self

    def __exit__(self, *exc):
        self.uninstall()
        return False


_EARLY_STOP: StopRequest | None = None


def install_early_stop() -> StopRequest:
    """Install the StopRequest before the node's heavy imports (numpy, numba, rclpy:
    up to a second or more on a loaded machine), so that a Ctrl-C during start-up is a
    quiet stop, not a KeyboardInterrupt traceback and a death by SIGINT (status -2).
    The next :func:`run_node` in this process adopts it. Used by quad_ros.entry."""
    global _EARLY_STOP
    if _EARLY_STOP is None:
        _EARLY_STOP = StopRequest()
        _EARLY_STOP.install()
    return _EARLY_STOP


def freeze_startup_objects() -> None:
    """Move everything alive now (modules, numba/llvmlite, rclpy, messages: ~10^5
    objects) out of the garbage collector's view (gc.freeze). Otherwise every full
    collection in flight walks them all: 0.3-0.7 s pauses measured in the controller
    under load once numba was loaded, enough to miss the simulator's wall-clock
    failsafe (0.5 s) in lockstep. Objects created later are collected as usual."""
    gc.collect()
    gc.freeze()


#: Wall-time limit of each step of a node's teardown after it stopped spinning (removing
#: it from the executor; destroy_node and rclpy.try_shutdown). Not the node's own work:
#: on_exit (the recorder finishing its file) is not limited.
TEARDOWN_TIMEOUT_S = 3.0


class TeardownGuard:
    """Ends the process if a teardown step hangs. Seen once in CI (not reproduced in 40
    flights since): a planner stopped by quad-flight after a finished flight exited on
    neither SIGINT nor SIGTERM and was killed (SIGKILL), and quad-flight failed. Its own
    work was done; no stack was taken, so where it hung is not known, and the likeliest
    place is ROS teardown (the middleware destroying entities while the simulator's
    participant was going away). After ``timeout_s`` of a step the guard writes every
    thread's stack to stderr (faulthandler: the evidence), one warning line, and calls
    ``os._exit(status)`` with the status the node would have exited with, so nothing
    already done is lost and a launcher does not have to kill the process."""

    def __init__(self, prog: str, timeout_s: float = TEARDOWN_TIMEOUT_S):
        self.prog, self.timeout_s, self.status = prog, timeout_s, 0
        self._step: str | None = None
        self._since = 0.0
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None

    def step(self, what: str | None) -> None:
        """Start timing the step ``what`` (None: no step is running)."""
        with self._cv:
            self._step, self._since = what, time.monotonic()
            if what is not None and self._thread is None:
                self._thread = threading.Thread(target=self._watch, daemon=True,
                                                name='quad_flight-teardown')
                self._thread.start()
            self._cv.notify_all()

    def _watch(self) -> None:
        with self._cv:
            while True:
                if self._step is None:
                    self._cv.wait()
                    continue
                left = self._since + self.timeout_s - time.monotonic()
                if left > 0:
                    self._cv.wait(left)
                    continue
                what = self._step
                break
        import faulthandler
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        print(f'{self.prog}: warning: {what} did not return within {self.timeout_s:g} s '
              f'(ROS teardown hung; stacks above); exiting with status {self.status}',
              file=sys.stderr, flush=True)
        os._exit(self.status)


def spin_node(node, executor: str | None = None, stop: StopRequest | None = None,
              guard: TeardownGuard | None = None) -> None:
    """Spin ``node`` until its context shuts down or ``stop`` is requested (see the
    module docstring for the executor choice: EventsExecutor through a spin_once
    loop; the SingleThreadedExecutor the same way, so both end on ``stop``)."""
    ex = _make_executor(executor)
    freeze_startup_objects()
    ex.add_node(node)
    # A stop request ends a blocked spin_once by giving it a no-op task: both executors
    # return from spin_once after running one task, and create_task is thread-safe
    # (rcl / middleware threads enqueue events the same way). executor.wake() is not
    # enough: it only makes them re-read their entities (EventsExecutor) or re-enter
    # the wait (SingleThreadedExecutor).
    def waker():
        ex.create_task(_no_op)
    if stop is not None:
        stop.add_waker(waker)
    try:
        ctx = node.context
        while ctx.ok() and not (stop is not None and stop.requested):
            ex.spin_once(1.0)
    finally:
        if stop is not None:
            stop.remove_waker(waker)
        if guard is not None:
            guard.step('removing the node from its executor')
        try:
            ex.remove_node(node)
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        if guard is not None:
            guard.step(None)


def _no_op():
    pass


#: How long a stopping node waits, in all, for its reliable subscribers to acknowledge
#: what it published (wall time: this is teardown, not behaviour).
FLUSH_TIMEOUT_S = 1.0


def flush_publishers(node, timeout_s: float = FLUSH_TIMEOUT_S) -> list[str]:
    """Wait until every message ``node``'s reliable publishers published is acknowledged
    by their matched subscribers (at most ``timeout_s`` in all); returns the topics
    still waiting. Why: a reliable writer repairs a sample lost in transport (a full
    shared-memory queue on a loaded machine) only after a heartbeat and the reader's
    negative acknowledgement; a node that exits before that takes the repair with it,
    and a recorder or a test misses states the simulator did publish (seen: 5 states
    just before a SIGINT on a busy machine, while the commands answering them
    arrived). Best-effort publishers return at once."""
    from rclpy.duration import Duration
    end = time.monotonic() + timeout_s
    late = []
    for pub in list(node.publishers):
        left = end - time.monotonic()
        try:
            if not pub.wait_for_all_acked(Duration(nanoseconds=max(0, int(left * 1e9)))):
                late.append(pub.topic_name)
        except Exception:  # noqa: BLE001 - context or publisher already gone: nothing to wait for
            pass
    return late


#: ``kill -USR2 <pid>`` makes a node print every thread's stack to stderr and go on.
STACKS_SIGNAL = signal.SIGUSR2


def _stacks_on_sigusr2() -> None:
    """Why: a node that stops answering (a hang inside the middleware, seen once in a
    recorder that took no message and ignored SIGINT for 20 s) can then be asked where
    it is without killing it; a test that times out on a node sends it first."""
    import faulthandler
    try:
        faulthandler.register(STACKS_SIGNAL, file=sys.stderr, all_threads=True, chain=False)
    except (AttributeError, ValueError, OSError):   # no such signal here, stderr closed
        pass


def _wants_help(args: Sequence[str]) -> bool:
    for a in args[1:]:
        if a == '--ros-args':
            return False
        if a in ('-h', '--help'):
            return True
    return False


def _check_params_files(args: Sequence[str]) -> str | None:
    """Check --params-file arguments before rcl does (rcl would log its own
    multi-part error first): the file must exist and be a YAML mapping."""
    import yaml
    ros = False
    for i, a in enumerate(args):
        if a == '--ros-args':
            ros = True
        elif a == '--' and ros:
            ros = False
        elif ros and a == '--params-file':
            if i + 1 >= len(args):
                return '--params-file needs a file name'
            path = args[i + 1]
            try:
                with open(path, encoding='utf-8') as f:
                    d = yaml.safe_load(f)
            except OSError as e:
                return f'params file {path}: cannot read ({e.strerror})'
            except yaml.YAMLError as e:
                mark = getattr(e, 'problem_mark', None)
                where = f' line {mark.line + 1}' if mark else ''
                return f'params file {path}:{where}: not valid YAML'
            if not isinstance(d, dict):
                return f'params file {path}: must be a mapping of node names to ros__parameters'
    return None


def _flat_keys(d: dict, prefix: str = ''):
    for k, v in d.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            yield from _flat_keys(v, name + '.')
        else:
            yield name


def _parameter_source(args: Sequence[str], name: str) -> str | None:
    """The params file that gave parameter ``name`` its value (the last --params-file
    setting it), or None when a ``-p name:=...`` override (which wins in rcl) or no
    file set it. The files were checked by _check_params_files already."""
    import yaml
    ros, files = False, []
    for i, a in enumerate(args):
        nxt = args[i + 1] if i + 1 < len(args) else ''
        if a == '--ros-args':
            ros = True
        elif a == '--' and ros:
            ros = False
        elif ros and a == '--params-file':
            files.append(nxt)
        elif ros and a in ('-p', '--param') and nxt.split(':=', 1)[0] == name:
            return None
    for path in reversed(files):
        try:
            with open(path, encoding='utf-8') as f:
                d = yaml.safe_load(f)
        except (OSError, yaml.YAMLError):
            continue
        for section in (d.values() if isinstance(d, dict) else ()):
            params = section.get('ros__parameters') if isinstance(section, dict) else None
            if isinstance(params, dict) and name in _flat_keys(params):
                return path
    return None


def run_node(node_factory: Callable[[], Any], args: Sequence[str] | None = None, *,
             prog: str | None = None, description: str = '',
             specs: Sequence[ParamSpec] = (),
             executor: str | Callable[[Any], str | None] | None = None,
             on_exit: Callable[[Any], int] | None = None) -> int:
    """Main of a node, the ros2/examples (jazzy) shape: rclpy.init(args), node =
    node_factory(), spin; a stop request (SIGINT/SIGTERM through
    :class:`StopRequest`), a context shutdown (e.g. by the node itself),
    KeyboardInterrupt or ExternalShutdownException end it quietly; finally
    destroy_node() and rclpy.try_shutdown().

    ``executor``: 'events' / 'single' / None (QUAD_FLIGHT_EXECUTOR), or a function
    of the node giving one of those (a node parameter). ``on_exit(node)``, if
    given, runs after spinning ends and before destroy_node (while the context may
    still be valid) and returns the exit status (e.g. 1 when the node failed).

    ``-h`` / ``--help`` (before --ros-args) prints ``description`` and the
    parameter table of ``specs`` and returns 0 without starting ROS. A user mistake
    at start-up (StartupError, a parameter rejected by rclpy, a bad vehicle file, a
    bad --ros-args / params file) prints ONE line ``<prog>: error: ...`` on stderr
    and returns 2. Returns the exit status (0 on a normal shutdown)."""
    args = list(sys.argv if args is None else args)
    prog = prog or os.path.basename(args[0] if args else 'node')
    if _wants_help(args):
        print(f'usage: {prog} [--ros-args -p name:=value ... | --params-file FILE]\n')
        if description:
            print(description.strip() + '\n')
        if specs:
            print('parameters:\n' + parameter_help(specs))
        return 0
    bad = _check_params_files(args)
    if bad:
        print(f'{prog}: error: {bad}', file=sys.stderr, flush=True)
        return 2
    default_ros_environment()
    _stacks_on_sigusr2()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from quad_core.vehicle import VehicleConfigError

    def fail(msg) -> int:
        text = ' '.join(str(msg).split())
        # A rejected value from a params file: name the file, not only the key.
        m = re.match(r"parameter '([^']+)'", text)
        source = _parameter_source(args, m.group(1)) if m else None
        if source:
            text = f'params file {source}: {text}'
        print(f'{prog}: error: {text}', file=sys.stderr, flush=True)
        return 2

    global _EARLY_STOP
    stop, _EARLY_STOP = (_EARLY_STOP or StopRequest()), None
    # Off the main thread (a caller running main() in a thread) Python cannot set
    # signal handlers: rclpy's defaults then stay in force.
    own_signals = stop.install()
    try:
        if stop.requested:          # stopped during start-up (install_early_stop)
            return 0
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO
                       if own_signals else None)
        except Exception as e:  # noqa: BLE001 - rcl reports bad --ros-args as RCLError
            return fail(f'cannot start ROS: {e}')
        node = None
        status = 0
        guard = TeardownGuard(prog)
        try:
            node = node_factory()
            kind = executor(node) if callable(executor) else executor
            try:
                spin_node(node, kind, stop, guard)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            finally:      # also when a callback raised: e.g. a recording is still finished
                if on_exit is not None:
                    status = on_exit(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except (StartupError, ParameterException, VehicleConfigError) as e:
            guard.status = 2
            return fail(e)
        finally:
            guard.status = guard.status or status
            if node is not None:
                guard.step('waiting for subscribers to acknowledge')
                late = flush_publishers(node)
                if late:
                    print(f'{prog}: warning: not acknowledged within {FLUSH_TIMEOUT_S:g} s '
                          f'by every subscriber: {", ".join(late)} (a subscriber stopped '
                          'or gone without leaving the graph may miss the last messages)',
                          file=sys.stderr, flush=True)
                guard.step('destroy_node()')
                node.destroy_node()
            guard.step('rclpy.try_shutdown()')
            rclpy.try_shutdown()
            guard.step(None)
        return status
    finally:
        stop.uninstall()

"""Lockstep back-pressure from recorders (no ROS import).

Lockstep paces the simulator by its controllers only. A recorder is a subscriber
like any other: when it is starved of CPU while the graph runs faster than real
time, it falls behind, and once it is more than its queue depth behind (keep-last
1000, ``quad_ros.qos``) the middleware drops the oldest samples. The one-hour soak
of issue 9 lost 0.18 % of its states that way, in 45 bursts, beside a test run on
2 cores.

So a recorder reports how far it has got: on ``PROGRESS_TOPIC`` (std_msgs/Header)
it publishes the stamp of the latest ``/clock`` message it has taken from its queue
(``header.stamp``) under its own node name (``header.frame_id``), every
``progress_every`` /clock messages and at the first one. A lockstep simulator does
not publish a state more than ``max_lead_steps`` control steps ahead of the slowest
recorder it has heard from. A recorder's /clock queue then never holds more than
``max_lead_steps + progress_every`` unread samples, well inside its depth.

A recorder that keeps the simulator waiting for ``timeout_s`` of wall time without
reporting (killed with SIGKILL, hung, stopped with SIGSTOP) is forgotten, and said
so, until it reports again: a dead recorder must not stop the flight, only delay it.
A recorder that finishes its file reports ``FINISHED_SEC`` as its stamp's seconds
and is forgotten at once. A report further behind the current state than
``max_behind_ns`` (the queue depth) is not waited for: that recorder has lost messages
already, or the report is not about this flight (another simulator's clock, a
hand-made message); a live recorder's next reports come from the newest samples in its
queue and are waited for again.

Trust: the topic belongs to the closed graph. A well-formed report under a name that
never reports again delays the flight once, by ``timeout_s``; it cannot stall it.

Real-time stepping cannot wait for anybody; there the queue depth is all there is.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

__all__ = ['PROGRESS_TOPIC', 'FINISHED_SEC', 'PROGRESS_EVERY', 'RecorderGate']

PROGRESS_TOPIC = '/quad_flight/recorder_progress'
FINISHED_SEC = 2 ** 31 - 1      # header.stamp.sec of a recorder's last report
PROGRESS_EVERY = 20             # a recorder reports every 20th /clock message


class RecorderGate:
    """The recorders' latest reports and whether the simulator may publish a state.

    ``max_lead_ns``: how far [ns of sim time] a published state may be ahead of the
    slowest recorder's report; ``timeout_s``: wall time a recorder may hold the
    simulator without reporting before it is forgotten; ``max_behind_ns``: reports
    further behind the state than this are not waited for (None: no limit). Wall
    times are arguments (``now_s``, any monotonic clock) so the logic is testable
    without a clock.
    """

    def __init__(self, max_lead_ns: int, timeout_s: float, max_behind_ns: Optional[int] = None):
        if max_lead_ns <= 0 or not timeout_s > 0:
            raise ValueError('max_lead_ns and timeout_s must be positive')
        if max_behind_ns is not None and max_behind_ns <= max_lead_ns:
            raise ValueError('max_behind_ns must exceed max_lead_ns')
        self.max_lead_ns = int(max_lead_ns)
        self.timeout_s = float(timeout_s)
        self.max_behind_ns = max_behind_ns
        self._latest: Dict[str, Tuple[int, float]] = {}   # name -> (stamp ns, wall s)
        self._wait_since: Optional[float] = None
        self.waits = 0           # how often a state was held back
        self.forgotten = 0       # recorders forgotten after timeout_s

    @property
    def recorders(self) -> Dict[str, int]:
        """{name: latest reported stamp [ns]} of the recorders waited for."""
        return {n: s for n, (s, _) in self._latest.items()}

    def report(self, name: str, stamp_ns: Optional[int], now_s: float,
               t_ns: Optional[int] = None) -> str:
        """A progress report (stamp_ns None = that recorder finished) while the latest
        state is t_ns. Returns 'new' (a new or returning recorder: waited for from now
        on), 'known', 'finished' or 'behind' (not waited for, see max_behind_ns)."""
        if stamp_ns is None:
            self._latest.pop(name, None)
            return 'finished'
        if (self.max_behind_ns is not None and t_ns is not None
                and t_ns - stamp_ns > self.max_behind_ns):
            self._latest.pop(name, None)
            return 'behind'
        new = name not in self._latest
        self._latest[name] = (int(stamp_ns), now_s)
        return 'new' if new else 'known'

    def holds(self, t_ns: int, now_s: float) -> bool:
        """Whether publishing the state at t_ns must wait for a recorder."""
        slowest = min((s for s, _ in self._latest.values()), default=None)
        if slowest is None or t_ns - slowest <= self.max_lead_ns:
            self._wait_since = None
            return False
        if self._wait_since is None:
            self._wait_since = now_s
            self.waits += 1
        return True

    def expire(self, t_ns: int, now_s: float) -> List[Tuple[str, int]]:
        """Forget the recorders that hold the state at t_ns back and have not reported
        for timeout_s while the simulator waited that long; returns [(name, stamp)]."""
        if self._wait_since is None or now_s - self._wait_since < self.timeout_s:
            return []
        gone = [(n, s) for n, (s, w) in self._latest.items()
                if t_ns - s > self.max_lead_ns and now_s - w >= self.timeout_s]
        for n, _ in gone:
            del self._latest[n]
        self.forgotten += len(gone)
        if gone:
            self._wait_since = None
        return gone

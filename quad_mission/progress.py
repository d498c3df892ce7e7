"""quad-flight's progress line on stderr: sim time, real-time factor (no ROS import)."""
from __future__ import annotations

import math
import sys
import time

__all__ = ['Progress']

class Progress:
    """Sim-time progress on stderr: one line rewritten on a terminal, else a line every
    ``period_s`` of wall time."""

    def __init__(self, label: str, duration_s: float, stream=sys.stderr, period_s: float = 2.0):
        self.label, self.duration_s, self.stream = label, duration_s, stream
        self.tty = hasattr(stream, 'isatty') and stream.isatty()
        self.period_s = 0.2 if self.tty else period_s
        self._last = -math.inf
        self._t0 = time.monotonic()
        self._shown = False

    def update(self, sim_s: float | None, force: bool = False):
        now = time.monotonic()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        wall = now - self._t0
        if sim_s is None:
            text = f'{self.label}: starting ({wall:.1f} s)'
        else:
            text = (f'{self.label}: sim {sim_s:6.2f} / {self.duration_s:.2f} s, wall '
                    f'{wall:5.1f} s')
        if self.tty:
            self.stream.write('\r' + text.ljust(60))
        else:
            self.stream.write(text + '\n')
        self.stream.flush()
        self._shown = True

    def close(self):
        if self.tty and self._shown:
            self.stream.write('\n')
            self.stream.flush()

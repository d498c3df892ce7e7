"""Telling a restarted source from a stray message by its stamps (no ROS import).

The controller and the planner follow one simulator's timeline through the stamps of
``odom_ned``. A stamp earlier than the last one used to be taken as a simulator restart
(controller reset, plan restarted), so a single well-formed message with a stale or
far-future stamp, from a replay, a test tool or a second simulator on the same domain,
reset the flight (issue 9). A real restart, or a reset of the simulator, does not stop
at one message: in lockstep the simulator re-sends the unanswered state every
``RESEND_PERIOD_S`` (0.2 s), in real time it goes on stepping. So an out-of-line stamp
is held as a *candidate* and only acted on when the next stamp confirms it: the same
stamp again, or a later one within ``max_jump_ns`` of it. A stamp that continues the
old timeline first drops the candidate.

The cost: after a real restart the first state is not answered; the simulator's
re-send 0.2 s later is (lockstep), or the next step is (real time).
"""
from __future__ import annotations

import enum

__all__ = ['Stamp', 'StampTimeline']


class Stamp(enum.Enum):
    """What a stamp is to the timeline (see StampTimeline.classify)."""
    FIRST = 'first'        # the first stamp: the timeline starts here
    NEXT = 'next'          # later than the last, by at most max_jump_ns
    REPEAT = 'repeat'      # equal to the last (a re-sent state)
    STRAY = 'stray'        # out of line (earlier, or too far ahead): held as a candidate
    RESTART = 'restart'    # a candidate confirmed: the timeline continues from here


class StampTimeline:
    """A monotonic timeline of message stamps [ns] with confirmed restarts.

    ``max_jump_ns``: the largest forward step that still continues the timeline
    (default 1 s of sim time: lockstep steps are milliseconds; larger gaps mean the
    source restarted or the message is not from it).
    """

    def __init__(self, max_jump_ns: int = 1_000_000_000):
        if max_jump_ns <= 0:
            raise ValueError(f'max_jump_ns must be positive, got {max_jump_ns}')
        self.max_jump_ns = int(max_jump_ns)
        self.last_ns: int | None = None
        self.candidate_ns: int | None = None

    def reset(self):
        """Forget the timeline (the next stamp is FIRST)."""
        self.last_ns = None
        self.candidate_ns = None

    def _follows(self, base: int, t_ns: int) -> bool:
        return base < t_ns <= base + self.max_jump_ns

    def classify(self, t_ns: int) -> Stamp:
        """Classify ``t_ns`` and advance the timeline (FIRST, NEXT, RESTART move it)."""
        t_ns = int(t_ns)
        last = self.last_ns
        if last is None:
            self.last_ns = t_ns
            return Stamp.FIRST
        if t_ns == last:
            self.candidate_ns = None
            return Stamp.REPEAT
        if self._follows(last, t_ns):
            self.last_ns = t_ns
            self.candidate_ns = None
            return Stamp.NEXT
        cand = self.candidate_ns
        if cand is not None and (t_ns == cand or self._follows(cand, t_ns)):
            self.last_ns = t_ns
            self.candidate_ns = None
            return Stamp.RESTART
        self.candidate_ns = t_ns
        return Stamp.STRAY

    def stray_text(self, t_ns: int) -> str:
        """The rejection detail of a STRAY stamp (for a RejectionCounter line)."""
        return (f'stamp {t_ns / 1e9:.3f} s is out of line with the timeline (last '
                f'{self.last_ns / 1e9:.3f} s): ignored unless the next state confirms a '
                'restart')

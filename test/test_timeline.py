"""quad_ros.timeline.StampTimeline: stray stamps never move the timeline, confirmed
restarts do (issue 9: one stale or far-future odometry must not reset the flight)."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from quad_ros.timeline import Stamp, StampTimeline

MS = 1_000_000
S = 1_000_000_000


def _run(stamps, **kw):
    tl = StampTimeline(**kw)
    return [tl.classify(t) for t in stamps], tl


def test_steady_stream_and_repeats():
    kinds, tl = _run([0, 2 * MS, 2 * MS, 4 * MS])
    assert kinds == [Stamp.FIRST, Stamp.NEXT, Stamp.REPEAT, Stamp.NEXT]
    assert tl.last_ns == 4 * MS


def test_one_stale_and_one_future_stamp_are_strays():
    kinds, tl = _run([10 * S, 10 * S + 2 * MS, 7 * S, 10 * S + 4 * MS, 10 ** 6 * S,
                      10 * S + 6 * MS])
    assert kinds == [Stamp.FIRST, Stamp.NEXT, Stamp.STRAY, Stamp.NEXT, Stamp.STRAY, Stamp.NEXT]
    assert tl.last_ns == 10 * S + 6 * MS and tl.candidate_ns is None


def test_lockstep_reset_is_confirmed_by_the_resend():
    # simulator reset to t = 0: it publishes t = 0, gets no answer, re-sends t = 0
    kinds, tl = _run([5 * S, 0, 0, 2 * MS])
    assert kinds == [Stamp.FIRST, Stamp.STRAY, Stamp.RESTART, Stamp.NEXT]
    assert tl.last_ns == 2 * MS


def test_realtime_restart_is_confirmed_by_the_next_step():
    kinds, _ = _run([5 * S, 1 * MS, 2 * MS, 3 * MS])
    assert kinds == [Stamp.FIRST, Stamp.STRAY, Stamp.RESTART, Stamp.NEXT]


def test_forward_restart_beyond_max_jump():
    kinds, _ = _run([0, 50 * S, 50 * S + 2 * MS], max_jump_ns=S)
    assert kinds == [Stamp.FIRST, Stamp.STRAY, Stamp.RESTART]


def test_old_timeline_speaking_drops_the_candidate():
    # stray, then the old timeline (a re-send of the last state), then a stamp that
    # would have confirmed the stray: the candidate is gone, so it is a new stray
    kinds, _ = _run([5 * S, 1 * S, 5 * S, 1 * S + MS])
    assert kinds == [Stamp.FIRST, Stamp.STRAY, Stamp.REPEAT, Stamp.STRAY]


def test_reset_and_validation():
    tl = StampTimeline()
    tl.classify(3 * S)
    tl.reset()
    assert tl.classify(0) is Stamp.FIRST
    with pytest.raises(ValueError, match='max_jump_ns'):
        StampTimeline(0)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(steps=st.lists(st.integers(1, 20 * MS), min_size=1, max_size=60),
       strays=st.lists(st.tuples(st.integers(0, 59),
                                 st.one_of(st.integers(-10 ** 4 * S, -1),
                                           st.integers(S + 1, 10 ** 4 * S))),
                       max_size=10))
def test_isolated_strays_never_move_the_timeline(steps, strays):
    """A monotonic stream (steps <= max_jump) with isolated out-of-line stamps injected
    (earlier than the last, or more than max_jump ahead; never two in a row) ends
    exactly where the stream ends, every stream stamp NEXT, every injected one a STRAY.
    (A stamp less than max_jump ahead is in line by definition: indistinguishable.)"""
    stream = [10 ** 5 * S]
    for d in steps:
        stream.append(stream[-1] + d)
    inject = {}
    for i, off in strays:
        if i < len(stream) - 1:
            inject[i] = off
    tl = StampTimeline()
    assert tl.classify(stream[0]) is Stamp.FIRST
    for k, t in enumerate(stream[1:]):
        if k in inject:
            assert tl.classify(stream[k] + inject[k]) is Stamp.STRAY
        assert tl.classify(t) is Stamp.NEXT
    assert tl.last_ns == stream[-1]


def test_stray_text_names_both_stamps():
    tl = StampTimeline()
    tl.classify(5 * S)
    assert tl.classify(2 * S) is Stamp.STRAY
    assert tl.stray_text(2 * S).startswith('stamp 2.000 s is out of line with the timeline '
                                           '(last 5.000 s)')

"""quad_ros.recorder_gate: lockstep back-pressure from recorders (pure logic)."""
from __future__ import annotations

import pytest
from hypothesis import given, seed, settings, strategies as st

from quad_ros.recorder_gate import RecorderGate

MS = 1_000_000
LEAD = 200 * 2 * MS          # 200 steps of 2 ms


def test_no_recorder_never_holds():
    g = RecorderGate(LEAD, 5.0)
    assert not g.holds(10 ** 12, 0.0)
    assert g.expire(10 ** 12, 100.0) == []


def test_holds_beyond_the_lead_of_the_slowest():
    g = RecorderGate(LEAD, 5.0)
    assert g.report('/rec_a', 1000 * MS, 0.0) == 'new'
    assert g.report('/rec_b', 900 * MS, 0.0) == 'new'
    assert g.report('/rec_a', 1010 * MS, 0.1) == 'known'
    assert not g.holds(900 * MS + LEAD, 0.1)                   # exactly at the lead: fine
    assert g.holds(900 * MS + LEAD + 1, 0.1)
    assert g.waits == 1
    assert g.holds(900 * MS + LEAD + 1, 0.2) and g.waits == 1  # the same wait
    g.report('/rec_b', 1010 * MS, 0.3)                         # b catches up
    assert not g.holds(900 * MS + LEAD + 1, 0.3)
    assert g.recorders == {'/rec_a': 1010 * MS, '/rec_b': 1010 * MS}


def test_finished_recorder_is_forgotten_at_once():
    g = RecorderGate(LEAD, 5.0)
    g.report('/rec', 0, 0.0)
    assert g.holds(LEAD + 1, 0.0)
    assert g.report('/rec', None, 0.1) == 'finished'
    assert not g.holds(LEAD + 1, 0.1)
    assert g.recorders == {}


def test_silent_recorder_is_forgotten_after_the_timeout_and_comes_back():
    g = RecorderGate(LEAD, 5.0)
    g.report('/dead', 0, 0.0)
    g.report('/alive', LEAD, 0.0)
    t = LEAD + 2 * MS
    assert g.holds(t, 1.0)
    assert g.expire(t, 5.9) == []                   # waited 4.9 s only
    assert g.expire(t, 6.0) == [('/dead', 0)]       # waited 5 s, silent 6 s
    assert g.forgotten == 1 and not g.holds(t, 6.0)
    assert g.report('/dead', t, 7.0) == 'new'       # it reports again: waited for again
    assert g.holds(t + LEAD + 2 * MS, 7.0) and g.recorders['/dead'] == t


def test_a_slow_but_reporting_recorder_is_never_forgotten():
    """Progress reports within the timeout keep a recorder, however long the wait."""
    g = RecorderGate(LEAD, 1.0)
    stamp, t = 0, LEAD + 100 * MS
    g.report('/slow', stamp, 0.0)
    for i in range(100):                            # 50 s of wall time, reports every 0.5 s
        now = 0.5 * i
        assert g.holds(t, now)
        assert g.expire(t, now) == []
        stamp += MS
        g.report('/slow', stamp, now)
    assert g.forgotten == 0


def test_reports_too_far_behind_are_not_waited_for():
    """A report more than max_behind_ns behind the state (a recorder whose queue has
    overflowed, another flight's clock, a hand-made message) cannot stall the lockstep."""
    behind = 1000 * 2 * MS
    g = RecorderGate(LEAD, 5.0, max_behind_ns=behind)
    t = 10_000 * MS
    assert g.report('/x', t - behind - 1, 0.0, t) == 'behind'
    assert g.report('/x', -5 * 10 ** 9, 0.0, t) == 'behind'
    assert not g.holds(t, 0.0) and g.recorders == {}
    assert g.report('/rec', t - LEAD - 2 * MS, 0.0, t) == 'new'
    assert g.holds(t, 0.0)
    assert g.report('/rec', t - behind - 2 * MS, 0.1, t) == 'behind'   # forgotten
    assert not g.holds(t, 0.1)
    assert g.report('/rec', t - behind, 0.2, t) == 'new'               # at the limit: kept
    with pytest.raises(ValueError):
        RecorderGate(LEAD, 5.0, max_behind_ns=LEAD)


def test_bad_arguments():
    with pytest.raises(ValueError):
        RecorderGate(0, 1.0)
    with pytest.raises(ValueError):
        RecorderGate(LEAD, 0.0)


@seed(9)
@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(['/a', '/b', '/c']),
                          st.one_of(st.none(), st.integers(0, 10 ** 10))), max_size=30),
       st.integers(0, 2 * 10 ** 10))
def test_holds_iff_some_known_recorder_is_further_behind_than_the_lead(reports, t_ns):
    """Oracle: a plain dict of the latest reports."""
    g = RecorderGate(LEAD, 5.0)
    latest = {}
    for name, stamp in reports:
        g.report(name, stamp, 0.0)
        if stamp is None:
            latest.pop(name, None)
        else:
            latest[name] = stamp
    assert g.recorders == latest
    assert g.holds(t_ns, 0.0) == any(t_ns - s > LEAD for s in latest.values())

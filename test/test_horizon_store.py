"""quad_control.horizon.HorizonStore: lookup, capacity, and horizons not near the current
state refused (issue 9: stale / far-future horizons must not evict the covering one)."""
from __future__ import annotations

import pytest

from quad_control.horizon import HorizonStore

MS = 1_000_000
S = 1_000_000_000


def _times(start_ns, n=5, dt_ns=2 * MS):
    return [start_ns + k * dt_ns for k in range(n)]


def _add(store, start_ns, tag, now_ns=None, also_ns=None, n=5):
    t = _times(start_ns, n)
    return store.add(t, [(tag, k) for k in range(n)], now_ns=now_ns, also_ns=also_ns)


def test_latest_covering_horizon_wins():
    st = HorizonStore()
    _add(st, 0, 'a')
    _add(st, 4 * MS, 'b')
    assert st.find(2 * MS).setpoints[0][0] == 'a'
    assert st.find(4 * MS).setpoints[0][0] == 'b'
    assert st.find(100 * MS) is None and st.seq == 2 and st.latest_end_ns() == 12 * MS


def test_malformed_horizons_are_refused():
    st = HorizonStore()
    with pytest.raises(ValueError, match='at least one'):
        st.add([], [])
    with pytest.raises(ValueError, match='increase strictly'):
        st.add([0, 0], ['x', 'y'])


@pytest.mark.parametrize('start_ns', [-100 * S, 10 * S - 20 * MS, 10 * S + 6 * S, 1000 * S])
def test_horizons_far_from_now_are_refused(start_ns):
    st = HorizonStore(max_lead_ns=5 * S)
    with pytest.raises(ValueError, match='not near the current state'):
        _add(st, start_ns, 'stray', now_ns=10 * S)
    assert len(st) == 0 and st.seq == 0


def test_lead_and_restart_candidate_are_accepted():
    st = HorizonStore(max_lead_ns=5 * S)
    _add(st, 10 * S + 4 * S, 'replan', now_ns=10 * S)          # starts 4 s ahead: kept
    _add(st, 0, 'restarted', now_ns=10 * S, also_ns=0)          # covers the candidate
    assert len(st) == 2


def test_strays_cannot_evict_the_covering_horizon():
    now = 10 * S
    st = HorizonStore(keep=3)
    _add(st, now - 2 * MS, 'planner', now_ns=now)
    for k in range(10):       # hostile but in line: near now, not covering it
        _add(st, now + (k + 1) * 100 * MS, f"stray{k}", now_ns=now)
    assert st.find(now).setpoints[0][0] == 'planner'
    assert len(st) == 3

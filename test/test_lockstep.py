"""quad_sim.lockstep.SimLoop without ROS: a fake SimIO records what the loop asks, a
fake clock stands for wall time. Unit tests of each rule of the module docstring of
quad_sim.node, and seeded property tests over random event sequences: stamps advance
one control period per step, never two states with one stamp, a world steps only when
every vehicle not in failsafe has answered, and a one-vehicle world does exactly what
the single-vehicle simulator does."""
from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import given, settings, strategies as st

from quad_core.geodesy import GeoPoint
from quad_ros.recorder_gate import RecorderGate
from quad_sim.dynamics import DynamicsConfig
from quad_sim.lockstep import NO_END_NS, RESEND_PERIOD_S, SimLoop
from quad_sim.settings import SimSettings

P = 4_000_000                     # control period [ns] (250 Hz)
W = [500.0] * 4                   # a command [rad/s]


def settings_(**kw) -> SimSettings:
    base = SimSettings(
        mode='lockstep', physics_dt_ns=P // 2, substeps=2, control_period_ns=P,
        real_time_factor=1.0, vehicle='x500', initial_p_ned_m=(0.0, 0.0, -1.0),
        initial_yaw_rad=0.0, home=GeoPoint.from_deg(47.0, 8.0, 500.0), gps_period_ns=0,
        gps_noise_std_m=0.0, gyro_noise_std_radps=0.0, accel_noise_std_mps2=0.0,
        gyro_bias_frd_radps=(0.0,) * 3, accel_bias_frd_mps2=(0.0,) * 3, noise_seed=0,
        dynamics=DynamicsConfig(), failsafe_timeout_s=0.5, startup_timeout_s=2.0,
        failsafe_mode='idle', failsafe_idle_speed_radps=0.0, frame_prefix='')
    return replace(base, **kw)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class FakeIO:
    """Records the loop's requests; the graph (publishers, subscribers, missing start
    subscribers) is set by the test."""

    def __init__(self, n: int):
        self.calls = []
        self.cmd_pubs = [0] * n
        self.state_subs = [0] * n
        self.missing = []
        self.recorders_seen = []
        self.timer = None          # None, 'on', 'paused'
        self.gate = False
        self.logs = []

    def advance(self, i, cmd, t_ns):
        self.calls.append(('advance', i, None if cmd is None else tuple(cmd), t_ns))

    def publish(self, i, t_ns):
        self.calls.append(('publish', i, t_ns))

    def resend(self, i):
        self.calls.append(('resend', i))

    def reset(self, i, t_ns):
        self.calls.append(('reset', i, t_ns))

    def command_publishers(self, i):
        return self.cmd_pubs[i]

    def state_subscribers(self, i):
        return self.state_subs[i]

    def missing_subscribers(self):
        return list(self.missing)

    def recorders_not_ready(self, reported):
        return [r for r in self.recorders_seen if r not in reported]

    def reject(self, i, kind, text):
        self.calls.append(('reject', i, kind))

    def info(self, text, throttle_s=None):
        self.logs.append(('info', text))

    def warning(self, text, throttle_s=None):
        self.logs.append(('warning', text))

    def start_step_timer(self, period_s):
        assert self.timer is None
        self.timer = 'on'
        self.calls.append(('timer', period_s))

    def stop_step_timer(self):
        assert self.timer is not None
        self.timer = None
        self.calls.append(('timer', None))

    def pause_step_timer(self):
        self.timer = 'paused'

    def resume_step_timer(self):
        self.timer = 'on'

    def start_gate_timer(self):
        assert not self.gate
        self.gate = True

    def stop_gate_timer(self):
        assert self.gate
        self.gate = False

    def published(self, i=None):
        return [c[2] for c in self.calls if c[0] == 'publish' and (i is None or c[1] == i)]

    def said(self, text):
        return any(text in t for _, t in self.logs)


def make(n=0, recorders=None, **kw):
    """A started loop: n = 0 is the single vehicle, n >= 1 a world of n."""
    names = tuple(f'uav{i}' for i in range(n))
    s = settings_(vehicles=names, **kw)
    io = FakeIO(max(n, 1))
    clock = Clock()
    topics = [f'/{v}/motor_speeds' for v in names] or ['/motor_speeds']
    loop = SimLoop(s, io, topics, recorders, clock=clock)
    loop.start()
    return loop, io, clock


def commander(loop, io, clock):
    """A motor_speeds publisher appears for every vehicle (seen at the next watchdog)."""
    io.cmd_pubs = [1] * len(io.cmd_pubs)
    clock.t += 0.05
    loop.on_watchdog()


# ---------------------------------------------------------------------------
# single vehicle
# ---------------------------------------------------------------------------

def test_lockstep_publishes_t0_and_steps_only_on_the_answer_to_the_latest_state():
    loop, io, clock = make()
    assert io.published() == [0]
    loop.on_watchdog()
    assert io.said('waiting for a /motor_speeds publisher')
    commander(loop, io, clock)
    assert io.said('/motor_speeds publisher found: lockstep running')
    assert io.calls[-1] == ('resend', 0)          # a new commander gets the state again
    loop.on_command(0, P, W)                      # ahead of t_k: rejected
    assert io.calls[-1] == ('reject', 0, 'future_stamp')
    loop.on_command(0, 0, W)
    assert io.calls[-2:] == [('advance', 0, tuple(W), 0), ('publish', 0, P)]
    loop.on_command(0, 0, W)                      # older: stale, ignored
    assert loop.stale_commands == [1] and io.published() == [0, P]
    assert loop.t_ns == P


@pytest.mark.parametrize('commanded', [False, True], ids=['alone', 'commanded'])
def test_waiting_state_is_resent_periodically_and_to_a_new_subscriber(commanded):
    """Issue 16: also a lone simulator (no motor_speeds publisher) re-sends the held
    state, so a late `ros2 topic echo` sees it."""
    loop, io, clock = make()
    if commanded:
        commander(loop, io, clock)
    else:
        clock.t += RESEND_PERIOD_S
        loop.on_watchdog()
        assert io.calls[-1] == ('resend', 0) and not loop.commander_seen
    n = io.calls.count(('resend', 0))
    clock.t += 0.05
    loop.on_watchdog()
    assert io.calls.count(('resend', 0)) == n     # not yet
    io.state_subs = [1]
    clock.t += 0.05
    loop.on_watchdog()
    assert io.calls.count(('resend', 0)) == n + 1   # a new subscriber on a state topic
    clock.t += RESEND_PERIOD_S
    loop.on_watchdog()
    assert io.calls.count(('resend', 0)) == n + 2   # periodic


def test_no_answer_in_time_is_failsafe_stepping_on_the_timer_until_answers_return():
    loop, io, clock = make()
    commander(loop, io, clock)
    clock.t += 1.9
    loop.on_watchdog()
    assert not loop.slots[0].failsafe              # startup_timeout_s (2 s) until a command
    clock.t += 0.2
    loop.on_watchdog()
    assert loop.slots[0].failsafe and io.timer == 'on'
    assert io.said('failsafe (idle): no /motor_speeds answer for t=0.000 s within 2 s')
    loop.on_step_timer()
    loop.on_step_timer()
    assert io.calls[-4:] == [('advance', 0, None, 0), ('publish', 0, P),
                             ('advance', 0, None, P), ('publish', 0, 2 * P)]
    loop.on_command(0, P, W)                       # answers a failsafe state: it is back
    assert not loop.slots[0].failsafe and io.timer is None
    assert io.said('answers are back at t=0.008 s: lockstep resumed')
    loop.on_command(0, 2 * P, W)
    assert io.published()[-1] == 3 * P
    # after a first command the timeout is failsafe_timeout_s
    clock.t += 0.6
    loop.on_watchdog()
    assert loop.slots[0].failsafe


def test_a_vanished_commander_is_failsafe_at_once():
    loop, io, clock = make()
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    io.cmd_pubs = [0]
    clock.t += 0.05
    loop.on_watchdog()
    assert loop.slots[0].failsafe
    assert io.said('the /motor_speeds publisher disappeared')


def test_paused_publishes_nothing_then_the_start_gate_waits_for_subscribers():
    loop, io, clock = make(paused=True, start_subscribers=(('/clock', 2),))
    assert io.published() == [] and loop.halted
    loop.on_command(0, 0, W)
    loop.on_watchdog()
    assert io.calls == []
    io.missing = ['/clock 1/2']
    loop.reconfigure(replace(loop.s, paused=False))
    assert io.gate and loop.halted and io.published() == []
    loop.on_gate_timer()
    assert io.gate                                 # still missing
    io.missing = []
    clock.t += 0.1
    loop.on_gate_timer()
    assert not io.gate and not loop.halted and io.published() == [0]
    assert io.said('start gate: every expected subscription matched after 0.10 s')


def test_the_start_gate_opens_at_its_timeout_with_a_warning():
    loop, io, clock = make(paused=True, start_subscribers=(('/clock', 2),))
    io.missing = ['/clock 1/2']
    loop.reconfigure(replace(loop.s, paused=False))
    clock.t += 2.01
    loop.on_gate_timer()
    assert io.published() == [0] and ('warning', 'start gate: still not matched after 2 s: '
                                      '/clock 1/2; starting anyway') in io.logs


def test_max_sim_time_stops_stepping_and_raising_it_resumes():
    loop, io, clock = make(max_sim_time_ns=2 * P)
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    loop.on_command(0, P, W)
    assert io.published() == [0, P, 2 * P] and loop.finished and loop.halted
    loop.on_command(0, 2 * P, W)
    assert io.published()[-1] == 2 * P             # ignored
    loop.reconfigure(replace(loop.s, max_sim_time_ns=0))
    assert loop.t_end_ns == NO_END_NS and not loop.halted
    assert io.calls[-1] == ('resend', 0)           # the same state again
    loop.on_command(0, 2 * P, W)
    assert io.published()[-1] == 3 * P


def test_reset_publishes_the_initial_state_one_period_later():
    loop, io, clock = make()
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    msg = loop.on_reset()
    assert io.calls[-2:] == [('reset', 0, 2 * P), ('publish', 0, 2 * P)]
    assert msg == 'reset to the initial state at t=0.008 s'
    loop.on_command(0, P, W)                       # answers the state before the reset
    assert loop.stale_commands == [1]


def test_a_slow_recorder_holds_the_command_until_it_reports():
    """The state after t_k waits while t_k is more than max_lead ahead of the slowest
    report: at most max_lead / period + 1 states past it are published."""
    gate = RecorderGate(2 * P, 5.0, 1000 * P)
    loop, io, clock = make(recorders=gate)
    commander(loop, io, clock)
    loop.on_progress('rec', 0)
    assert io.said('recorder rec reports progress')
    for k in range(3):
        loop.on_command(0, k * P, W)
    assert io.published() == [0, P, 2 * P, 3 * P] and not loop.held
    loop.on_command(0, 3 * P, W)                   # t_k = 3 P > 2 P ahead of 0: held
    assert io.published()[-1] == 3 * P and loop.held
    clock.t += 1.0
    loop.on_watchdog()                             # held: no failsafe, no re-send
    assert not loop.slots[0].failsafe and io.calls[-1] == ('publish', 0, 3 * P)
    loop.on_progress('rec', P)
    assert io.published()[-1] == 4 * P and not loop.held
    loop.on_progress('rec', None)                  # finished: not waited for
    assert io.said('recorder rec finished')


def test_the_first_step_waits_for_recorder_discovery_and_the_recorders_seen():
    """Started by hand (no start_subscribers): the answer to t = 0 waits
    recorder_discovery_s, then for each recorder seen to report (t = 0 re-sent
    meanwhile, so it can), at most startup_timeout_s."""
    gate = RecorderGate(10 * P, 5.0, 1000 * P)
    loop, io, clock = make(recorders=gate, recorder_discovery_s=1.0)
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    assert loop.held and io.published() == [0]
    clock.t += 0.5
    loop.on_watchdog()
    assert io.published() == [0]                    # discovery time
    io.recorders_seen = ['/rec']
    clock.t += 0.6
    loop.on_watchdog()
    assert io.published() == [0] and io.said('first step held for recorders: /rec')
    assert io.said('first step held 1 s while recorders started with the stack are discovered')
    assert io.calls[-1] == ('resend', 0)            # t = 0 again, for the recorder
    loop.on_progress('/rec', 0)
    assert io.published() == [0, P] and io.said('every recorder seen is ready')
    loop.on_command(0, P, W)
    assert io.published()[-1] == 2 * P              # only the first step waits


@pytest.mark.parametrize('case', ['no recorder', 'silent recorder', 'launcher'])
def test_the_first_step_gate_ends(case):
    gate = RecorderGate(10 * P, 60.0, 1000 * P)
    loop, io, clock = make(recorders=gate, recorder_discovery_s=1.0, paused=True)
    io.recorders_seen = [] if case == 'no recorder' else ['/rec']
    loop.reconfigure(replace(loop.s, paused=False, start_subscribers=(
        (('/clock', 1),) if case == 'launcher' else ())))
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    if case == 'launcher':                           # quad-flight gated the start itself
        assert io.published() == [0, P]
        return
    clock.t += 1.01
    loop.on_watchdog()
    if case == 'no recorder':
        assert io.published() == [0, P] and not io.said('held for recorders')
        assert io.said('s: no recorder seen')
        return
    assert io.published() == [0]
    clock.t += 2.0                                   # startup_timeout_s
    loop.on_watchdog()
    assert io.published() == [0, P]
    assert ('warning', 'first step: recorders still not ready after 2 s: /rec; stepping '
            'anyway') in io.logs


def test_a_silent_recorder_is_forgotten_after_its_timeout():
    gate = RecorderGate(P, 1.0, 1000 * P)
    loop, io, clock = make(recorders=gate)
    commander(loop, io, clock)
    loop.on_progress('rec', 0)
    for k in range(3):
        loop.on_command(0, k * P, W)
    assert loop.held and io.published()[-1] == 2 * P
    clock.t += 1.1
    loop.on_watchdog()
    assert io.published()[-1] == 3 * P and io.said('recorder rec has not reported for 1 s')


def test_realtime_steps_from_the_start_with_the_latest_command_then_failsafe():
    """Real time means the clock runs: stepping from t = 0 with the failsafe command
    until a command arrives, then with the latest one (any stamp)."""
    loop, io, clock = make(mode='realtime')
    assert io.timer == 'on' and io.calls[-1] == ('timer', P * 1e-9)
    assert io.said('start at t=0.000 s: stepping at 1x real time')
    clock.t += P * 1e-9
    loop.on_step_timer()
    assert io.calls[-2:] == [('advance', 0, None, 0), ('publish', 0, P)]
    assert io.said('failsafe (idle): no command yet')
    loop.on_command(0, 123, W)                     # any stamp
    clock.t += P * 1e-9
    loop.on_step_timer()
    assert io.calls[-2:] == [('advance', 0, tuple(W), P), ('publish', 0, 2 * P)]
    assert io.said('commands are back: failsafe ended')
    clock.t += 0.6 - 2 * P * 1e-9                  # 148 periods late: not caught up
    loop.on_step_timer()
    assert io.calls[-2] == ('advance', 0, None, 2 * P) and loop.t_ns == 3 * P
    assert io.said('failsafe (idle): no command for 0.5 s')
    assert io.said('realtime: 0.588 sim s behind 1x the wall clock at t=0.008 s: not caught up')
    loop.reconfigure(replace(loop.s, real_time_factor=2.0))
    assert io.calls[-1] == ('timer', P * 1e-9 / 2.0)


def test_realtime_catches_up_after_a_late_tick_and_never_runs_ahead():
    """Sim time follows real_time_factor x the wall time since the start: a tick that
    comes 3 periods late steps 3 times, an early or repeated tick does nothing."""
    loop, io, clock = make(mode='realtime', real_time_factor=2.0)
    loop.on_step_timer()                           # at once: nothing due yet
    assert loop.t_ns == 0
    clock.t += 3 * P * 1e-9 / 2.0
    loop.on_step_timer()
    assert io.published() == [0, P, 2 * P, 3 * P]
    loop.on_step_timer()                           # the same instant again: nothing
    assert loop.t_ns == 3 * P
    loop.reconfigure(replace(loop.s, paused=True))
    clock.t += 5.0                                 # paused wall time is not caught up
    loop.reconfigure(replace(loop.s, paused=False))
    clock.t += P * 1e-9 / 2.0
    loop.on_step_timer()
    assert loop.t_ns == 4 * P


def test_realtime_paused_starts_stepping_when_the_gate_opens():
    loop, io, clock = make(mode='realtime', paused=True)
    assert io.timer is None and io.published() == []
    loop.reconfigure(replace(loop.s, paused=False))
    assert io.published() == [0] and io.timer == 'on'
    loop.reconfigure(replace(loop.s, paused=True))
    assert io.timer == 'paused'
    loop.reconfigure(replace(loop.s, paused=False))
    assert io.timer == 'on' and io.calls[-1] == ('resend', 0)


def test_realtime_held_until_the_first_command_resends_the_state():
    """hold_until_first_command: t = 0 held and re-sent until the first command."""
    loop, io, clock = make(mode='realtime', hold_until_first_command=True)
    assert io.timer is None
    clock.t += RESEND_PERIOD_S
    loop.on_watchdog()
    assert io.said('waiting for the first motor_speeds command')
    assert io.calls[-1] == ('resend', 0)
    loop.on_command(0, 123, W)
    assert io.timer == 'on' and io.said('first command at t=0.000 s')
    clock.t += P * 1e-9
    loop.on_step_timer()
    assert io.calls[-2:] == [('advance', 0, tuple(W), 0), ('publish', 0, P)]


# ---------------------------------------------------------------------------
# world
# ---------------------------------------------------------------------------

def test_world_steps_when_every_vehicle_answered():
    loop, io, clock = make(2)
    assert io.published(0) == io.published(1) == [0]
    loop.on_watchdog()
    assert io.said('waiting for a motor_speeds publisher of uav0, uav1')
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    assert io.published(0) == [0]                  # uav1 still owes its answer
    loop.on_command(0, 0, [9.0] * 4)               # a second answer: the first one counts
    loop.on_command(1, 0, [1.0] * 4)
    assert io.calls[-4:] == [('advance', 0, tuple(W), 0), ('advance', 1, (1.0,) * 4, 0),
                             ('publish', 0, P), ('publish', 1, P)]


def test_world_failsafe_is_per_vehicle_and_the_others_fly_on():
    loop, io, clock = make(2)
    commander(loop, io, clock)
    loop.on_command(0, 0, W)
    loop.on_command(1, 0, W)
    loop.on_command(0, P, W)
    clock.t += 0.6
    loop.on_watchdog()                             # uav1 silent: failsafe, the world steps
    assert loop.slots[1].failsafe and io.timer is None
    assert io.said('failsafe (idle) for uav1: no /uav1/motor_speeds answer for t=0.004 s '
                   'within 0.5 s; it gets the failsafe command, 1 other vehicle(s) keep '
                   'flying in lockstep')
    assert io.calls[-4:-2] == [('advance', 0, tuple(W), P), ('advance', 1, None, P)]
    loop.on_command(0, 2 * P, W)                   # uav0 alone steps the world
    assert io.published(0)[-1] == 3 * P
    loop.on_command(1, 2 * P, W)                   # uav1 answers a failsafe state: back
    assert not loop.slots[1].failsafe
    loop.on_command(0, 3 * P, W)
    assert io.published(0)[-1] == 3 * P            # the world waits for uav1 again
    loop.on_command(1, 3 * P, W)
    assert io.published(0)[-1] == 4 * P


def test_world_steps_on_the_timer_only_when_every_vehicle_is_in_failsafe():
    loop, io, clock = make(2)
    commander(loop, io, clock)
    clock.t += 2.1
    loop.on_watchdog()
    assert all(v.failsafe for v in loop.slots) and io.timer == 'on'
    assert io.said('every vehicle in failsafe: stepping on at 1x real time')
    loop.on_step_timer()
    assert io.calls[-4:-2] == [('advance', 0, None, 0), ('advance', 1, None, 0)]


# ---------------------------------------------------------------------------
# properties over random event sequences
# ---------------------------------------------------------------------------

EVENTS = st.lists(st.tuples(
    st.sampled_from(['answer', 'stale', 'future', 'watchdog', 'timer', 'pubs', 'subs',
                     'progress', 'reset', 'pause', 'unpause']),
    st.integers(0, 2), st.floats(0.0, 0.8)), max_size=120)


def run_events(n, events, recorders=False, mode='lockstep'):
    """Feed events to a loop (n = 0: single vehicle); returns (loop, io)."""
    gate = RecorderGate(3 * P, 1.0, 1000 * P) if recorders and mode == 'lockstep' else None
    loop, io, clock = make(n, recorders=gate, mode=mode)
    nv = len(loop.slots)
    for kind, i, dt in events:
        i %= nv
        clock.t += dt
        if kind == 'answer':
            loop.on_command(i, loop.t_ns, W)
        elif kind == 'stale':
            loop.on_command(i, max(0, loop.t_ns - P), W)
        elif kind == 'future':
            loop.on_command(i, loop.t_ns + P, W)
        elif kind == 'watchdog':
            loop.on_watchdog()
        elif kind == 'timer':
            if io.timer == 'on':
                loop.on_step_timer()
        elif kind == 'pubs':
            io.cmd_pubs[i] = 1 - io.cmd_pubs[i]
        elif kind == 'subs':
            io.state_subs[i] += 1
        elif kind == 'progress' and gate is not None:
            loop.on_progress('rec', max(0, loop.t_ns - int(dt * 10) * P))
        elif kind == 'reset':
            loop.on_reset()
        elif kind in ('pause', 'unpause'):
            loop.reconfigure(replace(loop.s, paused=kind == 'pause'))
    return loop, io


@settings(max_examples=300, derandomize=True, deadline=None)
@given(st.integers(0, 3), EVENTS, st.booleans(), st.sampled_from(['lockstep', 'realtime']))
def test_stamps_advance_one_period_per_step_and_every_vehicle_steps_together(n, events, rec,
                                                                            mode):
    loop, io = run_events(n, events, rec, mode)
    nv = len(loop.slots)
    seqs = [io.published(i) for i in range(nv)]
    assert all(s == seqs[0] for s in seqs), 'every vehicle publishes the same stamps'
    stamps = seqs[0]
    assert stamps == sorted(set(stamps)), 'never two states with one stamp'
    assert all(b - a in (P, 2 * P) for a, b in zip(stamps, stamps[1:]))  # 2P: a reset
    adv = [c for c in io.calls if c[0] == 'advance']
    for k in range(0, len(adv), nv):               # one advance per vehicle per step, from t_k
        group = adv[k:k + nv]
        assert [c[1] for c in group] == list(range(nv))
        assert len({c[3] for c in group}) == 1
    if stamps:
        assert loop.t_ns == stamps[-1] or loop.unpublished


@settings(max_examples=300, derandomize=True, deadline=None)
@given(EVENTS, st.booleans(), st.sampled_from(['lockstep', 'realtime']))
def test_a_world_of_one_is_the_single_vehicle_simulator(events, rec, mode):
    """Same events, same requests (advance, publish, re-send, reset, timers,
    rejections) and the same failsafe episodes: one state machine for both."""
    _, single = run_events(0, events, rec, mode)
    _, world = run_events(1, events, rec, mode)
    assert single.calls == world.calls
    assert ([k for k, _ in single.logs] == [k for k, _ in world.logs])


@pytest.mark.parametrize('n', [1, 3])
def test_a_world_in_lockstep_with_answers_never_fails_safe(n):
    """Every vehicle answering each state within the timeout, in a changing order and
    with a repeated answer: no failsafe, exactly one step per round of answers."""
    loop, io, clock = make(n)
    commander(loop, io, clock)
    for k in range(50):
        order = [(k + j) % n for j in range(n)]
        for j, i in enumerate(order):
            if j == n - 1 and n > 1:
                loop.on_command(order[0], loop.t_ns, W)     # repeated: ignored
            loop.on_command(i, loop.t_ns, W)
        clock.t += 0.3
        loop.on_watchdog()
    assert not any(v.failsafe for v in loop.slots)
    assert io.published(0) == [k * P for k in range(51)]

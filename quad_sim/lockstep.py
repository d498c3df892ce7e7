"""quad_sim.lockstep: the simulator's stepping state machine, ROS-free.

One vehicle is a world of one: ``SimLoop`` decides, for N >= 1 vehicles sharing one
sim time t_k, when the world steps (lockstep: every vehicle not in failsafe has
answered state t_k; realtime: on a wall-clock timer), which vehicle is in failsafe,
when a state is re-sent, when the start gate opens and the run ends, and when a slow
recorder holds the next step (quad_ros.recorder_gate). quad_sim.node feeds it events
(validated commands, watchdog and timer ticks, recorder progress, reset, parameter
changes) and carries out what it asks through ``SimIO`` (integrate, publish, re-send,
log, timers). The behaviour, in full, is the module docstring of quad_sim.node.

Times: sim time in integer nanoseconds (``t_ns``); wall time in seconds from the
injected monotonic ``clock`` (wall time is used only to detect a dead peer, to pace
failsafe and realtime steps, and for re-sends)."""
from __future__ import annotations

import time
from typing import Callable, Optional, Protocol, Sequence

from quad_ros.recorder_gate import RecorderGate
from quad_sim.settings import SimSettings

__all__ = ['SimIO', 'SimLoop', 'RESEND_PERIOD_S', 'NO_END_NS']

#: Waiting for an answer, the latest state is re-sent this often (wall time [s]).
RESEND_PERIOD_S = 0.2
#: max_sim_time_s = 0: no end.
NO_END_NS = 2 ** 63 - 1
#: Realtime: at most this many steps in one timer tick to catch up with the wall clock.
MAX_CATCH_UP_STEPS = 10


class SimIO(Protocol):
    """What SimLoop asks of its node. Vehicle i is s.vehicles[i] (world mode) or the
    one vehicle (i = 0)."""

    def advance(self, i: int, cmd: Optional[list], t_ns: int) -> None:
        """Integrate vehicle i over [t_ns, t_ns + control period] with cmd (rotor speeds
        [rad/s]; None: the failsafe command)."""

    def publish(self, i: int, t_ns: int) -> None:
        """Publish vehicle i's state at t_ns (odom_ned first; vehicle 0 also /clock)."""

    def resend(self, i: int) -> None:
        """Publish vehicle i's latest state again on every topic (the same messages: odom_ned,
        odom, imu, the latest gps fix; vehicle 0 also /clock)."""

    def reset(self, i: int, t_ns: int) -> None:
        """Vehicle i back to its initial state at sim time t_ns."""

    def command_publishers(self, i: int) -> int:
        """Publishers of vehicle i's motor_speeds in the graph."""

    def state_subscribers(self, i: int) -> int:
        """Subscriptions matched by vehicle i's state publishers (odom_ned, odom, imu, gps;
        vehicle 0 also /clock), summed: a rise is a new subscriber somewhere."""

    def missing_subscribers(self) -> list:
        """start_subscribers entries not yet seen and matched ('<topic> n/N')."""

    def recorders_not_ready(self, reported) -> list:
        """The recorders this node sees (publishers of the recorder progress topic) that
        are not in ``reported`` (names that have reported progress), and, if any recorder
        is seen, the state topics with a subscription seen but not matched yet;
        descriptions, [] when every recorder seen is ready (or none is seen)."""

    def reject(self, i: Optional[int], kind: str, text: str) -> None:
        """Count and log (throttled) a rejected message of vehicle i's motor_speeds
        (None: the recorder progress topic)."""

    def info(self, text: str, throttle_s: Optional[float] = None) -> None: ...

    def warning(self, text: str, throttle_s: Optional[float] = None) -> None: ...

    def start_step_timer(self, period_s: float) -> None:
        """Call SimLoop.on_step_timer every period_s of wall time from now on."""

    def stop_step_timer(self) -> None: ...

    def pause_step_timer(self) -> None: ...

    def resume_step_timer(self) -> None:
        """Restart a paused step timer (its period counted from now)."""

    def start_gate_timer(self) -> None:
        """Call SimLoop.on_gate_timer every 20 ms of wall time until stopped."""

    def stop_gate_timer(self) -> None: ...


class _Slot:
    """One vehicle's lockstep bookkeeping."""
    __slots__ = ('name', 'cmd_topic', 'pending', 'failsafe', 'failsafe_since_ns',
                 'commands_accepted', 'latest_cmd', 'n_cmd_pubs', 'n_state_subs',
                 'commander_seen', 'stale_commands')

    def __init__(self, name: str, cmd_topic: str):
        self.name = name
        self.cmd_topic = cmd_topic
        self.pending = None                # command for t_k (rotor speeds) or None
        self.failsafe = False
        self.failsafe_since_ns = 0         # t_k when the failsafe began
        self.commands_accepted = 0
        self.latest_cmd = None             # realtime: (speeds, wall time)
        self.n_cmd_pubs = 0
        self.n_state_subs = 0
        self.commander_seen = False
        self.stale_commands = 0


class SimLoop:
    """The stepping state machine for ``s.vehicles`` (or one unnamed vehicle), with its
    node's ``io`` and its motor_speeds topics ``cmd_topics`` (one per vehicle, for the
    log lines). ``recorders``: the recorder gate (lockstep with wait_for_recorders), or
    None. Call ``start()`` once the node is ready."""

    def __init__(self, s: SimSettings, io: SimIO, cmd_topics: Sequence[str],
                 recorders: Optional[RecorderGate] = None,
                 clock: Callable[[], float] = time.monotonic):
        self.s = s
        self.io = io
        self.clock = clock
        self.recorders = recorders
        self.world = bool(s.vehicles)
        names = s.vehicles or ('',)
        assert len(cmd_topics) == len(names), (cmd_topics, names)
        self.slots = [_Slot(n, t) for n, t in zip(names, cmd_topics)]
        self.t_ns = 0
        self.t_end_ns = s.max_sim_time_ns or NO_END_NS
        self.halted = s.paused           # paused or finished (max_sim_time_s)
        self.finished = False
        self.unpublished = False         # state t_k not published yet (paused)
        self.held = False                # every command for t_k is in; a recorder is behind
        self.stepping = False            # a step timer runs (every vehicle in failsafe, or realtime)
        self.subscribers_checked = False  # start_subscribers seen and matched
        self._gate_timer = False
        self._gate_start = self._gate_end = 0.0
        self._rt_anchor = (0.0, 0)       # realtime: (wall time, sim time due then)
        self._rt_fresh = True
        self.commander_seen = False
        self.said_waiting = False
        # The first step of a lockstep run started by hand waits for recorders (see
        # _first_step_ready); a launcher's start_subscribers gate replaces it.
        self.first_gate = (s.mode == 'lockstep' and recorders is not None
                           and s.recorder_discovery_s > 0 and not s.start_subscribers)
        self._first_gate_since: Optional[float] = None
        self._first_gate_said = False
        self._first_gate_waits = False
        now = clock()
        self.wait_since = now
        self.last_send = now

    # -- introspection --------------------------------------------------------
    @property
    def stale_commands(self) -> list:
        """Per vehicle: commands that answered an older state (ignored)."""
        return [v.stale_commands for v in self.slots]

    def _t(self) -> str:
        return f't={self.t_ns * 1e-9:.3f} s'

    def _tick_period(self) -> float:
        return self.s.control_period_ns * 1e-9 / self.s.real_time_factor

    # -- start, publish, step ---------------------------------------------------
    def start(self) -> str:
        """Publish the state at t=0 unless paused; returns what happened (for the
        node's start-up line)."""
        if self.s.paused:
            self.unpublished = True
            return 'paused: nothing published until paused is set to false'
        self._publish_all()
        self._start_realtime_unless_held()
        return 'state published at t=0'

    def _publish_all(self):
        """Publish state t_k of every vehicle; the wait for answers starts now."""
        self.held = False
        for i, v in enumerate(self.slots):
            v.pending = None
            self.io.publish(i, self.t_ns)
        self.wait_since = self.last_send = self.clock()
        if self._first_gate_since is None:
            self._first_gate_since = self.wait_since   # recorder discovery starts now

    def _step(self):
        """Advance every vehicle one control period with its pending command (the
        failsafe command if it has none) and publish t_{k+1}."""
        for i, v in enumerate(self.slots):
            self.io.advance(i, v.pending, self.t_ns)
        self.t_ns += self.s.control_period_ns
        self._publish_all()
        if self.t_ns >= self.t_end_ns:
            self._finish()

    def _try_step(self):
        """Step once every vehicle not in failsafe has its command for t_k (and at least
        one command is in: with every vehicle in failsafe the step timer steps), unless a
        recorder is too far behind (then progress or the watchdog steps later)."""
        ready = False
        for v in self.slots:
            if v.pending is not None:
                ready = True
            elif not v.failsafe:
                return
        if ready:
            now = self.clock()
            self.held = not self._first_step_ready(now) or self._recorders_hold(now)
            if self.held:
                self.wait_since = now    # the commands are in: the failsafe clock is idle
            else:
                self._step()

    # -- commands -------------------------------------------------------------
    def on_command(self, i: int, stamp_ns: int, w: list) -> None:
        """A valid motor_speeds command of vehicle i (stamp = the state it answers)."""
        if self.halted:                  # paused or finished: motor_speeds ignored
            return
        v = self.slots[i]
        if self.s.mode == 'realtime':
            v.latest_cmd = (w, self.clock())
            if not self.stepping:
                self._start_realtime()
            return
        if stamp_ns != self.t_ns:
            if stamp_ns > self.t_ns:
                self.io.reject(i, 'future_stamp', f'stamp {stamp_ns} ns is ahead of the '
                               f'latest state t={self.t_ns} ns')
            else:
                v.stale_commands += 1
                if v.failsafe and stamp_ns > v.failsafe_since_ns:
                    # Its controller is back but answers, from its queue, the states the
                    # failsafe published meanwhile: stop stepping for it and wait for its
                    # answer to t_k, or it would never catch up.
                    self._leave_failsafe(v)
            return
        if v.pending is not None:
            return                       # a repeated answer (to a re-sent state)
        v.pending = w
        v.commands_accepted += 1
        if v.failsafe:
            self._leave_failsafe(v)
        self._try_step()

    # -- recorder back-pressure (quad_ros.recorder_gate) -----------------------------
    def on_progress(self, name: str, stamp_ns: Optional[int]) -> None:
        """Recorder ``name`` has taken /clock up to stamp_ns (None: it finished)."""
        what = self.recorders.report(name, stamp_ns, self.clock(), self.t_ns)
        if what == 'finished':
            self.io.info(f'recorder {name} finished: not waiting for it')
        elif what == 'new':
            self.io.info(f'recorder {name} reports progress: lockstep stays within '
                         f'{self.s.recorder_max_lead_steps} steps of it')
        elif what == 'behind':
            self.io.reject(None, 'behind', f'recorder {name} reports t={stamp_ns * 1e-9:.3f} '
                           f's, more than {self.recorders.max_behind_ns // self.s.control_period_ns}'
                           f' steps behind the state {self._t()} (its queues overflowed, or '
                           'not this flight): not waiting for it')
        self._release_held()

    def _recorders_hold(self, now: float) -> bool:
        """Whether the state after t_k must wait for a recorder (says so, throttled)."""
        g = self.recorders
        if g is None:
            return False
        waits = g.waits
        if not g.holds(self.t_ns, now):
            return False
        if g.waits != waits:
            slowest = min(g.recorders.items(), key=lambda kv: kv[1])
            self.io.info(f'waiting for recorder {slowest[0]} (at t={slowest[1] * 1e-9:.3f} s, '
                         f'state {self._t()}; {g.waits} waits so far)', throttle_s=10.0)
        return True

    def _first_step_ready(self, now: float) -> bool:
        """Whether the first step (answering t = 0) may go: recorder_discovery_s of wall
        time after t = 0 was first published (discovery of recorders started with the
        stack), then once every recorder seen has reported and every subscription seen is
        matched, at most startup_timeout_s (then with a warning). While it waits the
        state t = 0 is re-sent, so a recorder that subscribes late gets it and reports."""
        if not self.first_gate:
            return True
        waited = now - self._first_gate_since
        if waited < self.s.recorder_discovery_s:
            if not self._first_gate_said:
                self._first_gate_said = True
                self.io.info(f'first step held {self.s.recorder_discovery_s:g} s while '
                             'recorders started with the stack are discovered '
                             '(recorder_discovery_s)')
            return False
        missing = self.io.recorders_not_ready(set(self.recorders.recorders))
        if missing and waited < self.s.recorder_discovery_s + self.s.startup_timeout_s:
            if not self._first_gate_waits:
                self._first_gate_waits = True
                self.io.info(f'first step held for recorders: {", ".join(missing)} (at most '
                             f'{self.s.startup_timeout_s:g} s)')
            return False
        self.first_gate = False
        if missing:
            self.io.warning(f'first step: recorders still not ready after '
                            f'{self.s.startup_timeout_s:g} s: {", ".join(missing)}; stepping '
                            'anyway')
        elif self.recorders.recorders:
            self.io.info(f'first step: every recorder seen is ready after {waited:.2f} s')
        else:
            self.io.info(f'first step after {waited:.2f} s: no recorder seen')
        return True

    def _release_held(self):
        if not self.halted and self.held:
            self._try_step()

    def _expire_recorders(self, now: float):
        """Forget recorders that hold the lockstep without reporting (killed, hung)."""
        if self.recorders is None:
            return
        for name, stamp in self.recorders.expire(self.t_ns, now):
            self.io.warning(
                f'recorder {name} has not reported for {self.recorders.timeout_s:g} s '
                f'(last at t={stamp * 1e-9:.3f} s, state {self._t()} held): '
                'not waiting for it until it reports again')
        self._release_held()

    # -- watchdog (wall time) and failsafe --------------------------------------
    def on_watchdog(self) -> None:
        """The node's wall-clock watchdog tick (quad_sim.node.WATCHDOG_PERIOD_S)."""
        if self.s.mode == 'realtime':
            self._realtime_wait()
            return
        if self.halted:
            return
        now = self.clock()
        self._expire_recorders(now)
        if self.held:
            if self.first_gate:          # the first step waits for recorders: re-send t=0
                self._resend_waiting(now, self._new_subscribers(), everyone=True)
            return
        lost = []
        fresh = self._new_subscribers()
        for i, v in enumerate(self.slots):
            n_pubs = self.io.command_publishers(i)
            if n_pubs > v.n_cmd_pubs:
                if not v.commander_seen:
                    v.commander_seen = True
                    first = not self.commander_seen
                    self.io.info(f'{v.cmd_topic} publisher found'
                                 + (': lockstep running' if first else ''))
                    if first:
                        self.commander_seen = True
                        self.wait_since = now
                fresh.add(i)
            elif n_pubs == 0 and v.n_cmd_pubs > 0 and not v.failsafe:
                lost.append((i, f'the {v.cmd_topic} publisher disappeared'))
            v.n_cmd_pubs = n_pubs
        if not self.commander_seen:
            if not self.said_waiting:
                self.said_waiting = True
                if self.world:
                    self.io.info(f'waiting for a motor_speeds publisher of '
                                 f'{", ".join(self.s.vehicles)} (lockstep: holding the states '
                                 f'at {self._t()})')
                else:
                    self.io.info(f'waiting for a {self.slots[0].cmd_topic} publisher '
                                 f'(lockstep: holding the state at {self._t()})')
            self._resend_waiting(now, fresh)
            return
        if self.stepping:                # every vehicle in failsafe: the step timer steps
            return
        gone = {i for i, _ in lost}
        for i, v in enumerate(self.slots):
            if v.pending is None and not v.failsafe and i not in gone:
                timeout = (self.s.failsafe_timeout_s if v.commands_accepted
                           else self.s.startup_timeout_s)
                if now - self.wait_since > timeout:
                    lost.append((i, f'no {v.cmd_topic} answer for {self._t()} within '
                                    f'{timeout:g} s'))
        if lost:
            for i, why in lost:
                self._enter_failsafe(self.slots[i], why)
            self._try_step()
            return
        self._resend_waiting(now, fresh)

    def _new_subscribers(self) -> set:
        """The vehicles with more state subscribers than at the last look."""
        fresh = set()
        for i, v in enumerate(self.slots):
            n = self.io.state_subscribers(i)
            if n > v.n_state_subs:
                fresh.add(i)
            v.n_state_subs = n
        return fresh

    def _resend_waiting(self, now: float, fresh: set, everyone: bool = False):
        """While the state t_k waits (for a commander, or for answers): re-send it, on
        every topic, to the vehicles still owing an answer, every RESEND_PERIOD_S and at
        once to a vehicle with a new subscriber, so a late controller, ``ros2 topic echo``,
        RViz or a recorder sees the held state within RESEND_PERIOD_S (a re-sent message
        is the same message: quad-flight's recorder keeps it once)."""
        periodic = now - self.last_send >= RESEND_PERIOD_S
        owing = [i for i, v in enumerate(self.slots)
                 if (everyone or v.pending is None and not v.failsafe)
                 and (periodic or i in fresh)]
        if owing:
            self.last_send = now
            for i in owing:
                self.io.resend(i)

    def _enter_failsafe(self, v: _Slot, reason: str):
        v.failsafe = True
        v.failsafe_since_ns = self.t_ns
        s = self.s
        flying = sum(1 for x in self.slots if not x.failsafe)
        if self.world:
            then = (f'it gets the failsafe command, {flying} other vehicle(s) keep flying in '
                    'lockstep' if flying else
                    f'every vehicle in failsafe: stepping on at {s.real_time_factor:g}x real time')
            self.io.warning(f'failsafe ({s.failsafe_mode}) for {v.name}: {reason}; '
                            f'{then} until its commands answer the latest state')
        else:
            self.io.warning(f'failsafe ({s.failsafe_mode}): {reason}; stepping on at '
                            f'{s.real_time_factor:g}x real time until commands answer the '
                            'latest state')
        if not flying:
            self.stepping = True
            self.io.start_step_timer(self._tick_period())

    def _leave_failsafe(self, v: _Slot):
        v.failsafe = False
        if self.stepping:
            self.stepping = False
            self.io.stop_step_timer()
            self.wait_since = self.last_send = self.clock()   # its full timeout from now
        self.io.info(f'{v.cmd_topic} answers are back at {self._t()}: lockstep resumed'
                     + (f' for {v.name}' if self.world else ''))

    def on_step_timer(self) -> None:
        """The step timer's tick: a failsafe step (lockstep) or a realtime step."""
        if self.s.mode == 'realtime':
            self._realtime_tick()
        elif not self._recorders_hold(self.clock()):
            self._step()

    # -- realtime ---------------------------------------------------------------
    def _start_realtime(self, why: str = 'first command'):
        """Step on the wall clock from now on (the first valid command arrived, or at
        once: see _start_realtime_unless_held)."""
        self.stepping = True
        self._anchor_realtime()
        self.io.start_step_timer(self._tick_period())
        self.io.info(f'{why} at {self._t()}: stepping at {self.s.real_time_factor:g}x '
                     'real time')

    def _start_realtime_unless_held(self):
        """Real time means the clock runs: step from the start (with the failsafe command
        until a command arrives), unless hold_until_first_command."""
        if (self.s.mode == 'realtime' and not self.stepping and not self.halted
                and not self.s.hold_until_first_command):
            self._start_realtime('start')

    def _realtime_wait(self):
        """Realtime with hold_until_first_command, before the first command: re-send the
        state t_k (as the lockstep watchdog does)."""
        if self.halted or self.stepping:
            return
        if not self.said_waiting:
            self.said_waiting = True
            self.io.info('waiting for the first motor_speeds command (realtime: holding the '
                         f'state at {self._t()})')
        self._resend_waiting(self.clock(), self._new_subscribers())

    def _realtime_tick(self):
        """Step as many periods as the wall clock asks since the anchor (one when the
        timer keeps up; more after a late tick, so sim time does not fall behind), each
        with the vehicles' latest commands."""
        now = self.clock()
        for _ in range(self._steps_due(now)):
            self._realtime_commands(now)
            self._step()
            if self.halted:              # max_sim_time_s reached
                break

    def _anchor_realtime(self):
        """Realtime: sim time t_k is due at this wall time (stepping starts or resumes)."""
        self._rt_anchor = (self.clock(), self.t_ns)
        self._rt_fresh = True            # no tick since: a slow first tick is no stall

    def _steps_due(self, now: float) -> int:
        """Steps due at wall time now (sim time = anchor + real_time_factor x wall time
        since, in whole periods; 1 us of slack for the float product). Further behind
        than MAX_CATCH_UP_STEPS (a stalled machine) the anchor moves to now instead:
        one step, and a warning (throttled)."""
        wall0, t0 = self._rt_anchor
        p = self.s.control_period_ns
        due_ns = t0 + int((now - wall0) * self.s.real_time_factor * 1e9 + 1000) // p * p
        n = (due_ns - self.t_ns) // p
        fresh, self._rt_fresh = self._rt_fresh, False
        if n > MAX_CATCH_UP_STEPS:
            if fresh:                    # the node's start-up, not a stall: start from now
                self._rt_anchor = (now, self.t_ns + p)
                return 1
            self.io.warning(f'realtime: {(n - 1) * p * 1e-9:.3f} sim s behind '
                            f'{self.s.real_time_factor:g}x the wall clock at {self._t()}: not '
                            'caught up (the machine cannot keep this rate)', throttle_s=10.0)
            self._rt_anchor = (now, self.t_ns + p)
            return 1
        return max(0, n)

    def _realtime_commands(self, now: float):
        """Each vehicle's command for the next realtime step: its latest, or the failsafe
        command (None) when it has none or the latest is older than failsafe_timeout_s."""
        s = self.s
        for v in self.slots:
            lc = v.latest_cmd
            if lc is not None and now - lc[1] <= s.failsafe_timeout_s:
                if v.failsafe:
                    v.failsafe = False
                    self.io.info(f'{v.cmd_topic} commands are back: failsafe ended')
                v.pending = lc[0]
            else:
                if not v.failsafe:
                    v.failsafe = True
                    why = ('no command yet' if lc is None else
                           f'no command for {s.failsafe_timeout_s:g} s')
                    self.io.warning(f'failsafe ({s.failsafe_mode})'
                                    + (f' for {v.name}' if self.world else '') + f': {why}')
                v.pending = None

    # -- start gate (paused), end (max_sim_time_s), reset, settings ---------------
    def _finish(self):
        self.finished = True
        self.io.info(f'max_sim_time_s = {self.t_end_ns * 1e-9:g} s reached: stopped stepping '
                     f'at {self._t()} (idle, still alive)')
        self._update_gate()

    def _update_gate(self):
        """Halt (paused or finished) or resume, after a change of either."""
        halted = self.s.paused or self.finished
        if halted == self.halted:
            return
        self.halted = halted
        if halted:
            if self.stepping:
                self.io.pause_step_timer()
            return
        if self.s.start_subscribers and not self.subscribers_checked:
            self.halted = True           # until the node sees its subscribers
            self._await_subscribers()
            return
        now = self.clock()
        self.wait_since = self.last_send = now
        for v in self.slots:
            if v.latest_cmd is not None:   # realtime: the held command counts from now
                v.latest_cmd = (v.latest_cmd[0], now)
        if self.stepping:
            self._anchor_realtime()      # paused wall time is not caught up
            self.io.resume_step_timer()
        if self.unpublished:
            self.unpublished = False
            self._publish_all()
        else:                            # t_k was published: the same message again
            for i in range(len(self.slots)):
                self.io.resend(i)
        self.io.info(f'running: state at {self._t()} published')
        self._start_realtime_unless_held()
        if self.t_ns >= self.t_end_ns:
            self._finish()

    def _await_subscribers(self):
        """Unpaused with start_subscribers: hold the first state until the node's own
        graph shows and has matched them (at most startup_timeout_s of wall time)."""
        self._gate_start = self.clock()
        self._gate_end = self._gate_start + self.s.startup_timeout_s
        if self._gate_timer:
            return
        if self.io.missing_subscribers():
            self._gate_timer = True
            self.io.start_gate_timer()
        else:
            self.on_gate_timer()         # all there already: no timer needed

    def on_gate_timer(self) -> None:
        """The start gate's 20 ms check: open it once every expected subscription is
        seen and matched, or at the timeout (with a warning)."""
        missing = self.io.missing_subscribers()
        if missing and self.clock() < self._gate_end:
            return
        if self._gate_timer:
            self._gate_timer = False
            self.io.stop_gate_timer()
        if missing:
            self.io.warning(f'start gate: still not matched after '
                            f'{self.s.startup_timeout_s:g} s: {", ".join(missing)}; '
                            'starting anyway')
        else:
            self.io.info('start gate: every expected subscription matched after '
                         f'{self.clock() - self._gate_start:.2f} s')
        self.subscribers_checked = True
        self._update_gate()              # halted -> running (unless paused again)

    def on_reset(self) -> str:
        """Every vehicle back to its initial state; returns the log line. Sim time is
        not reset (it must stay monotonic): the reset state is t_{k+1}, in both modes
        (never two different states with one stamp; realtime used to publish it at t_k)."""
        self.held = False                # held commands answer the old state
        for v in self.slots:
            v.pending = None
        self.t_ns += self.s.control_period_ns
        for i in range(len(self.slots)):
            self.io.reset(i, self.t_ns)
        if self.halted:
            self.unpublished = True      # published on resuming
        else:
            self._publish_all()
        msg = f'reset to the initial state at {self._t()}'
        self.io.info(msg)
        if not self.halted and self.t_ns >= self.t_end_ns:
            self._finish()
        return msg

    def reconfigure(self, s: SimSettings) -> None:
        """New settings (a run-time parameter change): the step timer's rate, the end
        time, paused."""
        old, self.s = self.s, s
        if s.start_subscribers:
            self.first_gate = False      # a launcher gates the start itself
        if s.real_time_factor != old.real_time_factor and self.stepping:
            self._anchor_realtime()
            self.io.stop_step_timer()
            self.io.start_step_timer(self._tick_period())
            if self.halted:
                self.io.pause_step_timer()
        if s.max_sim_time_ns != old.max_sim_time_ns:
            self.t_end_ns = s.max_sim_time_ns or NO_END_NS
            if self.finished and self.t_ns < self.t_end_ns:
                self.finished = False    # raised: step on (resumed below)
            elif not (self.finished or self.unpublished) and self.t_ns >= self.t_end_ns:
                self._finish()           # the state at t_k >= the new end is out
        self._update_gate()

"""Child processes of a run (no ROS import): starting a node's console script with its
output in a log file, freezing the controllers before the simulator stops (lockstep),
stopping in order (SIGINT, then SIGTERM, then SIGKILL), and telling why a node failed.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from quad_mission.scenarios import PROG, ROLES

__all__ = ['Child', 'hold_lockstep', 'stop_children', 'STOP_TIMEOUTS_S', 'TERM_TIMEOUT_S',
           'RECORDER_DRAIN_S', 'LOCKSTEP_HOLD_S']

STOP_TIMEOUTS_S = {'sim': 5.0, 'planner': 5.0, 'controller': 5.0, 'recorder': 30.0}


TERM_TIMEOUT_S = 3.0


RECORDER_DRAIN_S = 1.0       # between stopping the stack and stopping the recorder


LOCKSTEP_HOLD_S = 0.3        # controllers frozen before the simulators are stopped


def _executable(role: str) -> list[str]:
    """The role's console script next to this Python (a venv or colcon install), else on
    PATH, else ``python -m <module>``."""
    exe, module = ROLES[role][0], ROLES[role][1]
    here = Path(sys.executable).parent
    for cand in (here / exe, Path(sys.argv[0]).resolve().parent / exe):
        if cand.is_file() and os.access(cand, os.X_OK):
            return [str(cand)]
    found = shutil.which(exe)
    return [found] if found else [sys.executable, '-m', module]


def _parent_death_signal():
    """A preexec_fn that makes a child get SIGTERM when quad-flight dies (Linux
    PR_SET_PDEATHSIG; SIGTERM lets the recorder finish its file), or None elsewhere. The
    libc function is looked up here, in the parent: the forked child (of a process with DDS
    threads) then only calls it."""
    try:
        import ctypes
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    sig = int(signal.SIGTERM)
    return lambda: prctl(1, sig)     # 1 = PR_SET_PDEATHSIG


@dataclass
class Child:
    """A started process running one node (or, composed, all of them)."""
    name: str
    roles: tuple            # roles of the nodes it runs
    argv: list
    log_path: Path
    namespace: str = ''
    proc: subprocess.Popen | None = None
    stopping: bool = False
    frozen: bool = False
    log_file: object = None

    def start(self, env: dict):
        self.log_file = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=self.log_file,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                     preexec_fn=_parent_death_signal())

    @property
    def returncode(self):
        return None if self.proc is None else self.proc.poll()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig):
        if self.proc is not None and self.proc.poll() is None:
            try:
                if self.frozen and sig != signal.SIGSTOP:
                    self.proc.send_signal(signal.SIGCONT)   # a stopped process takes no signal
                    self.frozen = False
                self.proc.send_signal(sig)
                if sig == signal.SIGSTOP:
                    self.frozen = True
            except ProcessLookupError:
                pass

    def tail(self, n: int = 12) -> str:
        try:
            lines = self.log_path.read_text(encoding='utf-8', errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(lines[-n:])

    def close(self):
        if self.log_file is not None:
            self.log_file.close()
            self.log_file = None


def _wait_exit(children: list, timeout_s: float, hurry) -> bool:
    """Wait until every child has exited (True) or timeout / hurry() (False)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not any(c.running for c in children):
            return True
        if hurry():
            return False
        time.sleep(0.02)
    return not any(c.running for c in children)


def hold_lockstep(children: list[Child], hurry=lambda: False, freeze: bool = True) -> None:
    """Give the recorder LOCKSTEP_HOLD_S to receive everything the simulator published
    while the simulator is alive but not stepping (a simulator that exits takes the states
    a slow subscriber has not received yet with it). ``freeze``: first freeze (SIGSTOP)
    the controllers, so a lockstep simulator stops stepping at once (an interrupted run;
    LOCKSTEP_HOLD_S is shorter than its failsafe_timeout_s, 0.5 s, after which it would
    step on by itself); not needed when it stopped itself at max_sim_time_s."""
    if not any('recorder' in c.roles and c.running for c in children):
        return
    ctrls = [c for c in children if c.roles == ('controller',) and c.running] if freeze else []
    if freeze and not ctrls:
        return
    for c in ctrls:
        c.signal(signal.SIGSTOP)
    end = time.monotonic() + LOCKSTEP_HOLD_S
    while time.monotonic() < end and not hurry():
        time.sleep(0.02)


def stop_children(groups: list[list[Child]], hurry=lambda: False, timeouts=None) -> None:
    """Stop children group by group: SIGINT, then SIGTERM, then SIGKILL for the ones that
    do not exit in time. ``hurry()`` true (a second Ctrl-C) skips the SIGINT grace. Before
    the recorder is stopped it gets RECORDER_DRAIN_S to write what is still queued (it is
    the slowest subscriber, and stops taking messages at SIGINT)."""
    for gi, group in enumerate(groups):
        live = [c for c in group if c.running]
        if not live:
            continue
        if gi > 0 and any('recorder' in c.roles for c in live):
            end = time.monotonic() + RECORDER_DRAIN_S
            while time.monotonic() < end and not hurry() and all(c.running for c in live):
                time.sleep(0.05)
        for c in live:
            if not c.stopping:      # one SIGINT each: a second one may cut its shutdown short
                c.stopping = True
                c.signal(signal.SIGINT)
        t = max((timeouts or STOP_TIMEOUTS_S).get(r, 5.0) for c in live for r in c.roles)
        if _wait_exit(live, t, hurry):
            continue
        for c in live:
            c.signal(signal.SIGTERM)
        if _wait_exit(live, TERM_TIMEOUT_S, lambda: False):
            continue
        for c in live:
            if c.running:
                c.proc.kill()
                c.proc.wait()


def _stop_groups(children: list[Child]) -> list[list[Child]]:
    """Shutdown order: simulator, then planners and controllers, then the recorder."""
    by = lambda roles: [c for c in children if set(c.roles) & roles]  # noqa: E731
    if any(c.name == 'composed' for c in children):
        return [children]
    return [g for g in (by({'sim'}), by({'planner', 'controller'}), by({'recorder'})) if g]


def _failed_block(c: Child) -> str:
    rc = c.returncode
    why = f'exit status {rc}' if rc is not None and rc >= 0 else f'killed by signal {-rc}'
    tail = c.tail()
    body = '\n'.join('    ' + line for line in tail.splitlines()) if tail else '    (no output)'
    return f'{PROG}: {c.name} failed ({why}); last lines of {c.log_path}:\n{body}'


def _startup_mistake(c: Child) -> str | None:
    """A node's own one-line start-up error (exit status 2), if that is what happened."""
    if c.returncode != 2:
        return None
    lines = [ln for ln in c.tail(5).splitlines() if 'error' in ln.lower()]
    if not lines:
        return None
    # '<node>: error: <what>' -> '<node>: <what>'
    return re.sub(r'^(\S+): error: ', r'\1: ', lines[-1].strip())

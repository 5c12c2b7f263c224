"""Real-time scheduling for the control loop, low priority for everything else.

The loop thread asks for ``SCHED_FIFO`` when the system allows it (root, ``CAP_SYS_NICE`` or an
``RLIMIT_RTPRIO`` grant), else for a negative nice value, else keeps what it has, and says which
in one line with how to grant more. A real-time loop must never lock up the machine, so:

- the schedule busy-waits at most ``spin_us`` per tick, sleeping the rest of every wait;
- ``RLIMIT_RTTIME`` is the watchdog: after ``watchdog_ms`` of CPU without one blocking call the
  kernel sends ``SIGXCPU`` and the handler demotes every thread to normal scheduling (the loop
  goes on, no longer real-time); if that handler cannot run (stuck in C code) the kernel kills
  the process at ``4 × watchdog_ms``;
- and the kernel's own throttling (``sched_rt_runtime_us``, 95 % of each second by default) stays.

Jobs (augment, train, eval, fig4, collect) and the app yield to the loop through
``lower_priority``, usable as ``subprocess.Popen(..., preexec_fn=lower_priority)``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import pwd
import resource
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Literal

from vrimit_tui.errors import ConfigError

_POLICY_NAMES = {
    os.SCHED_OTHER: "other", os.SCHED_BATCH: "batch", os.SCHED_IDLE: "idle",
    os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr",
}
_CAP_IPC_LOCK = 14
_CAP_SYS_NICE = 23
_MCL_CURRENT, _MCL_FUTURE = 1, 2
LIMITS_FILE = "/etc/security/limits.d/90-vrimit.conf"
"""Where docs/realtime.md puts the one-time rtprio/nice grant for the operator (read by pam_limits at login)."""
_HARD_KILL_FACTOR = 4
"""The kernel kills a real-time process that ran this many watchdog periods without blocking."""


@dataclass(frozen=True, slots=True)
class RealtimeConfig:
    """What the loop asks of the scheduler; every request degrades gracefully when refused."""

    enabled: bool = True
    """Ask for more than normal scheduling at all (``--no-realtime`` turns it off)."""
    policy: Literal["fifo", "nice"] = "fifo"
    """``fifo``: SCHED_FIFO, else a negative nice; ``nice``: only the negative nice."""
    priority: int = 50
    """SCHED_FIFO priority 1..99 (ros2_control's controller manager uses 50); clamped to RLIMIT_RTPRIO."""
    nice: int = -10
    """Nice value -20..0 asked for when SCHED_FIFO is refused or not wanted; clamped to RLIMIT_NICE."""
    pin: bool = True
    """Pin the loop thread to the last allowed CPU when more than one is allowed (no migrations)."""
    mlock: bool = False
    """``mlockall`` after start-up so a page fault never stalls a tick (off: it measured no gain here, no swap)."""
    gc_freeze: bool = True
    """Collect once and ``gc.freeze()`` after start-up, so later collections never scan the start-up heap."""
    watchdog_ms: int = 500
    """RLIMIT_RTTIME: CPU a real-time thread may burn without one blocking call before it is demoted [ms]."""
    spin_us: int = 150
    """Busy-wait at most this long before each due time (the rest of the wait sleeps) [µs]."""

    def __post_init__(self) -> None:
        if self.policy not in ("fifo", "nice"):
            raise ConfigError(f"real-time policy must be fifo or nice, got {self.policy!r}")
        if not 1 <= self.priority <= 99:
            raise ConfigError(f"real-time priority must be in 1..99, got {self.priority}")
        if not -20 <= self.nice <= 0:
            raise ConfigError(f"real-time fallback nice must be in -20..0, got {self.nice}")
        if not 10 <= self.watchdog_ms <= 10_000:
            raise ConfigError(f"watchdog_ms must be in 10..10000 ms, got {self.watchdog_ms}")
        if not 0 <= self.spin_us <= 1000:
            raise ConfigError(f"spin_us must be in 0..1000 µs, got {self.spin_us}")


def grant_hint(config: RealtimeConfig) -> str:
    """How to let this user's loop have what ``config`` asks for, in one clause."""
    try:
        user = pwd.getpwuid(os.getuid()).pw_name
    except KeyError:  # a uid without a passwd entry (some containers)
        user = "<user>"
    return (f"to grant it once, put '{user} - rtprio {config.priority}' and '{user} - nice {config.nice}' in "
            f"{LIMITS_FILE} and log in again, or give a dedicated interpreter cap_sys_nice with setcap "
            "(docs/realtime.md)")


@dataclass(frozen=True, slots=True)
class Scheduling:
    """The scheduling a thread actually runs under, read back from the kernel, and one line saying why."""

    policy: str
    """``fifo``, ``rr``, ``other``, ``batch`` or ``idle`` (what ``os.sched_getscheduler`` says)."""
    priority: int
    """Real-time priority (0 unless fifo/rr)."""
    nice: int
    cpu: int | None
    """The one CPU the thread is pinned to, or None when it may run on several."""
    mlocked: bool
    """The process's memory is locked (``VmLck`` > 0)."""
    gc_frozen: bool
    watchdog_ms: int | None
    """RLIMIT_RTTIME soft limit watching this real-time thread [ms]; None when not real-time or unlimited."""
    message: str

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    @property
    def realtime(self) -> bool:
        return self.policy in ("fifo", "rr")

    def panel_line(self) -> str:
        """One short line for the app's loop panel: what the loop got and, short of real-time, how to get it."""
        if self.realtime:
            cpu = f", CPU {self.cpu}" if self.cpu is not None else ""
            return f"real-time: SCHED_{self.policy.upper()} priority {self.priority}{cpu}"
        return (f"no real-time ({self.policy}, nice {self.nice}): grant rtprio once, "
                f"see docs/realtime.md ({LIMITS_FILE})")


def current_scheduling(message: str = "") -> Scheduling:
    """What the kernel says the calling thread runs under; ``message`` explains it."""
    cpus = os.sched_getaffinity(0)
    soft_us, _ = resource.getrlimit(resource.RLIMIT_RTTIME)
    name = _policy_name(0)
    watched = name in ("fifo", "rr") and soft_us != resource.RLIM_INFINITY
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    return Scheduling(
        policy=name, priority=os.sched_getparam(0).sched_priority, nice=nice,
        cpu=next(iter(cpus)) if len(cpus) == 1 else None, mlocked=_locked_kib() > 0,
        gc_frozen=gc.get_freeze_count() > 0,
        watchdog_ms=soft_us // 1000 if watched else None,
        message=message or f"normal scheduling ({name}, nice {nice}): real-time not requested",
    )


def enter_realtime(config: RealtimeConfig) -> Scheduling:
    """Give the calling thread (the loop) the best scheduling ``config`` asks for and the system allows.

    Call it after start-up (models loaded, first allocations done) and from the main thread, which
    handles the watchdog's signal. Never raises for a refusal: the result says what was granted.
    """
    if not config.enabled:
        _state.message = f"real-time scheduling off: {_plain()}"
        return current_scheduling(_state.message)
    if _state.before is None:
        _state.before = _Before()
    notes: list[str] = []
    got = _ask_fifo(config, notes) if config.policy == "fifo" else None
    if got is None:
        got = _ask_nice(config, notes)
    if config.pin:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:
            os.sched_setaffinity(0, {cpus[-1]})
            got += f", pinned to CPU {cpus[-1]}"
    if config.gc_freeze:
        gc.collect()
        gc.freeze()
        got += ", GC frozen"
    if config.mlock:
        got += _lock_memory(notes)
    if _policy_name(0) == "fifo":
        _arm_watchdog(config.watchdog_ms)
        got += f"; the watchdog demotes it after {config.watchdog_ms} ms without a sleep"
    message = got + ("; " + "; ".join(notes) if notes else "")
    _state.message = message
    return current_scheduling(message)


def leave_realtime() -> Scheduling:
    """Undo ``enter_realtime`` for the calling thread: the policy, nice and CPUs it had before, memory
    unlocked, GC unfrozen, watchdog disarmed (the loop benchmark alternates both in one run)."""
    before, _state.before = _state.before, None
    if before is not None:
        before.restore()
    _state.message = ""
    return current_scheduling()


@contextlib.contextmanager
def realtime(config: RealtimeConfig) -> Iterator[Scheduling]:
    """``enter_realtime`` for the duration of a ``with`` block."""
    try:
        yield enter_realtime(config)
    finally:
        leave_realtime()


def lower_priority(pid: int | None = None, nice: int = 19, batch: bool = True) -> None:
    """Make process ``pid`` (None: this one) yield to the loop: nice 19 and SCHED_BATCH on every thread.

    For a job the app starts: ``subprocess.Popen(cmd, preexec_fn=lower_priority)`` (it runs in the
    child before ``exec``, so every thread and child of the job inherits it). Lowering needs no
    privilege. Start the engine before lowering the app itself, or the engine inherits nice 19.
    """
    if not 0 <= nice <= 19:
        raise ConfigError(f"a lowered nice value must be in 0..19, got {nice}")
    for tid in _threads(pid):
        _lower(tid, nice, batch)


def lower_this_thread(nice: int = 19, batch: bool = True) -> None:
    """``lower_priority`` for the calling thread alone (and the threads it starts from then on): a bench's
    stand-in for a headset yields to the loop while the process that ran the bench keeps its priority."""
    if not 0 <= nice <= 19:
        raise ConfigError(f"a lowered nice value must be in 0..19, got {nice}")
    _lower(threading.get_native_id(), nice, batch)


def _lower(tid: int, nice: int, batch: bool) -> None:
    with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
        if batch:
            os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))


# -- the requests ---------------------------------------------------------------------------------
def _ask_fifo(config: RealtimeConfig, notes: list[str]) -> str | None:
    """SCHED_FIFO at the configured priority, or at the most RLIMIT_RTPRIO allows; None if refused."""
    priority = config.priority
    if not _has_cap(_CAP_SYS_NICE):
        limit = _raise_soft_limit(resource.RLIMIT_RTPRIO)
        if limit < 1:
            notes.append(f"SCHED_FIFO refused (no CAP_SYS_NICE, RLIMIT_RTPRIO 0); {grant_hint(config)}")
            return None
        if limit < priority:
            notes.append(f"priority {priority} asked, RLIMIT_RTPRIO allows {limit}")
            priority = limit
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except PermissionError:
        notes.append("SCHED_FIFO refused by the kernel although permitted: the cgroup may have no "
                     "real-time budget (cpu.rt_runtime_us), e.g. in a container")
        return None
    return f"real-time: SCHED_FIFO priority {priority}"


def _ask_nice(config: RealtimeConfig, notes: list[str]) -> str:
    """The configured negative nice value, or the lowest RLIMIT_NICE allows, or what we have."""
    if os.sched_getscheduler(0) != os.SCHED_OTHER:  # e.g. SCHED_BATCH inherited from a lowered parent
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    now = os.getpriority(os.PRIO_PROCESS, 0)
    floor = config.nice if _has_cap(_CAP_SYS_NICE) else max(config.nice, 20 - _raise_soft_limit(resource.RLIMIT_NICE))
    if floor < now:
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, floor)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    policy = _policy_name(0)
    if nice < 0:
        return f"no real-time: normal scheduling at nice {nice}"
    if config.policy == "nice":
        limit = resource.getrlimit(resource.RLIMIT_NICE)[0]
        notes.append(f"a negative nice is refused (RLIMIT_NICE {limit}); {grant_hint(config)}")
    if nice > 0:
        notes.append(f"nice {nice} was inherited (start the engine before lowering the app's priority)")
    return f"no real-time: {policy} scheduling at nice {nice}"


def _lock_memory(notes: list[str]) -> str:
    """mlockall, with MCL_FUTURE only where a later allocation cannot then fail against RLIMIT_MEMLOCK."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    future = _has_cap(_CAP_IPC_LOCK) or soft == resource.RLIM_INFINITY
    flags = _MCL_CURRENT | (_MCL_FUTURE if future else 0)
    if _libc().mlockall(flags) != 0:
        err = ctypes.get_errno()
        notes.append(f"memory not locked ({os.strerror(err)}; RLIMIT_MEMLOCK {soft // 1024} KiB)")
        return ""
    return ", memory locked" + ("" if future else " (present pages only)")


# -- the watchdog -------------------------------------------------------------------------------
class _Before:
    """The calling thread's scheduling before ``enter_realtime``, so ``leave_realtime`` can restore it."""

    def __init__(self) -> None:
        self.policy = os.sched_getscheduler(0)
        self.param = os.sched_getparam(0)
        self.nice = os.getpriority(os.PRIO_PROCESS, 0)
        self.cpus = os.sched_getaffinity(0)
        self.locked = _locked_kib() > 0
        self.frozen = gc.get_freeze_count() > 0

    def restore(self) -> None:
        try:
            os.sched_setscheduler(0, self.policy, self.param)
        except PermissionError:  # only a privileged thread may clear SCHED_RESET_ON_FORK again
            os.sched_setscheduler(0, self.policy | os.SCHED_RESET_ON_FORK, self.param)
        with contextlib.suppress(PermissionError):  # raising nice back is always allowed; lowering may not be
            os.setpriority(os.PRIO_PROCESS, 0, self.nice)
        os.sched_setaffinity(0, self.cpus)
        if not self.locked and _locked_kib():
            _libc().munlockall()
        if not self.frozen:
            gc.unfreeze()
        # RLIMIT_RTTIME stays: it only counts real-time threads, and a lowered hard limit cannot be raised.
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGXCPU, signal.SIG_DFL)


class _State:
    """Process-wide facts: the message in force, the state to restore, how often the watchdog fired."""

    def __init__(self) -> None:
        self.message = ""
        self.before: _Before | None = None
        self.watchdog_ms = 0
        self.demotions = 0


_state = _State()


def demotions() -> int:
    """How often the watchdog demoted this process's real-time threads."""
    return _state.demotions


def _arm_watchdog(watchdog_ms: int) -> None:
    soft_us = watchdog_ms * 1000
    hard_us = _HARD_KILL_FACTOR * soft_us
    cap = resource.getrlimit(resource.RLIMIT_RTTIME)[1]
    if cap != resource.RLIM_INFINITY:
        soft_us, hard_us = min(soft_us, cap), min(hard_us, cap)
    _state.watchdog_ms = soft_us // 1000
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGXCPU, _on_sigxcpu)
    else:  # no handler can run: the soft limit then kills the process (SIGXCPU's default)
        soft_us = hard_us
    resource.setrlimit(resource.RLIMIT_RTTIME, (soft_us, hard_us))
    # The kernel adds 1 s to the soft limit each time it signals; the setrlimit above re-arms it.


def _on_sigxcpu(signum: int, frame: object) -> None:
    """The kernel says a real-time thread ran ``watchdog_ms`` without blocking: demote all of them."""
    for tid in _threads(None):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if _policy_name(tid) in ("fifo", "rr"):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    _state.demotions += 1
    _state.message = (f"demoted to normal scheduling by the watchdog: a real-time thread ran "
                      f"{_state.watchdog_ms} ms without sleeping")
    signal.signal(signal.SIGXCPU, signal.SIG_IGN)  # no longer real-time: nothing more to stop


def in_force() -> Scheduling:
    """The calling thread's scheduling with the last message ``enter_realtime`` or the watchdog left."""
    return current_scheduling(_state.message)


# -- small system helpers -----------------------------------------------------------------------
def _plain() -> str:
    return f"{_policy_name(0)} scheduling, nice {os.getpriority(os.PRIO_PROCESS, 0)}"


def _policy_name(tid: int) -> str:
    policy = os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK
    return _POLICY_NAMES.get(policy, str(policy))


def _threads(pid: int | None) -> list[int]:
    """Thread ids of process ``pid`` (None: this one); scheduling calls act on one thread each on Linux."""
    return [int(t) for t in os.listdir(f"/proc/{'self' if pid is None else pid}/task")]


def _has_cap(bit: int) -> bool:
    """Whether this process has capability ``bit`` in its effective set (read from /proc)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("CapEff:"):
                return bool(int(line.split()[1], 16) >> bit & 1)
    return False


def _raise_soft_limit(which: int) -> int:
    """Raise the soft limit to the hard one (always allowed) and return it."""
    soft, hard = resource.getrlimit(which)
    if soft != hard:
        resource.setrlimit(which, (hard, hard))
    return hard if hard != resource.RLIM_INFINITY else sys.maxsize


def _locked_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    return 0


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)

"""Real-time scheduling, checked against what the kernel says, in real child processes.

Each case runs where it changes a process's scheduling: in a subprocess or the engine's own
process, never in pytest's. Rights are taken away (CAP_SYS_NICE from the bounding set, the
RLIMIT_RTPRIO/RLIMIT_NICE grants) in ``preexec_fn``, so the fallback is the kernel's refusal.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
from dataclasses import replace

import pytest

from vrimit_tui.bench.loop import parse_mode
from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.engine.process import EngineProcess
from vrimit_tui.engine.realtime import RealtimeConfig, lower_priority
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.receiver import ReceiverConfig

_PR_CAPBSET_DROP = 24
_CAP_SYS_NICE = 23
POLICY = {os.SCHED_OTHER: "other", os.SCHED_BATCH: "batch", os.SCHED_IDLE: "idle", os.SCHED_FIFO: "fifo"}


def _can_fifo() -> bool:
    """Whether a child of this process may ask for SCHED_FIFO (root/CAP_SYS_NICE or an RLIMIT_RTPRIO grant)."""
    try:
        subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"],
                       check=True, capture_output=True, timeout=30)
    except subprocess.CalledProcessError:
        return False
    return True


needs_fifo = pytest.mark.skipif(not _can_fifo(), reason="SCHED_FIFO not permitted here (no CAP_SYS_NICE/RLIMIT_RTPRIO)")


def _no_rights() -> None:
    """preexec_fn: no CAP_SYS_NICE after exec (root only; others lack it anyway), no rtprio/nice grant."""
    ctypes.CDLL(None, use_errno=True).prctl(_PR_CAPBSET_DROP, _CAP_SYS_NICE, 0, 0, 0)
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_NICE, (0, 0))


def _kernel_view(pid: int) -> dict[str, object]:
    """What the kernel says about thread ``pid``'s scheduling (the engine's loop is its main thread)."""
    cpus = os.sched_getaffinity(pid)
    return {
        "policy": POLICY[os.sched_getscheduler(pid) & ~os.SCHED_RESET_ON_FORK],
        "priority": os.sched_getparam(pid).sched_priority,
        "nice": os.getpriority(os.PRIO_PROCESS, pid),
        "cpu": next(iter(cpus)) if len(cpus) == 1 else None,
    }


def _python(code: str, preexec_fn=None, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          preexec_fn=preexec_fn, timeout=timeout_s)


ENGINE_REPORT = """
    import json, os
    from dataclasses import replace
    from vrimit_tui.engine.engine import EngineConfig
    from vrimit_tui.engine.process import EngineProcess
    from vrimit_tui.hand.receiver import ReceiverConfig
    with EngineProcess(replace(EngineConfig(), receiver=ReceiverConfig(port=0))) as engine:
        print(json.dumps({"pid": engine.pid, "ready": engine.scheduling.to_json(),
                          "summary": engine.command("summary")["scheduling"],
                          "kernel": {"policy": os.sched_getscheduler(engine.pid) & ~os.SCHED_RESET_ON_FORK,
                                     "nice": os.getpriority(os.PRIO_PROCESS, engine.pid)}}))
"""


def test_engine_process_reports_the_scheduling_the_kernel_gave_its_loop() -> None:
    with EngineProcess(replace(EngineConfig(), receiver=ReceiverConfig(port=0))) as engine:
        got = engine.scheduling
        kernel = _kernel_view(engine.pid)
        summary = engine.command("summary")["scheduling"]
    assert {k: getattr(got, k) for k in kernel} == kernel
    assert summary == got.to_json()
    if got.policy == "fifo":
        assert got.priority == RealtimeConfig().priority and "SCHED_FIFO" in got.message
        assert got.watchdog_ms == RealtimeConfig().watchdog_ms
    else:
        assert "refused" in got.message and "rtprio" in got.message


def test_engine_without_rights_falls_back_and_says_how_to_grant_them() -> None:
    done = _python(ENGINE_REPORT, preexec_fn=_no_rights)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    ready, kernel = report["ready"], report["kernel"]
    assert ready["policy"] == POLICY[kernel["policy"]] == "other"
    assert ready["nice"] == kernel["nice"] >= 0
    assert ready["watchdog_ms"] is None
    assert "SCHED_FIFO refused (no CAP_SYS_NICE, RLIMIT_RTPRIO 0)" in ready["message"]
    assert "/etc/security/limits.d/" in ready["message"] and " - rtprio 50" in ready["message"]
    assert report["summary"] == ready


ENTER = """
    import json, os
    from vrimit_tui.engine.realtime import RealtimeConfig, enter_realtime
    got = enter_realtime(RealtimeConfig(policy={policy!r}))
    print(json.dumps({{"got": got.to_json(), "policy": os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK,
                      "nice": os.getpriority(os.PRIO_PROCESS, 0)}}))
"""


@needs_fifo
def test_nice_fallback_is_granted_and_read_back() -> None:
    done = _python(ENTER.format(policy="nice"))
    report = json.loads(done.stdout)
    assert report["policy"] == os.SCHED_OTHER and report["nice"] == RealtimeConfig().nice == report["got"]["nice"]
    assert report["got"]["message"].startswith(f"no real-time: normal scheduling at nice {RealtimeConfig().nice}")


def test_refused_nice_says_so() -> None:
    done = _python(ENTER.format(policy="nice"), preexec_fn=_no_rights)
    report = json.loads(done.stdout)
    assert report["nice"] == report["got"]["nice"] >= 0
    assert "a negative nice is refused (RLIMIT_NICE 0)" in report["got"]["message"]


RUNAWAY = """
    import json, os, time
    from vrimit_tui.engine.rate import RateSchedule
    from vrimit_tui.engine.realtime import RealtimeConfig, demotions, enter_realtime, in_force
    print(enter_realtime(RealtimeConfig(watchdog_ms=100)).policy, flush=True)
    schedule, t0, deadline = RateSchedule(1000.0), time.monotonic(), time.monotonic() + 20.0
    # A loop whose every tick overruns its period never sleeps: it must not keep the CPU.
    while os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO and time.monotonic() < deadline:
        schedule.wait()
        end = time.perf_counter_ns() + 2_000_000
        while time.perf_counter_ns() < end:
            pass
    print(json.dumps({"demotions": demotions(), "now": in_force().to_json(), "ran_s": time.monotonic() - t0}))
"""


@needs_fifo
def test_watchdog_demotes_a_runaway_real_time_loop() -> None:
    done = _python(RUNAWAY)
    first, second = done.stdout.splitlines()
    assert first == "fifo"
    report = json.loads(second)
    assert report["demotions"] == 1
    assert report["now"]["policy"] == "other"
    assert "demoted to normal scheduling by the watchdog" in report["now"]["message"]


@needs_fifo
def test_kernel_kills_a_runaway_loop_that_cannot_be_demoted() -> None:
    stuck = """
        import signal
        from vrimit_tui.engine.realtime import RealtimeConfig, enter_realtime
        enter_realtime(RealtimeConfig(watchdog_ms=50))
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGXCPU})  # as if stuck in C code
        while True:
            pass
    """
    done = _python(stuck, timeout_s=30)
    assert done.returncode == -signal.SIGKILL


def test_a_job_started_through_lower_priority_runs_at_nice_19_batch() -> None:
    code = "import os, sys, time; sys.stdout.write('up\\n'); sys.stdout.flush(); time.sleep(30)"
    with subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, preexec_fn=lower_priority) as job:
        try:
            assert job.stdout.readline() == b"up\n"
            for tid in os.listdir(f"/proc/{job.pid}/task"):
                assert os.getpriority(os.PRIO_PROCESS, int(tid)) == 19
                assert os.sched_getscheduler(int(tid)) == os.SCHED_BATCH
        finally:
            job.kill()


def test_lower_priority_reaches_every_thread_of_a_running_process() -> None:
    code = """
        import sys, threading, time
        for _ in range(3):
            threading.Thread(target=time.sleep, args=(30,), daemon=True).start()
        print("up", flush=True)
        time.sleep(30)
    """
    with subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE) as job:
        try:
            assert job.stdout.readline() == b"up\n"
            lower_priority(job.pid)
            tids = [int(t) for t in os.listdir(f"/proc/{job.pid}/task")]
            assert len(tids) == 4
            assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {19}
            assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_BATCH}
        finally:
            job.kill()


@pytest.mark.parametrize("kwargs", [{"priority": 0}, {"priority": 100}, {"nice": 5}, {"policy": "rr"},
                                    {"watchdog_ms": 1}, {"spin_us": 5000}])
def test_bad_realtime_config(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        RealtimeConfig(**kwargs)


def test_engine_refuses_a_spin_longer_than_its_period() -> None:
    with pytest.raises(ConfigError, match="longer than one period"):
        EngineConfig(rate_hz=2000.0, realtime=RealtimeConfig(spin_us=600))


def test_engine_cli_off_switch_and_priority() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "vrimit_tui", "engine", "--listen", "127.0.0.1:0", "--headless", "--json",
         "--duration", "0.3", "--no-realtime"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    scheduling = json.loads(done.stdout)["scheduling"]
    assert scheduling["policy"] == "other" and scheduling["cpu"] is None and not scheduling["gc_frozen"]
    assert "vrimit: scheduling: real-time scheduling off" in done.stderr
    bad = subprocess.run([sys.executable, "-m", "vrimit_tui", "engine", "--rt-priority", "0"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "priority must be in [1, 99]" in bad.stderr


def test_bench_loop_reports_each_mode_side_by_side_under_load() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "vrimit_tui", "bench", "loop", "--seconds", "0.4", "--window", "0.2", "--load", "1",
         "--modes", "default,realtime"], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["load"]["processes"] == 1
    assert [row["mode"] for row in result["table"]] == ["default", "realtime"]
    default, rt = result["modes"]["default"], result["modes"]["realtime"]
    assert default["scheduling"]["policy"] == "other"
    assert rt["scheduling"]["policy"] in ("fifo", "other")
    for mode in (default, rt):
        assert mode["engine"]["ticks"] > 0 and mode["reference"]["ticks"] > 0
        assert set(mode["targets"]) >= {"on_time_at_least_99.5_percent", "latency_p99_below_2_ms"}


def test_bench_modes_switch_realtime_features() -> None:
    assert parse_mode("default") == RealtimeConfig(enabled=False)
    assert parse_mode("realtime-pin+mlock+spin50") == RealtimeConfig(pin=False, mlock=True, spin_us=50)
    assert parse_mode("nice-gc") == RealtimeConfig(policy="nice", gc_freeze=False)
    for bad in ("fast", "default+mlock", "realtime+spin5000", "realtime+gpu"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_mode(bad)


AS_USER = """
    import ctypes, json, os, sys
    from dataclasses import replace
    from vrimit_tui.engine.engine import Engine, EngineConfig
    from vrimit_tui.hand.receiver import ReceiverConfig
    # Start-up as the launching user (the interpreter and its packages live where only it may read),
    # then become the unprivileged operator for good before the loop asks for anything.
    engine = Engine(replace(EngineConfig(rate_hz=1000.0), receiver=ReceiverConfig(port=0)))
    uid, gid, keep_sys_nice = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "cap_sys_nice"
    libc = ctypes.CDLL(None, use_errno=True)
    if keep_sys_nice:
        libc.prctl(8, 1, 0, 0, 0)  # PR_SET_KEEPCAPS: keep the permitted set across the change of user
    os.setgroups([])
    os.setresgid(gid, gid, gid)
    os.setresuid(uid, uid, uid)
    if keep_sys_nice:  # only CAP_SYS_NICE left, as `setcap cap_sys_nice+ep` on an interpreter gives it
        class Header(ctypes.Structure):
            _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]
        class Data(ctypes.Structure):
            _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32),
                        ("inheritable", ctypes.c_uint32)]
        caps = (Data * 2)()
        caps[0].effective = caps[0].permitted = 1 << 23
        assert libc.syscall(126, ctypes.byref(Header(0x20080522, 0)), caps) == 0, ctypes.get_errno()  # capset
    got = engine.enter_realtime()
    caps = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("CapEff:"))
    print(json.dumps({"uid": os.getuid(), "caps": caps, "got": got.to_json(), "line": got.panel_line()}), flush=True)
    engine.run(duration_s=3.0)
    print(json.dumps({"ticks": engine.tick_count, "policy": engine.scheduling.policy}), flush=True)
"""


def _operator() -> tuple[int, int, str]:
    """An unprivileged account to run the engine as (``nobody``; the suite runs as root in CI)."""
    import pwd

    entry = pwd.getpwnam("nobody")
    return entry.pw_uid, entry.pw_gid, entry.pw_name


_CAP_SYS_RESOURCE = 24


def _has_cap(bit: int) -> bool:
    with open("/proc/self/status") as f:
        return bool(int(next(line.split()[1] for line in f if line.startswith("CapEff:")), 16) >> bit & 1)


def _can_grant_rtprio() -> bool:
    """Whether ``prlimit`` can raise RLIMIT_RTPRIO to 50 here (CAP_SYS_RESOURCE, or a hard limit already there)."""
    return subprocess.run(["prlimit", "--rtprio=50:50", "--", "true"], capture_output=True).returncode == 0


def _engine_as_operator(rtprio: int, keep: str = "") -> tuple[dict, dict, dict]:
    """The engine run as the unprivileged operator under ``prlimit --rtprio`` (the grant a limits.d line
    gives at login), or holding only CAP_SYS_NICE (``keep="cap_sys_nice"``, the setcap grant): what it
    reported, what the kernel says of its loop while it ticks, and its end."""
    assert os.geteuid() == 0, "becoming another user needs root (CI runs the suite as root)"
    uid, gid, _ = _operator()
    cmd = ["prlimit", f"--rtprio={rtprio}:{rtprio}", "--nice=0:0", "--", sys.executable, "-c",
           textwrap.dedent(AS_USER), str(uid), str(gid), keep or "-"]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as child:
        report = json.loads(child.stdout.readline() or "{}")
        with open(f"/proc/{child.pid}/sched") as f:
            sched = {k.strip(): v.strip() for k, _, v in (line.partition(":") for line in f) if v}
        kernel = {"policy": POLICY[os.sched_getscheduler(child.pid) & ~os.SCHED_RESET_ON_FORK],
                  "priority": os.sched_getparam(child.pid).sched_priority, "proc_sched_policy": int(sched["policy"]),
                  "uid": os.stat(f"/proc/{child.pid}").st_uid}
        end = json.loads(child.stdout.readline() or "{}")
        err = child.stderr.read()
    assert child.returncode == 0, err
    return report, kernel, end


@needs_fifo
def test_an_unprivileged_operator_with_an_rtprio_grant_gets_sched_fifo_from_the_kernel() -> None:
    if not _can_grant_rtprio():
        # This machine's root lacks CAP_SYS_RESOURCE (and the hard limit is 0): nobody can raise
        # RLIMIT_RTPRIO here, so the limits.d grant cannot be made; prove that much, never pass by skipping.
        refused = subprocess.run(["prlimit", "--rtprio=50:50", "--", "true"], capture_output=True, text=True)
        assert "Operation not permitted" in refused.stderr and not _has_cap(_CAP_SYS_RESOURCE)
        pytest.xfail("RLIMIT_RTPRIO cannot be raised on this machine (no CAP_SYS_RESOURCE); the CAP_SYS_NICE "
                     "test below grants real-time another way")
    report, kernel, end = _engine_as_operator(rtprio=50)
    assert report["uid"] == kernel["uid"] == _operator()[0] != 0 and int(report["caps"], 16) == 0
    assert kernel["policy"] == report["got"]["policy"] == "fifo" and kernel["proc_sched_policy"] == os.SCHED_FIFO
    assert kernel["priority"] == report["got"]["priority"] == 50
    assert report["line"].startswith("real-time: SCHED_FIFO priority 50")
    assert end["ticks"] > 1000 and end["policy"] == "fifo"


@needs_fifo
def test_an_unprivileged_operator_holding_only_cap_sys_nice_gets_sched_fifo_from_the_kernel() -> None:
    report, kernel, end = _engine_as_operator(rtprio=0, keep="cap_sys_nice")
    assert report["uid"] == kernel["uid"] == _operator()[0] != 0 and int(report["caps"], 16) == 1 << 23
    assert kernel["policy"] == report["got"]["policy"] == "fifo" and kernel["proc_sched_policy"] == os.SCHED_FIFO
    assert kernel["priority"] == report["got"]["priority"] == 50
    assert report["line"].startswith("real-time: SCHED_FIFO priority 50")
    assert end["ticks"] > 1000 and end["policy"] == "fifo"


def test_an_unprivileged_operator_without_a_grant_gets_the_fallback_and_the_hint() -> None:
    report, kernel, end = _engine_as_operator(rtprio=0)
    name = _operator()[2]
    assert report["uid"] == kernel["uid"] != 0 and int(report["caps"], 16) == 0
    assert kernel["policy"] == report["got"]["policy"] == "other" and kernel["proc_sched_policy"] == os.SCHED_OTHER
    message = report["got"]["message"]
    assert "SCHED_FIFO refused (no CAP_SYS_NICE, RLIMIT_RTPRIO 0)" in message
    assert f"'{name} - rtprio 50'" in message and "/etc/security/limits.d/" in message and "setcap" in message
    assert report["line"].startswith(f"no real-time (other, nice {report['got']['nice']}): grant rtprio once, "
                                     "see docs/realtime.md")
    assert end["ticks"] > 1000 and end["policy"] == "other"

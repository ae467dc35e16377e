"""How pimd's own work beside the control loop is scheduled (robot config `scheduling:`): the
driver's receiving threads, the perception process (the Mid-360 receiver, the map) and the KISS-ICP
process. The systemd unit runs the loop SCHED_FIFO and resets the policy of every thread and process
it starts, so without this they would compete as equals with anything else on the robot's computer
and lose states and frames under load.

Each is set once it runs, always below the loop: a real-time policy only while the loop has one at a
higher priority, else (and where real-time is not permitted) a nice value, never below the loop's own.
Linux only; elsewhere nothing is set."""
from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass, field
from typing import Literal

from pimd.errors import ConfigError

log = logging.getLogger("pimd.scheduling")

POLICIES = {"fifo": getattr(os, "SCHED_FIFO", None), "rr": getattr(os, "SCHED_RR", None),
            "other": getattr(os, "SCHED_OTHER", None)}
REAL_TIME = {POLICIES["fifo"], POLICIES["rr"]} - {None}


@dataclass(frozen=True)
class TaskScheduling:
    policy: Literal["fifo", "rr", "other"] = "fifo"
    priority: int = 50  # 1-98 (fifo, rr); taken only while below the loop's (the unit's CPUSchedulingPriority)
    nice: int = -5  # policy 'other', or the fallback where a real-time policy is not permitted or not below the loop
    cpus: tuple[int, ...] = ()  # CPU affinity (empty: any CPU)

    def validate(self, where: str, path: str) -> None:
        def fail(name: str, value, want: str) -> ConfigError:
            return ConfigError(f"{where}: field '{path}.{name}': {value!r} is not {want}")

        if not 1 <= self.priority <= 98:  # 99 is the kernel's own (watchdog, migration threads)
            raise fail("priority", self.priority, "an integer in [1, 98]")
        if not -20 <= self.nice <= 19:
            raise fail("nice", self.nice, "an integer in [-20, 19]")
        for i, cpu in enumerate(self.cpus):
            if not 0 <= cpu < 1024 or cpu in self.cpus[:i]:
                raise fail(f"cpus[{i}]", cpu, "a CPU number in [0, 1024) listed once")


@dataclass(frozen=True)
class SchedulingConfig:
    """Below the loop, the robot's own state first: the driver's receiving threads (H1: zenoh's; GR-1:
    the CAN reader), then the LiDAR's (a late read loses UDP packets), then the registration after it."""

    receivers: TaskScheduling = field(default_factory=lambda: TaskScheduling(priority=60))
    perception: TaskScheduling = field(default_factory=lambda: TaskScheduling(priority=50))
    odometry: TaskScheduling = field(default_factory=lambda: TaskScheduling(priority=40))


@dataclass(frozen=True)
class LoopScheduling:
    """The control loop's own scheduling, read in its thread: the bound for everything pimd starts."""

    policy: int | None
    priority: int
    nice: int

    @classmethod
    def current(cls) -> "LoopScheduling":
        try:  # the policy without the reset-on-fork flag (the unit's CPUSchedulingResetOnFork sets it)
            policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
            return cls(policy, os.sched_getparam(0).sched_priority, os.getpriority(os.PRIO_PROCESS, 0))
        except (AttributeError, OSError):  # not Linux
            return cls(None, 0, 0)

    @property
    def real_time(self) -> bool:
        return self.policy in REAL_TIME


def apply(task: TaskScheduling, name: str, loop: LoopScheduling, tids: tuple[int, ...] = (0,)) -> str:
    """Schedule the calling thread (0), or the threads or child processes `tids` (threads they start
    later inherit it), as `task` says, below `loop`; returns what was set ("fifo 50", "nice -5", ...).
    Never raises: what cannot be set is logged in one line, naming the setting and why."""
    if POLICIES["other"] is None or loop.policy is None:
        return "unchanged (no Linux scheduling here)"
    got, why = None, ""
    if task.policy != "other":
        if not loop.real_time:
            why = "the control loop is not real-time, and would wait behind its own perception"
        elif task.priority >= loop.priority:
            why = f"priority {task.priority} is not below the control loop's {loop.priority}"
        else:
            try:
                for tid in tids:
                    os.sched_setscheduler(tid, POLICIES[task.policy], os.sched_param(task.priority))
                got = f"{task.policy} {task.priority}"
            except OSError as e:  # EPERM: no CAP_SYS_NICE and RLIMIT_RTPRIO (the unit's LimitRTPRIO) too low
                why = f"not permitted ({e.strerror}; the unit's LimitRTPRIO allows it)"
    if got is None:
        nice = task.nice if loop.real_time else max(task.nice, loop.nice)  # never ahead of the loop
        try:
            for tid in tids:
                os.setpriority(os.PRIO_PROCESS, tid, nice)  # Linux: per thread
            got = f"nice {nice}"
        except OSError as e:  # EPERM below the RLIMIT_NICE (the unit's LimitNICE)
            got = f"nice {os.getpriority(os.PRIO_PROCESS, tids[0])}"
            why += f"{'; ' if why else ''}nice {nice} not permitted ({e.strerror})"
        if why:
            wanted = f"{task.policy} {task.priority} not set: " if task.policy != "other" else ""
            log.warning("%s: scheduling.%s: %s%s; runs at %s", name, name.split()[0], wanted, why, got)
    if task.cpus:
        try:
            for tid in tids:
                os.sched_setaffinity(tid, task.cpus)
            got += f", cpus {','.join(map(str, task.cpus))}"
        except OSError as e:  # a CPU this computer does not have
            log.warning("%s: scheduling.%s.cpus %s not set: %s", name, name.split()[0], list(task.cpus), e.strerror)
    return got


def other_threads() -> tuple[int, ...]:
    """This process's threads but the calling one (Linux thread ids)."""
    try:
        own = threading.get_native_id()
        return tuple(t for t in (int(n) for n in os.listdir("/proc/self/task")) if t != own)
    except OSError:  # no /proc
        return ()

"""The robot config's `scheduling:` for the processes beside the loop: validated on load, and set by
each process on itself, always below the loop (each case in a fresh process, so this one keeps its own)."""
import json
import os
import subprocess
import sys

import pytest

from pimd.errors import ConfigError
from pimd.scheduling import SchedulingConfig
from pimd.typed_config import from_dict

CHILD = """
import json, logging, os, sys
from pimd.scheduling import LoopScheduling, TaskScheduling, apply
logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stderr)
loop_policy, loop_priority, task = json.loads(sys.argv[1])
if loop_policy == "fifo":
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(loop_priority))
    except PermissionError:
        print(json.dumps({"skip": "SCHED_FIFO not permitted here"}))
        sys.exit(0)
loop = LoopScheduling.current()
if loop_policy == "fifo":  # as the unit runs the loop; this process then stands in for one it forks
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
task = TaskScheduling(**{k: tuple(v) if k == "cpus" else v for k, v in task.items()})
got = apply(task, "perception process", loop)
print(json.dumps({"got": got, "policy": os.sched_getscheduler(0), "priority": os.sched_getparam(0).sched_priority,
                  "nice": os.getpriority(os.PRIO_PROCESS, 0), "cpus": sorted(os.sched_getaffinity(0))}))
"""


def run_child(loop_policy: str, loop_priority: int, **task) -> tuple[dict, str]:
    r = subprocess.run([sys.executable, "-c", CHILD, json.dumps([loop_policy, loop_priority, task])],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if "skip" in out:
        pytest.skip(out["skip"])
    return out, r.stderr.strip()


def test_below_a_real_time_loop_the_process_takes_its_real_time_priority():
    out, log = run_child("fifo", 80, policy="fifo", priority=50)
    assert out["got"] == "fifo 50" and out["policy"] == os.SCHED_FIFO and out["priority"] == 50 and log == ""


def test_a_priority_not_below_the_loops_falls_back_to_nice_and_says_why():
    out, log = run_child("fifo", 40, policy="fifo", priority=50, nice=-3)
    assert out["policy"] == os.SCHED_OTHER and out["nice"] == -3 and out["got"] == "nice -3"
    assert log == ("perception process: scheduling.perception: fifo 50 not set: priority 50 is not below the control "
                   "loop's 40; runs at nice -3")


def test_beside_a_loop_that_is_not_real_time_it_never_runs_ahead_of_it():
    """A loop run by hand (no unit): a real-time perception would preempt it, and a nice below the
    loop's would outweigh it: the process takes the loop's nice."""
    out, log = run_child("other", 0, policy="fifo", priority=50, nice=-5)
    assert out["policy"] == os.SCHED_OTHER and out["nice"] == 0
    assert log.endswith("fifo 50 not set: the control loop is not real-time, and would wait behind its own "
                        "perception; runs at nice 0")


def test_cpu_affinity():
    cpu = sorted(os.sched_getaffinity(0))[-1]
    out, _ = run_child("fifo", 80, policy="fifo", priority=40, cpus=[cpu])
    assert out["cpus"] == [cpu] and out["got"] == f"fifo 40, cpus {cpu}"


@pytest.mark.parametrize("data,msg", [
    ({"perception": {"priority": 99}}, "field 'scheduling.perception.priority': 99 is not an integer in [1, 98]"),
    ({"odometry": {"nice": 25}}, "field 'scheduling.odometry.nice': 25 is not an integer in [-20, 19]"),
    ({"odometry": {"cpus": [1, 1]}}, "field 'scheduling.odometry.cpus[1]': 1 is not a CPU number in [0, 1024) "
                                     "listed once"),
    ({"perception": {"policy": "deadline"}}, "field 'scheduling.perception.policy': value 'deadline' is not one of"),
    ({"receiver": {}}, "field 'scheduling.receiver': unknown key"),
])
def test_bad_scheduling_is_refused_naming_the_field(data, msg):
    with pytest.raises(ConfigError) as e:
        from_dict(SchedulingConfig, data, "h1.yaml", "scheduling")
    assert str(e.value).startswith(f"h1.yaml: {msg}"), str(e.value)

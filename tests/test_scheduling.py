"""Real-time scheduling of a real-time emulator (`channel_emulator.scheduling`)."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from channel_emulator import scheduling

CHILD = """
import json, os, subprocess, sys, threading
from channel_emulator.scheduling import normal, real_time
got = real_time(7)
seen = []
thread = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
thread.start(); thread.join()
child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True, text=True, check=True)
mine = os.sched_getscheduler(0)
normal()
print(json.dumps([got, mine, seen[0], int(child.stdout), os.sched_getscheduler(0)]))
"""


def test_zero_leaves_the_scheduling_alone_and_out_of_range_is_refused():
    before = os.sched_getscheduler(0)
    assert scheduling.real_time(0) == "normal" and os.sched_getscheduler(0) == before
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="0 \\(off\\) to 99"):
            scheduling.real_time(bad)


def test_the_thread_its_later_threads_and_processes_run_round_robin_or_it_says_why_not():
    """In a process of its own (the test process keeps its scheduling): where permitted the
    calling thread, a thread it starts and a process it starts all run under SCHED_RR, and
    `normal` puts the calling thread back; where not, it says so and nothing changed."""
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True).stdout
    got, mine, thread, child, after = json.loads(out)
    if got.startswith("normal"):
        assert got == "normal (SCHED_RR 7 not permitted: Operation not permitted)"
        assert mine == thread == child == os.SCHED_OTHER
    else:
        assert got == "SCHED_RR 7"
        assert mine == thread == child == os.SCHED_RR
    assert after == os.SCHED_OTHER


def test_a_refused_policy_is_reported_and_changes_nothing(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert scheduling.real_time(10) == "normal (SCHED_RR 10 not permitted: Operation not permitted)"


def test_the_channel_config_refuses_a_priority_out_of_range():
    from adamap.channel.model import ChannelModel
    from adamap.config import ChannelConfig

    with pytest.raises(ValueError, match="realtime_priority"):
        ChannelModel(ChannelConfig(realtime_priority=100))


@pytest.mark.skipif(shutil.which("setpriv") is None or os.geteuid() != 0, reason="needs root and setpriv (util-linux)")
def test_without_the_capability_it_runs_normally_and_says_so():
    """A process without CAP_SYS_NICE (dropped with setpriv) is refused the policy for real."""
    code = "import os; from channel_emulator.scheduling import real_time; print(real_time(7)); print(os.sched_getscheduler(0))"
    out = subprocess.run(["setpriv", "--bounding-set", "-sys_nice", sys.executable, "-c", code],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert out == ["normal (SCHED_RR 7 not permitted: Operation not permitted)", str(os.SCHED_OTHER)]

"""The launcher's progress from /grid/status (spm_runtime.launcher.StatusWatcher), with real
rclpy in this process and a publisher of SimulatorStatus: while a run steps, the launcher
sleeps between looks and takes what came meanwhile; the line it shows is the newest status,
and the run's last status is never lost."""

import io
import os
import time

import pytest
from spm_msgs.msg import SimulatorStatus

from spm_runtime.dds import free_domain_id, ros_environment
from spm_runtime.launcher import Progress, StatusWatcher
from spm_runtime.qos import STATUS_QOS
from spm_sim import interface


@pytest.fixture
def watcher(monkeypatch):
    """A launcher's status watcher on a domain of its own, its progress written to a string."""
    env = ros_environment(free_domain_id(), many_participants=False)
    for key, value in env.items():  # the watcher sets them: restored after the test
        monkeypatch.setenv(key, os.environ.get(key, value))
    progress = Progress(stream=io.StringIO())
    watcher = StatusWatcher(env, progress)
    yield watcher
    watcher.close()


def status(state: int, step: int) -> SimulatorStatus:
    msg = SimulatorStatus(state=state, step=step, machines_total=54, machines_ready=54)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step * 10_000_000, 1_000_000_000)
    return msg


def test_the_launcher_shows_the_newest_status_of_those_that_came_while_it_slept(watcher):
    pub = watcher.node.create_publisher(SimulatorStatus, interface.STATUS, STATUS_QOS)
    give_up = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 and time.monotonic() < give_up:
        time.sleep(0.05)
    assert pub.get_subscription_count() == 1, "the watcher's subscription was not matched"
    progress = watcher.progress

    for step in range(1, 31):  # more than the subscription keeps (depth 10)
        pub.publish(status(SimulatorStatus.STATE_RUNNING, step))
    watcher.follow_for(0.3)
    assert progress.last.step == 30 and progress.running_since is not None
    assert progress.stream.getvalue().splitlines() == ["step 30  t=0.30 s  real-time factor "
                                                       "0.00  missed 0"]

    for step in range(31, 41):
        pub.publish(status(SimulatorStatus.STATE_RUNNING, step))
    pub.publish(status(SimulatorStatus.STATE_DONE, 40))
    watcher.follow_for(0.3)
    # not a terminal: a running line at most every 5 s, the end always
    assert progress.final is not None and progress.final.step == 40
    assert progress.stream.getvalue().splitlines()[1:] == ["step 40  t=0.40 s  real-time "
                                                           "factor 0.00  missed 0"]

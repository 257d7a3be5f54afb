"""teleop_script against a live sim_node: the final stop always arrives, and a node that dies mid-profile ends
the script with an error instead of a silent hang."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from catheter_sim_ros import teleop_script
from catheter_sim_ros.final_stop import STOP_TIMEOUT
from ros_harness import Observer, start_node, stop_node

RUNS = 50
#: Long enough that a lost final stop cannot hide behind the node's watchdog during the check.
CMD_TIMEOUT = 30.0
#: Simulated seconds from the first state the observer receives after the script returned to the first stopped
#: one: the observer's own lag (CI saw more than 0.2 s) plus the tick the zero lands in, far below CMD_TIMEOUT.
STOPPED_WITHIN = 3.0


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("teleop")
    proc = start_node(tmp, f"cmd_timeout:={CMD_TIMEOUT}")
    obs = Observer("catheter_teleop_observer")
    try:
        obs.wait_for(lambda: len(obs.joints) > 5, timeout=60, what="sim_node publishing joint states")
        yield proc, obs
    finally:
        obs.close()
        stop_node(proc)


def _first_stopped_after(obs, stamp_ns, timeout=15.0):
    """The first joint state stamped after ``stamp_ns`` with zero insertion speed: (wall, stamp, msg)."""
    def found():
        with obs.lock:
            return next((j for j in obs.joints if j[1] > stamp_ns and j[2].velocity[0] == 0.0), None)
    obs.wait_for(lambda: found() is not None, timeout, "a stopped joint state")
    return found()


def _profile(path, segments, rate=50.0):
    path.write_text(yaml.safe_dump({"rate": rate, "segments": segments}))
    return path


def test_final_stop_arrives_in_every_run_when_the_last_segment_is_sent_as_the_script_exits(node, tmp_path):
    """The old exit (publish the zero, destroy the node at once) lost the zero in about one run in eleven; with
    the node's watchdog at 30 s a lost zero leaves the device moving at 10 mm/s, which the observer sees."""
    proc, obs = node
    # the profile's last rate command goes out on the tick before the script ends; alternate the direction
    # so that the catheter stays where it is over the runs
    profiles = [_profile(tmp_path / "fwd.yaml", [{"duration": 0.1, "insertion_rate": 0.01}]),
                _profile(tmp_path / "back.yaml", [{"duration": 0.1, "insertion_rate": -0.01}])]
    delivered = 0
    missed = []
    for i in range(RUNS):
        assert teleop_script.main([str(profiles[i % 2]), "--wait", "30"]) == 0, f"run {i}"
        done = time.monotonic()
        # by node stamps, since the observer may still be draining older states (it shares this process with the
        # script, and lagged by more than 0.2 s in CI): the first stopped state after the script returned must
        # come within STOPPED_WITHIN of the first state received after it (a lost zero keeps the device moving
        # until the 30 s watchdog), and 0.2 s later the device must still be stopped where it was
        _, stamp_done, _ = obs.wait_joint_after(done)
        _, stamp_stop, first = _first_stopped_after(obs, stamp_done)
        _, _, later = obs.wait_joint_after(0.0, 10.0, stamp_ns=stamp_stop + 200_000_000)
        if (stamp_stop - stamp_done) * 1e-9 <= STOPPED_WITHIN and later.velocity[0] == 0.0 and \
                later.position[0] == first.position[0]:
            delivered += 1
        else:
            missed.append((i, (stamp_stop - stamp_done) * 1e-9, list(later.velocity),
                           later.position[0] - first.position[0]))
    assert delivered == RUNS, f"final stop delivered in {delivered} of {RUNS} runs; missed (run, s until stopped, " \
        f"speeds 0.2 s later, insertion change): {missed}"
    assert proc.poll() is None


def test_teleop_script_exits_with_an_error_when_the_node_dies_mid_profile(tmp_path):
    timeout = 3.0
    log = open(tmp_path / "doomed.log", "w")
    doomed = subprocess.Popen([sys.executable, "-m", "catheter_sim_ros.sim_node", "--ros-args", "-r",
                               "__node:=catheter_sim_doomed", "-p", "scene:=catheter_tube"],
                              stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ))
    profile = _profile(tmp_path / "long.yaml", [{"duration": 60.0, "insertion_rate": 0.002}])
    script = subprocess.Popen([sys.executable, "-m", "catheter_sim_ros.teleop_script", str(profile), "--node",
                               "/catheter_sim_doomed", "--wait", "60", "--timeout", str(timeout)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        seen = ""
        end = time.monotonic() + 90
        while "playing" not in seen and time.monotonic() < end and script.poll() is None:
            seen += script.stdout.readline()
        assert "playing" in seen, seen
        time.sleep(1.0)                      # a second of the profile played
        doomed.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        out, _ = script.communicate(timeout=timeout + STOP_TIMEOUT + 30)
        elapsed = time.monotonic() - killed
    finally:
        for p in (script, doomed):
            if p.poll() is None:
                p.kill()
                p.wait()
        log.close()
    assert script.returncode == 1, seen + out
    assert "teleop_script: error: sim_node" in out and ("joint_states stopped" in out or "left the graph" in out), out
    # the script noticed within its timeout (+ the final stop's bound + start-up slack)
    assert elapsed < timeout + STOP_TIMEOUT + 5.0, elapsed


def test_teleop_script_rejects_a_negative_timeout_and_unknown_profiles(tmp_path):
    res = subprocess.run([sys.executable, "-m", "catheter_sim_ros.teleop_script", "advance_twist", "--timeout",
                          "-1"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--timeout: must be >= 0" in res.stderr
    res = subprocess.run([sys.executable, "-m", "catheter_sim_ros.teleop_script", "no_such_profile"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not a built-in profile (available: advance_twist" in res.stderr


def test_teleop_keyboard_switches_between_coaxial_instruments():
    import rclpy
    from rclpy.parameter import Parameter

    from catheter_sim_ros.teleop_keyboard import TeleopKeyboard, instrument_for_key

    names = ("catheter", "guidewire")
    assert instrument_for_key("n", names, 0) == 1 and instrument_for_key("n", names, 1) == 0
    assert instrument_for_key("2", names, 0) == 1 and instrument_for_key("3", names, 0) is None
    assert instrument_for_key("i", names, 0) is None and instrument_for_key("n", (), 0) is None
    if not rclpy.ok():
        rclpy.init()
    one = TeleopKeyboard()
    try:
        assert [p.topic_name for p in one.pubs] == ["/catheter_sim/cmd_vel"]
        one.key("n")                                  # one device: n is an unknown key, a stop
        assert one.active == 0
    finally:
        one.destroy_node()
    coaxial = TeleopKeyboard(parameter_overrides=[Parameter("instruments", value=list(names))])
    try:
        topics = [p.topic_name for p in coaxial.pubs]
        assert topics == ["/catheter_sim/catheter/cmd_vel", "/catheter_sim/guidewire/cmd_vel"]
        assert coaxial.pub is coaxial.pubs[0]
        coaxial.key("n")
        assert coaxial.pub is coaxial.pubs[1]
        coaxial.key("1")
        assert coaxial.active == 0
    finally:
        coaxial.destroy_node()

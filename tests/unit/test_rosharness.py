"""The topic-test harness itself: domain leases, teardown by PID, orphans, shared memory."""
import fcntl
import os
import subprocess
import sys
import textwrap
import time

import pytest

import rosharness
from peghole_sim_bridge import ros_processes


def test_leases_are_exclusive_across_processes(tmp_path, monkeypatch):
    monkeypatch.setattr(ros_processes, "DOMAIN_LOCK_DIR", tmp_path)
    first = ros_processes.lease_domain_id("20-21")
    # Another process holds the other id of the range: no id is left.
    other = 41 - first.domain_id
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import fcntl, os, sys, time
        fd = os.open({str(tmp_path / f'{other}.lock')!r}, os.O_RDWR | os.O_CREAT)
        fcntl.flock(fd, fcntl.LOCK_EX)
        print('locked', flush=True)
        time.sleep(30)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RuntimeError, match="no free ROS_DOMAIN_ID"):
            ros_processes.lease_domain_id("20-21")
        first.release()
        again = ros_processes.lease_domain_id("20-21")
        assert again.domain_id == first.domain_id
        again.release()
    finally:
        holder.kill()
        holder.wait(5)
    # The holder died: its id is free again without any cleanup.
    lease = ros_processes.lease_domain_id(f"{other}-{other}")
    assert lease.domain_id == other
    lease.release()


def test_environment_is_forced_to_loopback_on_the_leased_domain():
    env = ros_processes.ros_environment(33, extra={"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "10.0.0.1"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_DOMAIN_ID"] == "33"
    assert "_ROS_WHEELS_BOOTSTRAP_COMPLETE" not in env
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"  # the test process too


@pytest.mark.parametrize("bad", ["10", "5-3", "0-300", "a-b"])
def test_bad_domain_ranges_raise(bad):
    with pytest.raises(ValueError):
        ros_processes.lease_domain_id(bad)


STUBBORN = textwrap.dedent("""
    import os, signal, subprocess, sys, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, "-c",
        "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"])
    print("child", child.pid, flush=True)
    time.sleep(60)
""")


def test_stop_escalates_to_sigkill_and_leaves_no_orphan(tmp_path):
    proc = ros_processes.NodeProcess("stubborn", [sys.executable, "-c", STUBBORN], dict(os.environ), tmp_path / "s.log")
    deadline = time.monotonic() + 10
    while "child" not in proc.log_text():
        assert time.monotonic() < deadline, proc.log_text()
        time.sleep(0.05)
    child_pid = int(proc.log_text().split()[1])
    started = time.monotonic()
    proc.stop(sigint_timeout=0.5, sigterm_timeout=0.5, sigkill_timeout=3.0)
    assert time.monotonic() - started < 4.0
    assert not os.path.exists(f"/proc/{child_pid}") or "Z" in open(f"/proc/{child_pid}/stat").read().split(")")[1][:3]


def test_stop_uses_sigint_first_for_a_well_behaved_process(tmp_path):
    script = "import sys, time\nprint('ready', flush=True)\ntry:\n    time.sleep(60)\nexcept KeyboardInterrupt:\n    print('clean exit', flush=True)\n    sys.exit(0)\n"
    proc = ros_processes.NodeProcess("polite", [sys.executable, "-c", script], dict(os.environ), tmp_path / "p.log")
    deadline = time.monotonic() + 10
    while "ready" not in proc.log_text():  # Python's SIGINT handler is installed by then
        assert time.monotonic() < deadline, proc.log_text()
        time.sleep(0.02)
    assert proc.stop() == 0
    assert "clean exit" in proc.log_text()


def test_zombie_shm_files_are_the_unlocked_lock_files(tmp_path, monkeypatch):
    monkeypatch.setattr(ros_processes, "SHM_DIR", tmp_path)
    for name in ("fastrtps_0123456789abcdef", "fastrtps_0123456789abcdef_el",
                 "fastrtps_fedcba9876543210", "fastrtps_fedcba9876543210_el"):
        (tmp_path / name).write_bytes(b"")
    with open(tmp_path / "fastrtps_fedcba9876543210_el", "ab") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        names = ros_processes.fastdds_shm_files()
        assert ros_processes.zombie_shm_files(names) == ["fastrtps_0123456789abcdef_el"]


def test_collector_waits_for_a_matching_message_and_times_out_with_a_count():
    collector = rosharness.Collector()
    for k in range(3):
        collector._on_message(k)
    assert collector.wait_for(lambda m: m >= 1, timeout=0.1) == 1
    with pytest.raises(TimeoutError, match="3 messages"):
        collector.wait_for(lambda m: m > 5, timeout=0.05, what="a big one")


def test_collector_keeps_finding_new_messages_after_old_ones_are_trimmed():
    collector = rosharness.Collector(keep=3)
    for k in range(10):
        collector._on_message(k)
    assert collector.snapshot() == [7, 8, 9]
    assert collector.wait_for(lambda m: m >= 8, timeout=0.1) == 8
    collector.clear()
    collector._on_message(10)
    assert collector.wait_for(timeout=0.1) == 10


def test_unmapped_port_segments_are_removed_and_mapped_ones_kept(tmp_path, monkeypatch):
    """Port files nobody maps (left by killed participants) go; a mapped one stays."""
    import mmap

    from peghole_sim_bridge import ros_processes as rp

    monkeypatch.setattr(rp, "SHM_DIR", tmp_path)
    stale = tmp_path / "fastrtps_port11111"
    stale.write_bytes(b"\0" * 4096)
    (tmp_path / "sem.fastrtps_port11111_mutex").write_bytes(b"\0")
    orphan_sem = tmp_path / "sem.fastrtps_port22222_mutex"
    orphan_sem.write_bytes(b"\0")
    live = tmp_path / "fastrtps_port33333"
    live.write_bytes(b"\0" * 4096)
    lock = tmp_path / "fastrtps_port44444_el"
    lock.write_bytes(b"\0")
    with open(live, "r+b") as f, mmap.mmap(f.fileno(), 4096) as m:
        # /proc/self/maps names the mapped file by its real path, which is not under /dev/shm here:
        monkeypatch.setattr(rp, "_mapped_shm_files", lambda: {live.name})
        removed = rp.remove_unmapped_port_segments()
        assert m[0] == 0
    assert set(removed) == {"fastrtps_port11111", "sem.fastrtps_port11111_mutex", "sem.fastrtps_port22222_mutex"}
    assert live.exists() and lock.exists() and not stale.exists() and not orphan_sem.exists()


# ---------------------------------------------------------------------------- run_unless_stalled
def test_a_failure_without_a_stall_is_raised_at_once():
    calls = []

    def scenario(attempt):
        calls.append(attempt)
        assert False, "a real failure"

    with pytest.raises(AssertionError, match="a real failure"):
        rosharness.run_unless_stalled(scenario, counters=lambda: {"skipped": 0})
    assert calls == [1]


def test_a_failure_during_a_stall_is_run_again_and_the_last_attempt_stands():
    counter = {"skipped": 0}
    calls = []

    def stalls_then_passes(attempt):
        calls.append(attempt)
        if attempt == 1:
            counter["skipped"] += 330  # the bridge fell behind real time during this attempt
            assert False, "stale joint state"
        return "ok"

    assert rosharness.run_unless_stalled(stalls_then_passes, counters=lambda: dict(counter)) == "ok"
    assert calls == [1, 2]

    calls.clear()

    def always_stalls(attempt):
        calls.append(attempt)
        counter["skipped"] += 1
        assert False, f"attempt {attempt}"

    with pytest.raises(AssertionError, match="attempt 3"):
        rosharness.run_unless_stalled(always_stalls, attempts=3, counters=lambda: dict(counter))
    assert calls == [1, 2, 3]


def test_the_stall_watch_sees_this_process_not_running():
    import time

    def frozen(attempt):
        if attempt == 1:
            # The GIL held for 0.25 s by C calls stops the watch thread as a stalled machine would.
            _hold_gil(0.25)
            assert False, "stalled"
        return attempt

    assert rosharness.run_unless_stalled(frozen) == 2
    with rosharness.StallWatch() as watch:
        time.sleep(0.05)
    assert watch.worst_s < 0.1


def _hold_gil(seconds: float) -> None:
    """Busy-wait without releasing the GIL (a single regex match on a crafted input)."""
    import re
    import time

    n = 18
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        re.match(r"(a+)+$", "a" * n + "b")  # catastrophic backtracking: one C call, GIL held
        n += 1


def test_counters_that_cannot_be_read_are_no_evidence_of_a_stall():
    calls = []

    def unreadable():
        raise TimeoutError("no diagnostics")

    def scenario(attempt):
        calls.append(attempt)
        assert False, "a real failure"

    with pytest.raises(AssertionError, match="a real failure"):
        rosharness.run_unless_stalled(scenario, counters=unreadable)
    assert calls == [1]

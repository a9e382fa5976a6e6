"""The thread policy: cores from affinity and the cgroup quota; adaptive threads halve while the
process waits for a CPU and come back when the cores are free; every wamkit process applies it."""

from __future__ import annotations

import os

import pytest

from wamkit.runtime.threads import ThreadGovernor, _idle_cpu_s, _quota, _runqueue_wait_ns, available_cores


@pytest.mark.parametrize("files, want", [
    ({"cpu.max": "150000 100000\n"}, 1.5),
    ({"cpu.max": "max 100000\n"}, None),
    ({"cpu/cpu.cfs_quota_us": "300000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 3.0),
    ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),
    ({}, None),
])
def test_the_cgroup_quota_is_read_in_both_layouts(tmp_path, files, want):
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert _quota(tmp_path) == want


def test_available_cores_is_the_affinity_mask():
    assert 1 <= available_cores() <= len(os.sched_getaffinity(0))


def test_the_kernel_reports_runqueue_waits_here():
    wait = _runqueue_wait_ns()
    assert wait is None or wait >= 0


def test_machine_idle_time_is_read_from_proc_stat(tmp_path):
    hz = os.sysconf("SC_CLK_TCK")
    (tmp_path / "stat").write_text(f"cpu  10 0 5 {3 * hz} {hz} 0 0 0 0 0\ncpu0 5 0 2 1 0 0 0 0 0 0\n")
    assert _idle_cpu_s(tmp_path / "stat") == 4.0  # idle + iowait
    assert _idle_cpu_s(tmp_path / "missing") is None
    here = _idle_cpu_s()
    assert here is None or here >= 0


def test_the_governor_halves_under_contention_and_restores_when_free():
    clock = {"t": 0.0, "wait": 0}
    applied = []
    gov = ThreadGovernor(4, every_s=2.0, sample=lambda: (clock["t"], clock["wait"]), apply=applied.append)

    def after(seconds, waited_share):  # each running thread waited this share of the window
        clock["t"] += seconds
        clock["wait"] += int(waited_share * seconds * gov.threads * 1e9)
        return gov.step()

    assert after(1.0, 0.9) is None  # too soon to judge
    assert after(1.5, 0.5) == 2 and after(2.0, 0.5) == 1 and after(2.0, 0.5) is None  # floor: one thread
    assert after(2.0, 0.1) is None  # still some waiting: stay
    assert after(2.0, 0.0) == 2 and after(2.0, 0.01) == 4 and after(2.0, 0.0) is None  # ceiling: `most`
    assert applied == [2, 1, 2, 4] and gov.changes == 4


def test_the_governor_adds_threads_only_into_idle_cores_and_backs_off_after_each_failed_try():
    """Two governed processes on two cores: at one thread each neither waits, but neither may
    double (no idle core); a process that doubles and is halved again waits twice as long before
    its next try, and a doubled count that holds resets the wait."""
    clock = {"t": 0.0, "wait": 0, "idle": 0.0}
    gov = ThreadGovernor(2, every_s=2.0, sample=lambda: (clock["t"], clock["wait"], clock["idle"]),
                         apply=lambda n: None, max_backoff_s=16.0)

    def after(seconds, waited_share, idle_cores):
        clock["t"] += seconds
        clock["wait"] += int(waited_share * seconds * gov.threads * 1e9)
        clock["idle"] += idle_cores * seconds
        return gov.step()

    assert after(2.0, 0.5, 0.0) == 1  # contention: halve; next try no sooner than 2 s later
    assert [after(2.0, 0.0, 0.0) for _ in range(5)] == [None] * 5  # no waits, but no idle core: stay
    tries = []
    for _ in range(40):  # a free core appears, yet every doubling meets contention again
        got = after(2.0, 0.0 if gov.threads == 1 else 0.5, 1.0 if gov.threads == 1 else 0.0)
        if got == 2:
            tries.append(clock["t"])
    gaps = [b - a for a, b in zip(tries, tries[1:])]
    assert gaps == sorted(gaps) and gaps[0] < gaps[-1] and max(gaps) <= 16.0 + 2 * 2.0  # backs off, capped
    while gov.threads == 2:
        after(2.0, 0.5, 0.0)
    while gov.threads == 1:  # the other job ended: the next try holds
        after(2.0, 0.0, 1.0)
    assert after(2.0, 0.0, 0.0) is None and gov.backoff_s == 2.0  # a held window resets the back-off


def test_a_fixed_thread_count_or_one_core_disables_the_governor():
    assert not ThreadGovernor(1, sample=lambda: (0.0, 0)).enabled
    assert not ThreadGovernor(4, sample=lambda: (0.0, None)).enabled  # no schedstat: nothing to judge by



def test_the_installed_wamkit_command_bounds_spinning_before_torch_loads():
    """The console script users run (not ``python -m wamkit``) sets the spin bound first, from a
    plain environment; a value the user set is kept."""
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("wamkit")
    plain = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    out = subprocess.run([str(exe), "info"], env=plain, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "OpenMP spinning: GOMP_SPINCOUNT=100000 (set by wamkit before torch loaded)" in out.stdout
    mine = subprocess.run([str(exe), "info"], env={**plain, "GOMP_SPINCOUNT": "5"}, capture_output=True, text=True,
                          timeout=300)
    assert "OpenMP spinning: GOMP_SPINCOUNT=5 (the environment's)" in mine.stdout

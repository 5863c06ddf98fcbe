"""The machine-floor study (analysis/process_floor.py): its lockstep runs every tick in every
process, and its page count sees what a process touched."""

import os

import pytest

from analysis import process_floor


def test_lockstep_runs_every_tick_and_counts_its_cpu():
    r = process_floor.measure(n=6, hops=2, ticks=200, work_kb=16)
    assert r["robots"] == 6 and r["ticks"] == 200
    # every process did its 200 steps (a failed or short child raises), each over 16 KB of objects
    assert r["cpu_us_per_step"] > 0 and r["wall_s"] > 0
    assert r["sys_us_per_step"] <= r["cpu_us_per_step"]


@pytest.mark.skipif(os.geteuid() != 0, reason="clear_refs of another process needs root")
def test_referenced_pages_follow_what_a_process_touched():
    size = 8 << 20
    go_r, go_w = os.pipe()
    done_r, done_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # a process that allocates 8 MB, then touches it once when told to
        try:
            buf = bytearray(size)
            os.write(done_w, b"r")
            os.read(go_r, 1)
            for k in range(0, size, 4096):
                buf[k] = 1
            os.write(done_w, b"d")
            os.read(go_r, 1)
        finally:
            os._exit(0)
    try:
        assert os.read(done_r, 1) == b"r"
        quiet = []
        for _ in range(3):  # (the least of three windows: see below)
            process_floor.clear_referenced([pid])
            quiet.append(sum(process_floor.referenced([pid]).values()))
        os.write(go_w, b"g")
        assert os.read(done_r, 1) == b"d"
        busy = process_floor.referenced([pid])
    finally:
        os.write(go_w, b"e")
        os.waitpid(pid, 0)
    # KB: a process blocked in read touches next to nothing. The kernel now and then marks some
    # of a forked process's pages referenced on its own (a fork of a large parent, measured:
    # 0 KB in 19 of 20 windows, 504 KB in one; once 1140 KB in a full-suite run), so the least
    # of three windows is what the process did
    assert min(quiet) < 1024, quiet
    # every page was touched once; the kernel may clear some referenced bits again before they
    # are read (this machine runs DAMON, kdamond with paddr monitoring, which samples accesses
    # by clearing them: 87-101 % of the 8 MB were seen, over 21 runs), so most, not all
    assert busy["[anon]"] + busy.get("[heap]", 0) >= size / 1024 * 0.6


def test_a_process_that_fails_ends_the_lockstep(monkeypatch):
    real = process_floor._child

    def child(i, *args):
        if i == 2:
            raise MemoryError  # its neighbours wait for its byte: without the stop they would hang
        real(i, *args)

    monkeypatch.setattr(process_floor, "_child", child)
    with pytest.raises(RuntimeError, match="process 2 of 5 failed"):
        process_floor.measure(n=5, hops=1, ticks=50, work_kb=0)

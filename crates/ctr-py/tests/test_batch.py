"""Batch calls equal the loop over single calls; branch following with snaps; agreement with
the `ctr-control fk` command line on the same inputs; the GIL is released during solves."""

from __future__ import annotations

import hashlib
import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np
import pytest

import ctr
from conftest import DATA, ROBOT_TOML, read_csv

SNAPPER = DATA / "snapper.toml"


def test_solve_batch_equals_loop(robot: ctr.Robot) -> None:
    q = robot.sample_joints(12, seed=5)
    batch = robot.solve_batch(q)
    assert len(batch) == 12 and batch.robot == robot
    singles = [robot.solve(row) for row in q]
    np.testing.assert_array_equal(batch.q, q)
    for name, shape in [("tip", (12, 3)), ("rotation", (12, 3, 3)), ("psi", (12, 3)),
                        ("residual", (12,)), ("stability", (12,)), ("energy", (12,))]:
        a = getattr(batch, name)
        assert a.shape == shape and a.dtype == np.float64, name
        np.testing.assert_array_equal(a, np.array([getattr(s, name) for s in singles]), name)
    assert batch.converged.dtype == np.bool_ and batch.converged.all()
    assert batch.status == [s.status for s in singles]
    assert batch.snaps.dtype == np.int64 and batch.snap_indices.shape == (0,)
    for b, s in zip(batch, singles):
        np.testing.assert_array_equal(b.psi, s.psi)


def test_batch_with_psi0_and_wrench_equals_loop(robot: ctr.Robot) -> None:
    q = robot.sample_joints(5, seed=6)
    cold = robot.solve_batch(q)
    w = np.zeros((5, 6))
    w[:, 0] = np.linspace(0.0, 0.02, 5)
    batch = robot.solve_batch(q, psi0=cold.psi, wrench=w)
    for i in range(5):
        s = robot.solve(q[i], psi0=cold.psi[i], wrench=w[i])
        np.testing.assert_array_equal(batch.tip[i], s.tip)
        assert batch[i].loaded == (i > 0)
    one = robot.solve_batch(q, wrench=w[2])
    np.testing.assert_array_equal(one.tip[4], robot.solve(q[4], wrench=w[2]).tip)


def test_ivp_jacobian_compliance_batches_equal_loops(robot: ctr.Robot) -> None:
    q = robot.sample_joints(6, seed=9)
    psi = robot.solve_batch(q).psi
    ivp = robot.solve_ivp_batch(q, psi)
    assert len(ivp) == 6 and ivp.residual.shape == (6, 3)
    j = robot.jacobian_batch(q)
    c = robot.compliance_batch(q)
    assert j.shape == (6, 3, 6) and c.shape == (6, 3, 3)
    for i in range(6):
        s = robot.solve_ivp(q[i], psi[i])
        np.testing.assert_array_equal(ivp.tip[i], s.tip)
        np.testing.assert_array_equal(ivp.rotation[i], s.rotation)
        np.testing.assert_array_equal(ivp.residual[i], s.residual)
        assert ivp.energy[i] == s.energy
        np.testing.assert_array_equal(j[i], robot.jacobian(q[i]))
        np.testing.assert_array_equal(c[i], robot.compliance(q[i]))
    w = [0.01, 0.0, 0.0, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(robot.jacobian_batch(q[:2], wrench=w)[1],
                                  robot.jacobian(q[1], wrench=w))


def test_empty_batches(robot: ctr.Robot) -> None:
    empty = np.zeros((0, 6))
    assert len(robot.solve_batch(empty)) == 0
    assert robot.solve_batch(empty).tip.shape == (0, 3)
    assert robot.jacobian_batch(empty).shape == (0, 3, 6)
    assert len(robot.follow(empty)) == 0


def snapper_path() -> np.ndarray:
    _, rows = read_csv(DATA / "snapper_path.csv")
    return np.array(rows, dtype=np.float64)


def test_follow_reports_the_snap_of_a_full_turn() -> None:
    """Turning tube 2 of two equally stiff curved tubes through anti-alignment: the branch
    ends at a fold and the robot snaps once, between pi and 2 pi; back at the aligned
    configuration after the turn (the Rust test `rotating_through_a_fold_snaps...`)."""
    robot = ctr.Robot.from_toml(SNAPPER)
    path = snapper_path()
    out = robot.follow(path)
    assert len(out) == len(path)
    assert out.converged.all()
    assert out.snap_indices.shape == (1,)
    k = int(out.snap_indices[0])
    assert math.pi < path[k, 3] < 2 * math.pi
    assert out.status[k] == "snapped" and out.snapped[k] and out.snaps[k] >= 1
    assert out.snapped.sum() == 1 and out[k].status == "snapped"
    assert (out.stability > 0).all()
    np.testing.assert_allclose(out.psi[-1], 0.0, atol=1e-6)
    # the same as following one solution step by step
    sol = robot.solve(path[0])
    for i in range(1, len(path)):
        sol = sol.follow(path[i])
        np.testing.assert_array_equal(sol.tip, out.tip[i])
    # path dependence: coming back from 2 pi, the robot is on the other stable branch just
    # before the forward snap, far from where it was on the way there
    back = robot.follow(path[k - 1:][::-1].copy(), start=robot.solve(path[-1]))
    assert back.converged.all() and back[-1].is_stable
    assert np.linalg.norm(back.tip[-1] - out.tip[k - 1]) > 5e-3


def fk_rows(name: str) -> tuple[list[str], list[list[str]]]:
    return read_csv(DATA / name)


def test_follow_agrees_with_the_fk_command_line(robot: ctr.Robot) -> None:
    """tests/data/fk_khadem2020_path.csv: `ctr-control fk` (branch following) on
    config/samples/khadem2020_path.csv (see tests/data/README.md)."""
    header, rows = fk_rows("fk_khadem2020_path.csv")
    col = {h: i for i, h in enumerate(header)}
    q = np.array([[float(r[col[h]]) for h in header[:6]] for r in rows])
    out = robot.follow(q)
    for i, r in enumerate(rows):
        assert out.status[i] == r[col["status"]], i
        np.testing.assert_allclose(out.tip[i], [float(r[col[c]]) for c in "xyz"], atol=1e-10)
        rot = np.array([float(r[col[f"r{a}{b}"]]) for a in (1, 2, 3) for b in (1, 2, 3)])
        np.testing.assert_allclose(out.rotation[i].ravel(), rot, atol=1e-9)
        np.testing.assert_allclose(out.psi[i], [float(r[col[f"psi{k}"]]) for k in (1, 2, 3)],
                                   atol=1e-8)
        assert out.stability[i] == pytest.approx(float(r[col["stability"]]), rel=1e-5)


def test_cold_solves_agree_with_the_fk_command_line(robot: ctr.Robot) -> None:
    """tests/data/fk_khadem2020_path_cold.csv: `ctr-control fk --cold`."""
    header, rows = fk_rows("fk_khadem2020_path_cold.csv")
    col = {h: i for i, h in enumerate(header)}
    q = np.array([[float(r[col[h]]) for h in header[:6]] for r in rows])
    batch = robot.solve_batch(q)
    tips = np.array([[float(r[col[c]]) for c in "xyz"] for r in rows])
    np.testing.assert_allclose(batch.tip, tips, atol=1e-10)
    assert batch.status == [r[col["status"]] for r in rows]


def test_loads_agree_with_the_fk_command_line(robot: ctr.Robot) -> None:
    """tests/data/fk_khadem2020_loads_cold.csv: `ctr-control fk --cold` with tip wrenches,
    including rows the command line reports as invalid input."""
    header, rows = fk_rows("fk_khadem2020_loads_cold.csv")
    col = {h: i for i, h in enumerate(header)}
    invalid = 0
    for r in rows:
        q = [float(r[col[h]]) for h in header[:6]]
        w = [float(r[col[h]]) for h in ("fx", "fy", "fz", "mx", "my", "mz")]
        if r[col["status"]] == "invalid_input":
            invalid += 1
            with pytest.raises(ctr.CtrError):
                robot.solve(q, wrench=w)
            continue
        sol = robot.solve(q, wrench=w)
        assert sol.status == r[col["status"]]
        np.testing.assert_allclose(sol.tip, [float(r[col[c]]) for c in "xyz"], atol=1e-10)
    assert invalid == 2


def test_follow_of_the_snapper_agrees_with_the_fk_command_line() -> None:
    """tests/data/fk_snapper_path.csv: `ctr-control fk` along a full turn of tube 2."""
    robot = ctr.Robot.from_toml(SNAPPER)
    header, rows = fk_rows("fk_snapper_path.csv")
    col = {h: i for i, h in enumerate(header)}
    out = robot.follow(snapper_path())
    assert out.status == [r[col["status"]] for r in rows]
    assert "snapped" in out.status
    tips = np.array([[float(r[col[c]]) for c in "xyz"] for r in rows])
    np.testing.assert_allclose(out.tip, tips, atol=1e-9)


def test_follow_with_wrench_and_start(robot: ctr.Robot) -> None:
    q = robot.sample_joints(1, seed=2)[0]
    path = np.array([q + [0.0, 0.0, 0.0, 0.0, 0.0, 0.02 * k] for k in range(5)])
    start = robot.solve(path[0])
    out = robot.follow(path[1:], start=start)
    ref = robot.follow(path)
    np.testing.assert_allclose(out.tip, ref.tip[1:], atol=1e-9)
    loaded = robot.follow(path, wrench=[0.0, 0.01, 0.0, 0.0, 0.0, 0.0])
    assert all(s.loaded for s in loaded)
    assert np.linalg.norm(loaded.tip - ref.tip, axis=1).min() > 1e-5


# ---- the GIL ---------------------------------------------------------------------------------

def test_gil_is_released_during_a_batch(robot: ctr.Robot) -> None:
    """While one thread is inside a long batch, the main thread keeps running Python code.
    (If the call held the GIL, the main thread could not run at all until it returned.) The
    batch runs on every core (the default `threads`), long enough to tell even so."""
    q = robot.sample_joints(2000, seed=12)
    done = threading.Event()

    def work() -> None:
        robot.solve_batch(q)
        done.set()

    t = threading.Thread(target=work)
    t0 = time.perf_counter()
    t.start()
    ticks = 0
    while not done.is_set():
        ticks += 1
        time.sleep(0.0005)
    t.join()
    elapsed = time.perf_counter() - t0
    assert elapsed > 0.05, f"workload too small to tell ({elapsed:.3f} s)"
    # sleeping 0.5 ms at a time, the main thread woke up many times during the batch
    assert ticks > 0.2 * elapsed / 0.0005, (ticks, elapsed)


def speedup(work: Callable[[int], object], tries: int) -> float:
    """Best ratio of serial time to two-thread time of `work(0); work(1)` over `tries`."""
    best = 0.0
    for _ in range(tries):
        t0 = time.perf_counter()
        work(0)
        work(1)
        serial = time.perf_counter() - t0
        t0 = time.perf_counter()
        with ThreadPoolExecutor(max_workers=2) as pool:
            list(pool.map(work, (0, 1)))
        best = max(best, serial / (time.perf_counter() - t0))
    return best


def test_threads_are_faster_than_serial_on_two_cores(robot: ctr.Robot) -> None:
    """Two Python threads, each running a batch of 250 cold solves on its own thread
    (`threads=1`), beat running the batches one after the other: throughput at least 1.3x
    (ideal 2x on 2 free cores), best of 5.

    A control measures what the machine offers at the same moment: hashlib hashing, which
    releases the GIL, in the same two threads. When even the control gets no second core (other
    processes keep both busy), the test is skipped rather than judged on a busy machine."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if not cores or cores < 2:
        pytest.skip("needs 2 cores")
    qs = [robot.sample_joints(250, seed=s) for s in (21, 22)]
    robot.solve_batch(qs[0][:5])  # warm up
    blob = b"ctr" * (30 * 1024 * 1024)

    ours = speedup(lambda i: robot.solve_batch(qs[i], threads=1), 5)
    control = speedup(lambda i: hashlib.sha256(blob).digest(), 3)
    if ours <= 1.3:
        ours = max(ours, speedup(lambda i: robot.solve_batch(qs[i], threads=1), 5))
    print(f"two threads vs serial: ctr {ours:.2f}x, GIL-free control {control:.2f}x")
    if ours <= 1.3 and control < 1.5:
        pytest.skip(f"no free second core now (control {control:.2f}x, ctr {ours:.2f}x)")
    assert ours > 1.3, f"threads only {ours:.2f}x faster than serial (control {control:.2f}x)"


@pytest.mark.parametrize("which", ["solve_batch", "follow", "jacobian_batch"])
def test_ctrl_c_stops_a_long_batch(robot: ctr.Robot, which: str) -> None:
    """A batch without the GIL still looks for signals (every 50 ms): Ctrl-C (here
    `_thread.interrupt_main`) ends it with KeyboardInterrupt long before it would finish."""
    import _thread

    q = robot.sample_joints(20000, seed=31)
    call = getattr(robot, which)
    t0 = time.perf_counter()
    call(q[:500])
    full = (time.perf_counter() - t0) * len(q) / 500  # what the whole batch would take
    timer = threading.Timer(0.1, _thread.interrupt_main)
    t0 = time.perf_counter()
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        call(q)
    elapsed = time.perf_counter() - t0
    timer.join()
    assert elapsed < 0.25 * full, (elapsed, full)

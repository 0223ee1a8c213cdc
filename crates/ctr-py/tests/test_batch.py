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
    import signal

    q = robot.sample_joints(20000, seed=31)
    call = getattr(robot, which)
    t0 = time.perf_counter()
    call(q[:500])
    full = (time.perf_counter() - t0) * len(q) / 500  # what the whole batch would take
    # A process started in the background without job control inherits SIGINT ignored, and then
    # interrupt_main does nothing: install Python's own handler for the test, as an interactive
    # session has it.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        timer = threading.Timer(0.1, _thread.interrupt_main)
        t0 = time.perf_counter()
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            call(q)
        elapsed = time.perf_counter() - t0
        timer.join()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert elapsed < 0.25 * full, (elapsed, full)


# ---- a numpy-like batch (issue 21, point 4) -----------------------------------------------------

def test_slices_masks_and_index_arrays_give_batches_of_those_rows(robot: ctr.Robot) -> None:
    q = robot.sample_joints(8, seed=41)
    b = robot.solve_batch(q)
    for index, rows in [(slice(2, 5), [2, 3, 4]), (slice(None, None, -3), [7, 4, 1]),
                        (slice(6, 100), [6, 7]), (slice(5, 2), []),
                        ([0, -1, 3], [0, 7, 3]), (np.array([4, 4]), [4, 4]),
                        (np.arange(8) % 2 == 0, [0, 2, 4, 6]), ([], [])]:
        sub = b[index]
        assert isinstance(sub, ctr.SolutionBatch) and len(sub) == len(rows), index
        np.testing.assert_array_equal(sub.q, q[rows].reshape(len(rows), 6))
        np.testing.assert_array_equal(sub.tip, b.tip[rows].reshape(len(rows), 3))
        assert sub.status == [b.status[r] for r in rows]
        assert sub.robot == robot
    masked = b[b.converged]
    assert len(masked) == int(b.converged.sum())
    assert isinstance(b[np.int64(3)], ctr.Solution)
    np.testing.assert_array_equal(b[np.int64(-1)].tip, b.tip[7])
    with pytest.raises(IndexError, match=r"index 8 is out of range for a batch of 8 rows"):
        b[8]
    with pytest.raises(IndexError, match="out of range"):
        b[2**70]
    with pytest.raises(IndexError, match="out of range"):
        b[np.array([2**63], dtype=np.uint64)]
    with pytest.raises(IndexError, match="out of range"):
        b[[0, 9]]
    with pytest.raises(IndexError, match="boolean mask of length 3 for a batch of 8 rows"):
        b[np.array([True, False, True])]
    with pytest.raises(TypeError, match="batch index: expected an int, a slice"):
        b["tip"]  # type: ignore[call-overload]
    with pytest.raises(TypeError, match="batch index"):
        b[True]  # type: ignore[call-overload]
    with pytest.raises(TypeError, match="batch index"):
        b[np.array([0.5, 1.5])]
    with pytest.raises(IndexError, match="1-D"):
        b[np.zeros((2, 2), dtype=bool)]


def test_arrays_are_built_once_and_read_only(robot: ctr.Robot) -> None:
    """The repro of the issue: a loop over `b.rotation[k]` copied the whole batch at every
    access. Now every access returns the same read-only array."""
    b = robot.solve_batch(robot.sample_joints(50, seed=42))
    for name in ("q", "psi", "tip", "rotation", "residual", "stability", "energy", "wrench",
                 "iterations", "converged", "snapped", "snaps", "valid"):
        a = getattr(b, name)
        assert a is getattr(b, name), name
        assert not a.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            a[0] = a[0]
    mine = b.tip.copy()
    mine[0] = 0.0
    assert b.tip[0, 2] != 0.0


def test_batches_pickle_with_every_number_and_row_error(robot: ctr.Robot) -> None:
    import pickle

    q = robot.sample_joints(6, seed=43)
    q[2, 0] = q[2, 1] + 0.01  # tube 1 behind tube 2: breaks the ordering
    q[4, 5] = float("nan")
    b = robot.solve_batch(q, wrench=[0.01, 0.0, 0.0, 0.0, 0.0, 0.0], on_error="nan")
    back = pickle.loads(pickle.dumps(b))
    assert isinstance(back, ctr.SolutionBatch) and back.robot == robot and len(back) == 6
    for name in ("q", "psi", "tip", "rotation", "residual", "stability", "energy", "wrench"):
        np.testing.assert_array_equal(getattr(back, name), getattr(b, name), name)
    assert back.status == b.status and list(back.valid) == [True, True, False, True, False, True]
    assert [type(e) for e in back.errors] == [type(e) for e in b.errors]
    assert isinstance(back.errors[2], ctr.InvalidJointError) and back.errors[2].row == 2
    assert isinstance(back.errors[4], ctr.NotFiniteError)
    assert str(back.errors[2]) == str(b.errors[2])
    for r in (0, 1, 3, 5):
        assert back[r].iterations == b[r].iterations and back[r].start == b[r].start
    # a sweep worker can return a batch: a process pool pickles it
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=1) as pool:
        remote = pool.submit(robot.solve_batch, q[:2]).result(timeout=300)
    np.testing.assert_array_equal(remote.tip, robot.solve_batch(q[:2]).tip)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(b[[0, 1]])).tip, b.tip[:2])
    with pytest.raises(ValueError, match="not the pickled state"):
        ctr._ctr._batch_from_state(robot, ["converged"], ["warm"], [1.0, 2.0], [None])


def test_on_error_nan_keeps_the_grid_shape_with_each_rows_reason(robot: ctr.Robot) -> None:
    """A workspace grid with rows that break the tube ordering: `on_error="raise"` stops at the
    first (as before); `"nan"` keeps every row, NaN and the reason where there is no
    solution, and the rows that have one equal to a batch of those rows alone."""
    q = robot.sample_joints(10, seed=44)
    bad = [1, 6]
    for r in bad:
        q[r, 1] = q[r, 0] - 0.01  # tube 2 behind tube 1's base
    with pytest.raises(ctr.InvalidJointError) as info:
        robot.solve_batch(q)
    assert info.value.row == 1
    with pytest.raises(ValueError, match=r'`on_error`: expected "raise" .* or "nan"'):
        robot.solve_batch(q, on_error="skip")  # type: ignore[arg-type]
    b = robot.solve_batch(q, on_error="nan")
    assert len(b) == 10 and b.tip.shape == (10, 3)
    good = [r for r in range(10) if r not in bad]
    assert list(np.flatnonzero(~b.valid)) == bad
    assert np.isnan(b.tip[bad]).all() and np.isnan(b.psi[bad]).all()
    np.testing.assert_array_equal(b.q, q)  # the joints as given, invalid rows too
    assert [b.status[r] for r in bad] == ["invalid", "invalid"]
    assert not b.converged[bad].any() and not b.snapped[bad].any()
    ref = robot.solve_batch(q[good])
    np.testing.assert_array_equal(b.tip[good], ref.tip)
    np.testing.assert_array_equal(b[b.valid].psi, ref.psi)
    for r in bad:
        e = b.errors[r]
        assert isinstance(e, ctr.InvalidJointError) and e.row == r and e.constraint
        with pytest.raises(ctr.InvalidJointError, match=f"row {r}"):
            b[r]
    assert all(b.errors[r] is None for r in good)
    assert "invalid=2" in repr(b)
    # the derivative batches: NaN blocks for the rows without a solution
    j = robot.jacobian_batch(q, on_error="nan")
    c = robot.compliance_batch(q, on_error="nan")
    assert j.shape == (10, 3, 6) and c.shape == (10, 3, 3)
    assert np.isnan(j[bad]).all() and np.isnan(c[bad]).all()
    np.testing.assert_array_equal(j[good], robot.jacobian_batch(q[good]))
    np.testing.assert_array_equal(c[good], robot.compliance_batch(q[good]))
    with pytest.raises(ctr.InvalidJointError):
        robot.jacobian_batch(q)
    # a non-finite initial guess in one row is that row's error too
    psi0 = np.zeros((10, 3))
    psi0[4, 2] = np.nan
    g = robot.solve_batch(q, psi0=psi0, on_error="nan")
    assert list(np.flatnonzero(~g.valid)) == [1, 4, 6]
    assert isinstance(g.errors[4], ctr.NotFiniteError) and g.errors[4].argument == "psi0"
    with pytest.raises(ctr.NotFiniteError, match="psi0"):
        robot.solve_batch(q[[0, 4]], psi0=psi0[[0, 4]])
    with pytest.raises(TypeError, match="`on_error`: expected \"raise\" or \"nan\", got int"):
        robot.solve_batch(q, on_error=1)  # type: ignore[arg-type]


def test_to_dict_gives_columns_and_a_flat_table(robot: ctr.Robot) -> None:
    q = robot.sample_joints(4, seed=45)
    q[3, 0] = float("nan")
    b = robot.solve_batch(q, on_error="nan")
    d = b.to_dict()
    for name in ("q", "psi", "tip", "rotation", "wrench", "residual", "stability", "energy",
                 "iterations", "snaps", "converged", "snapped", "valid"):
        np.testing.assert_array_equal(d[name], getattr(b, name), name)
    assert d["status"] == b.status and d["start"][3] is None and d["start"][0] == b[0].start
    assert d["error"][:3] == [None] * 3 and "q[0]" in d["error"][3]
    flat = b.to_dict(flat=True)
    assert all(np.asarray(v).shape == (4,) for v in flat.values())
    assert list(flat)[:9] == ["beta_1", "beta_2", "beta_3", "theta_1", "theta_2", "theta_3",
                              "psi_1", "psi_2", "psi_3"]
    np.testing.assert_array_equal(flat["theta_2"], q[:, 4])
    np.testing.assert_array_equal(flat["tip_y"], b.tip[:, 1])
    np.testing.assert_array_equal(flat["rotation_23"], b.rotation[:, 1, 2])
    np.testing.assert_array_equal(flat["force_x"], b.wrench[:, 0])
    pd = pytest.importorskip("pandas")
    frame = pd.DataFrame(flat)
    assert frame.shape[0] == 4 and frame["status"].tolist() == b.status
    assert frame.loc[~frame["valid"], "error"].str.contains("q").all()


def test_a_forked_worker_runs_batches_after_the_parent_did(robot: ctr.Robot) -> None:
    """The parent's batch started the shared thread pool; a child forked afterwards (the
    default start method of a process pool on Linux, as in `ctr.sweep`) has the pool's state
    but not its threads. It used to wait forever on its first batch; it starts its own pool."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork on this platform")
    q = robot.sample_joints(40, seed=46)
    here = robot.solve_batch(q)  # threads=None: the shared pool of this process
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork"))
    try:
        there = pool.submit(robot.solve_batch, q).result(timeout=300)
        tips = pool.submit(robot.jacobian_batch, q[:3], threads=2).result(timeout=300)
    finally:
        # a hung worker (the old behaviour) must fail the test, not hang it
        for p in list(getattr(pool, "_processes", {}).values()):
            p.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
    np.testing.assert_array_equal(there.tip, here.tip)
    np.testing.assert_array_equal(tips, robot.jacobian_batch(q[:3]))

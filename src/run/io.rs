//! The I/O thread: owns the drives, runs one SYNC cycle per SYNC period, publishes the
//! measurement of every cycle (joint feedback and the newest tip sample), hands the
//! controller's commands to the drives, and performs the end of the run (disable, or quick stop
//! then disable). It never leaves the drives powered without saying so: every path ends in
//! [`ctr_hw::Drives::quick_stop_and_shutdown`] or [`ctr_hw::Drives::shutdown`], which disable every
//! drive until its statusword shows the power stage off, also when the controller thread dies
//! (watchdog) or this thread panics (drop guard); the end state of every node is left in the
//! [`Exchange`] ([`Exchange::take_end_report`]).
//!
//! The controller thread and this one meet in an [`Exchange`] (a mutex and a condition
//! variable around plain `Copy` data): nothing in the steady-state cycle allocates.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use ctr_hw::driver::{CycleStatus, ShutdownReport, StopEvent};
use ctr_hw::udp::{TipSample, TipSlot};
use ctr_hw::{CanTransport, Drives, Frame, HwError};

use super::log::{Latency, LogMsg};

/// The I/O thread's name.
pub const THREAD_NAME: &str = "ctr-io";

/// Most axes the loop handles.
pub use ctr_hw::epos4::config::MAX_AXES;

/// A transport wrapper that records when the last frame and the last SYNC went out (wall
/// clock), for the deadline clock and the latency figure. Adds no allocation. For the SIL's
/// `transport-error` fault it can fail a number of sends (without sending them).
pub struct Timed<T> {
    inner: T,
    last_send: Instant,
    last_sync: Instant,
    fail_sends: Arc<AtomicU32>,
}

impl<T> Timed<T> {
    /// Wraps `inner`.
    pub fn new(inner: T) -> Self {
        let now = Instant::now();
        Timed {
            inner,
            last_send: now,
            last_sync: now,
            fail_sends: Arc::new(AtomicU32::new(0)),
        }
    }
    /// Fault injection (SIL): while the counter is above zero, each send fails with an I/O error
    /// (and decrements it); the bus itself keeps working.
    pub fn fail_sends(&self) -> Arc<AtomicU32> {
        Arc::clone(&self.fail_sends)
    }
    /// When the last frame was sent.
    pub fn last_send(&self) -> Instant {
        self.last_send
    }
    /// When the last SYNC was sent.
    pub fn last_sync(&self) -> Instant {
        self.last_sync
    }
}

impl<T: CanTransport> CanTransport for Timed<T> {
    fn send(&mut self, frame: &Frame) -> Result<(), HwError> {
        if self.fail_sends.load(Ordering::Relaxed) > 0 {
            self.fail_sends.fetch_sub(1, Ordering::Relaxed);
            return Err(HwError::Io {
                context: "sending a CAN frame (injected transport error)",
                source: std::io::Error::other("injected"),
            });
        }
        let r = self.inner.send(frame);
        let now = Instant::now();
        self.last_send = now;
        if frame.id() == 0x080 {
            self.last_sync = now;
        }
        r
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        self.inner.recv(timeout)
    }
    fn now(&self) -> Duration {
        self.inner.now()
    }
}

/// How long before a SYNC a command must be posted to go out with it: the I/O thread takes the
/// command then, validates it, sets the ramps and sends the RPDOs before the SYNC. The sample
/// grid keeps 0.5 ms; the measurement trigger, which posts at any time and whose latency
/// includes this time, 0.1 ms.
pub fn guard(measurement: bool) -> Duration {
    Duration::from_micros(if measurement { 100 } else { 500 })
}

/// The drive driver as the loop uses it.
pub type TimedDrives = Drives<Timed<Box<dyn CanTransport + Send>>>;

/// The measurement of one SYNC cycle.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    /// Cycle number since the I/O thread started (0 = the cycle before the first sample).
    pub cycle: u64,
    /// When the cycle's SYNC went out (the drives sampled their positions then).
    pub sync_at: Instant,
    /// Axis positions (rad or m), TPDO feedback of this cycle.
    pub axis_pos: [f64; MAX_AXES],
    /// The newest valid tip sample at the end of the cycle.
    pub tip: Option<TipSample>,
    /// The drives' stop event, if any.
    pub stop: Option<StopEvent>,
}

/// A command for the drives.
#[derive(Debug, Clone, Copy)]
pub struct Command {
    /// Sample number.
    pub sample: u64,
    /// Axis targets (rad or m).
    pub axis_target: [f64; MAX_AXES],
    /// Arrival time of the tip datagram the command was computed from (first use only: a
    /// datagram counts once in the latency figures).
    pub tip_arrival: Option<Instant>,
    /// When the controller started the sample (its measurement in hand).
    pub feedback_start: Instant,
    /// When the command was posted to the I/O thread (set by [`Exchange::post`]).
    pub posted: Instant,
}

/// How the run ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finish {
    /// Orderly: disable the drives.
    Disable,
    /// Quick stop of all axes, give the ramps time, then disable.
    QuickStop,
}

/// Why the I/O thread ended on its own.
#[derive(Debug, Clone, PartialEq)]
pub enum IoEnd {
    /// Asked to finish.
    Finished,
    /// The controller posted no command within the watchdog time.
    Watchdog,
    /// A transport error (bus-off, I/O).
    Transport(String),
    /// A command the driver refused (would be a bug of the safety layer).
    CommandRefused(String),
    /// The I/O thread panicked (its drop guard quick-stopped and disabled the drives).
    Panicked,
}

struct Shared {
    snap: Snapshot,
    cmd: Option<Command>,
    /// (sample, due cycle) of the command the I/O thread waits for.
    awaiting: Option<(u64, u64)>,
    /// Last cycle that carried a command, and its sample.
    applied: Option<(u64, u64)>,
    finish: Option<Finish>,
    done: Option<IoEnd>,
    last_post: Instant,
    /// Commands replaced by a newer one before a cycle took them.
    superseded: u64,
    /// The I/O thread published its first snapshot.
    started: bool,
}

/// Where the controller thread and the I/O thread meet.
pub struct Exchange {
    m: Mutex<Shared>,
    cv: Condvar,
    end: Mutex<Option<ShutdownReport>>,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Exchange {
    /// A new exchange with an empty first snapshot.
    pub fn new() -> Arc<Exchange> {
        let now = Instant::now();
        Arc::new(Exchange {
            m: Mutex::new(Shared {
                snap: Snapshot {
                    cycle: 0,
                    sync_at: now,
                    axis_pos: [0.0; MAX_AXES],
                    tip: None,
                    stop: None,
                },
                cmd: None,
                awaiting: None,
                applied: None,
                finish: None,
                done: None,
                last_post: now,
                superseded: 0,
                started: false,
            }),
            cv: Condvar::new(),
            end: Mutex::new(None),
        })
    }

    /// The end state of the drives left by the I/O thread (also when it panicked: its drop guard
    /// shuts the drives down and leaves the report here). `None` before the end.
    pub fn take_end_report(&self) -> Option<ShutdownReport> {
        self.end.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    /// Waits until cycle `cycle` was published (or the I/O thread ended, or `timeout`); returns
    /// the newest snapshot and the I/O thread's end, if it ended. Does not allocate.
    pub fn wait_cycle(&self, cycle: u64, timeout: Duration) -> (Snapshot, Option<IoEnd>) {
        let g = self.wait_while(Instant::now() + timeout, |g| {
            !((g.started && g.snap.cycle >= cycle) || g.done.is_some())
        });
        (g.snap, g.done.clone())
    }

    /// Posts the command of a sample (replacing an unsent one).
    pub fn post(&self, mut c: Command) {
        let mut g = lock(&self.m);
        c.posted = Instant::now();
        if g.cmd.is_some() {
            g.superseded += 1;
        }
        g.cmd = Some(c);
        g.last_post = c.posted;
        drop(g);
        self.cv.notify_all();
    }

    /// The newest snapshot at once (the joints of the last SYNC), and the I/O thread's end, if
    /// it ended. Does not allocate.
    pub fn latest(&self) -> (Snapshot, Option<IoEnd>) {
        let g = lock(&self.m);
        (g.snap, g.done.clone())
    }

    /// True once the I/O thread published its first snapshot.
    pub fn started(&self) -> bool {
        lock(&self.m).started
    }

    /// Commands replaced by a newer one before a SYNC cycle took them (two samples within one
    /// SYNC period: the newer command goes out).
    pub fn superseded(&self) -> u64 {
        lock(&self.m).superseded
    }

    /// Waits until a cycle carried the command of `sample` or later (or `timeout`).
    pub fn wait_applied(&self, sample: u64, timeout: Duration) {
        drop(self.wait_while(Instant::now() + timeout, |g| {
            g.applied.is_none_or(|(s, _)| s < sample) && g.done.is_none()
        }));
    }

    /// Locks the exchange and waits on it while `pending` holds, until `until` at the latest
    /// (every post, publication and end wakes it). Does not allocate.
    fn wait_while(
        &self,
        until: Instant,
        pending: impl FnMut(&mut Shared) -> bool,
    ) -> MutexGuard<'_, Shared> {
        let left = until.saturating_duration_since(Instant::now());
        self.cv
            .wait_timeout_while(lock(&self.m), left, pending)
            .map_or_else(|p| p.into_inner().0, |r| r.0)
    }

    /// Asks the I/O thread to end the run.
    pub fn finish(&self, f: Finish) {
        let mut g = lock(&self.m);
        if g.finish != Some(Finish::QuickStop) {
            g.finish = Some(f);
        }
        drop(g);
        self.cv.notify_all();
    }
}

/// Timing of the I/O thread.
#[derive(Debug, Clone, Copy)]
pub struct IoParams {
    /// SYNC period.
    pub sync: Duration,
    /// SYNC cycles per sample.
    pub syncs_per_sample: u32,
    /// The command of a sample is due for the SYNC this many cycles after the sample's.
    pub command_syncs: u32,
    /// Measurement-triggered loop: commands come at any time, and each goes out with the next
    /// SYNC (this thread waits on the exchange until `guard` before every SYNC and takes the
    /// newest). Otherwise commands are due on the sample grid (`command_syncs`). Commands must
    /// be posted [`guard`] before the SYNC they are due for.
    pub immediate: bool,
    /// Controller watchdog.
    pub watchdog: Duration,
    /// Quick-stop ramp time before disabling.
    pub quick_stop_hold: Duration,
    /// Allocation probe (tests): `true` at the start and `false` at the end of every
    /// steady-state cycle.
    pub probe: fn(u64, bool),
    /// SIL fault `io-panic`: the thread panics this long after it started.
    pub panic_after: Option<Duration>,
    /// SIL fault `transport-error`: this long after it started, three sends fail.
    pub fail_sends_after: Option<Duration>,
}

/// Statistics of the intervals between consecutive SYNC frames sent (wall clock of the send
/// calls), accumulated without allocation (Welford's running mean and variance).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SyncStats {
    /// The SYNC period the intervals are judged against (s).
    pub period_s: f64,
    /// Intervals measured.
    pub intervals: u64,
    /// Mean interval (s).
    pub mean_s: f64,
    m2: f64,
    /// Largest deviation of an interval from the period (s).
    pub max_deviation_s: f64,
    /// Intervals longer than one and a half periods (a SYNC more than half a period late, or
    /// one left out).
    pub long_intervals: u64,
    /// SYNCs missing: grid points of the schedule for which no SYNC was sent (the cycle came a
    /// period or more late), counted by the SYNC producer
    /// ([`ctr_hw::Drives::sync_skipped`]).
    pub missed: u64,
}

impl SyncStats {
    /// Empty statistics for a SYNC period.
    pub fn new(period: Duration) -> Self {
        SyncStats {
            period_s: period.as_secs_f64(),
            ..SyncStats::default()
        }
    }

    /// Adds one interval between two SYNC sends.
    pub fn add(&mut self, interval: Duration) {
        let x = interval.as_secs_f64();
        self.intervals += 1;
        let d = x - self.mean_s;
        self.mean_s += d / self.intervals as f64;
        self.m2 += d * (x - self.mean_s);
        self.max_deviation_s = self.max_deviation_s.max((x - self.period_s).abs());
        if x > 1.5 * self.period_s {
            self.long_intervals += 1;
        }
    }

    /// Standard deviation of the intervals (s; 0 below two intervals).
    pub fn std_s(&self) -> f64 {
        if self.intervals < 2 {
            0.0
        } else {
            (self.m2 / (self.intervals - 1) as f64).sqrt()
        }
    }
}

/// What the I/O thread reports at its end.
#[derive(Debug, Clone)]
pub struct IoReport {
    /// How it ended.
    pub end: IoEnd,
    /// Cycles run.
    pub cycles: u64,
    /// Commands that missed the SYNC they were due for (applied later).
    pub late_commands: u64,
    /// The drives' first stop event.
    pub stop: Option<StopEvent>,
    /// The SYNC intervals of the cyclic phase.
    pub sync: SyncStats,
    /// Commands by the SYNC that carried them, counted from their post: `[0]` the first SYNC
    /// sent after the post, `[1]` the second (posted after that first SYNC's cycle had taken
    /// its command, inside its guard time). Every cycle takes the newest command, so none waits
    /// longer.
    pub carried_after: [u64; 2],
}

/// Owns the drives; on drop (also on a panic) quick-stops and disables them if that was not
/// done. The end state goes to the exchange.
struct Guard {
    robot: TimedDrives,
    shut: bool,
    hold: Duration,
    ex: Arc<Exchange>,
}

impl Guard {
    fn shutdown(&mut self, quick: bool) {
        if self.shut {
            return;
        }
        self.shut = true;
        let r = if quick {
            self.robot.quick_stop_and_shutdown(self.hold)
        } else {
            self.robot.shutdown()
        };
        *self.ex.end.lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if !self.shut {
            // Unwinding: tell the controller at once, then bring the drives down.
            lock(&self.ex.m).done.get_or_insert(IoEnd::Panicked);
            self.ex.cv.notify_all();
            self.shutdown(true);
        }
    }
}

fn snapshot(robot: &TimedDrives, cycle: u64, slot: &TipSlot) -> Snapshot {
    let fb = robot.feedback();
    let mut axis_pos = [0.0; MAX_AXES];
    for (a, f) in axis_pos.iter_mut().zip(fb) {
        *a = f.position;
    }
    Snapshot {
        cycle,
        sync_at: robot.bus().last_sync(),
        axis_pos,
        tip: slot.latest(),
        stop: robot.stop_event(),
    }
}

/// Runs the I/O thread body (call on its own thread). `robot` must be brought up; `stop_now`
/// set by the signal handler makes the I/O thread quick-stop at once, without waiting for the
/// controller.
pub fn io_main(
    robot: TimedDrives,
    ex: Arc<Exchange>,
    slot: Arc<TipSlot>,
    p: IoParams,
    log: SyncSender<LogMsg>,
    stop_now: Arc<AtomicBool>,
) -> IoReport {
    let mut g = Guard {
        robot,
        shut: false,
        hold: p.quick_stop_hold,
        ex: Arc::clone(&ex),
    };
    let started = Instant::now();
    let fail_sends = g.robot.bus().fail_sends();
    let mut fail_sends_after = p.fail_sends_after;
    let n_axes = g.robot.feedback().len();
    let mut cycle: u64 = 0;
    let mut late = 0u64;
    let mut in_flight: Option<Command> = None;
    let mut end = IoEnd::Finished;
    let mut sync_stats = SyncStats::new(p.sync);
    let mut last_sync: Option<Instant> = None;
    let mut carried_after = [0u64; 2];
    // the previous cycle's SYNC sent
    let mut prev_sync = Instant::now();
    // SYNCs left out from the end of the first cycle on (the first comes after the start-up
    // checks, later than the schedule of the bring-up, like its interval, which is not counted)
    let mut skipped_base: Option<u64> = None;
    {
        let mut s = lock(&ex.m);
        s.snap = snapshot(&g.robot, 0, &slot);
        s.awaiting = Some((0, u64::from(p.command_syncs)));
        s.last_post = Instant::now();
        s.started = true;
    }
    ex.cv.notify_all();
    let finish = loop {
        // Before the next cycle: the command due for it (wait for it if it is due now).
        let next = cycle + 1;
        let steady = next > 100;
        if steady {
            (p.probe)(next, true);
        }
        // the next SYNC of the absolute schedule (not the last SYNC sent plus a period)
        let deadline = Instant::now() + g.robot.until_next_sync();
        let take_at = deadline.checked_sub(guard(p.immediate)).unwrap_or(deadline);
        // the newest command posted before the pre-send instant goes out with this SYNC: the
        // measurement trigger waits for that instant, the grid only for a command due now
        let mut s = ex.wait_while(take_at, |s| {
            s.finish.is_none()
                && (p.immediate
                    || (s.cmd.is_none() && s.awaiting.is_some_and(|(_, due)| due == next)))
        });
        if let Some(f) = s.finish {
            break f;
        }
        let cmd = s.cmd.take();
        if let Some(c) = &cmd {
            // (posted after the previous take: the mutex orders the two)
            carried_after[usize::from(c.posted < prev_sync)] += 1;
            if !p.immediate
                && let Some((k, due)) = s.awaiting
                && c.sample >= k
            {
                if next > due {
                    late += 1;
                }
                s.awaiting = None;
            }
        }
        let silent = s.last_post.elapsed();
        drop(s);
        if stop_now.load(Ordering::Relaxed) {
            break Finish::QuickStop;
        }
        if fail_sends_after.is_some_and(|t| started.elapsed() >= t) {
            fail_sends_after = None;
            fail_sends.store(3, Ordering::Relaxed);
        }
        if p.panic_after.is_some_and(|t| started.elapsed() >= t) {
            panic!("SIL fault io-panic: the I/O thread panics (injected)");
        }
        if silent > p.watchdog {
            end = IoEnd::Watchdog;
            break Finish::QuickStop;
        }
        if let Some(c) = cmd {
            if let Err(e) = g
                .robot
                .command_positions_over(&c.axis_target[..n_axes], p.syncs_per_sample)
            {
                end = IoEnd::CommandRefused(e.to_string());
                break Finish::QuickStop;
            }
            in_flight = Some(c);
        }
        let st = g.robot.cycle();
        skipped_base.get_or_insert(g.robot.sync_skipped());
        let sync_at = g.robot.bus().last_sync();
        prev_sync = sync_at;
        if let Some(prev) = last_sync
            && sync_at > prev
        {
            sync_stats.add(sync_at - prev);
        }
        last_sync = Some(sync_at);
        cycle = next;
        let mut s = lock(&ex.m);
        if let Some(c) = in_flight.take() {
            s.applied = Some((c.sample, cycle));
            if let Some(a) = c.tip_arrival {
                let sent = g.robot.bus().last_send();
                let _ = log.try_send(LogMsg::Latency(Latency::new(
                    a,
                    c.feedback_start,
                    c.posted,
                    sent,
                )));
            }
        }
        s.snap = snapshot(&g.robot, cycle, &slot);
        if cycle.is_multiple_of(u64::from(p.syncs_per_sample)) {
            let k = cycle / u64::from(p.syncs_per_sample);
            s.awaiting = Some((k, cycle + u64::from(p.command_syncs)));
        }
        drop(s);
        ex.cv.notify_all();
        if steady {
            (p.probe)(cycle, false);
        }
        match st {
            Ok(CycleStatus::Running) | Ok(CycleStatus::Stopped(_)) => {}
            Err(e) => {
                end = IoEnd::Transport(e.to_string());
                break Finish::QuickStop;
            }
        }
    };
    let stop = g.robot.stop_event();
    let skipped = g.robot.sync_skipped();
    sync_stats.missed = skipped - skipped_base.unwrap_or(skipped);
    g.shutdown(finish == Finish::QuickStop);
    let mut s = lock(&ex.m);
    s.done = Some(end.clone());
    drop(s);
    ex.cv.notify_all();
    IoReport {
        end,
        cycles: cycle,
        late_commands: late,
        stop: stop.or(g.robot.stop_event()),
        sync: sync_stats,
        carried_after,
    }
}

#[cfg(test)]
mod sync_stats_tests {
    use super::*;

    #[test]
    fn intervals_give_mean_std_deviation_and_missed_syncs() {
        let mut s = SyncStats::new(Duration::from_millis(10));
        for ms in [9.0, 11.0, 10.0, 30.0] {
            s.add(Duration::from_secs_f64(ms * 1e-3));
        }
        assert_eq!(s.intervals, 4);
        assert!((s.mean_s - 0.015).abs() < 1e-12);
        // sample std of 9, 11, 10, 30 ms
        let expect = ((36.0 + 16.0 + 25.0 + 225.0) / 3.0f64).sqrt() * 1e-3;
        assert!((s.std_s() - expect).abs() < 1e-12, "{}", s.std_s());
        assert!((s.max_deviation_s - 0.020).abs() < 1e-12);
        assert_eq!(s.long_intervals, 1, "only the 30 ms interval exceeds 15 ms");
        assert_eq!(s.missed, 0, "the producer counts the missing SYNCs");
        assert_eq!(SyncStats::new(Duration::from_millis(10)).std_s(), 0.0);
    }
}

//! SYNC production (the host owns the period; EPOS4 is a SYNC consumer only, COB-ID fixed 0x080, no counter).

use super::cob;
use crate::frame::Frame;
use std::time::Duration;

/// The SYNC frame: `080#` with no data.
pub const SYNC_FRAME: Frame = Frame::from_array(cob::SYNC, [0; 8], 0);

/// Produces SYNC every `period`.
#[derive(Debug, Clone)]
pub struct SyncProducer {
    period: Duration,
    next: Duration,
    count: u64,
    skipped: u64,
}

impl SyncProducer {
    /// A producer with `period`, first SYNC at `start`.
    pub fn new(period: Duration, start: Duration) -> Self {
        SyncProducer {
            period,
            next: start,
            count: 0,
            skipped: 0,
        }
    }
    /// Returns the SYNC frame when due at `now`; late calls do not burst: a call a period or
    /// more late sends one SYNC and leaves out the grid points it passed (counted,
    /// [`SyncProducer::skipped`]), and the schedule starts again from `now`.
    pub fn poll(&mut self, now: Duration) -> Option<Frame> {
        if now < self.next {
            return None;
        }
        self.next += self.period;
        if self.next <= now {
            let passed = (now - self.next).as_nanos() / self.period.as_nanos().max(1) + 1;
            self.skipped += u64::try_from(passed).unwrap_or(u64::MAX);
            self.next = now + self.period;
        }
        self.count += 1;
        Some(SYNC_FRAME)
    }
    /// The next deadline.
    pub fn deadline(&self) -> Duration {
        self.next
    }
    /// The number of SYNCs produced.
    pub fn count(&self) -> u64 {
        self.count
    }
    /// Grid points left out because a call came a period or more late (no SYNC was sent for
    /// them).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }
}

/// True when `frame` is a SYNC.
pub fn is_sync(frame: &Frame) -> bool {
    frame.id() == cob::SYNC && frame.len() <= 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_and_period() {
        assert_eq!(SYNC_FRAME.to_string(), "080#");
        assert!(is_sync(&SYNC_FRAME));
        let ms = Duration::from_millis(1);
        let mut s = SyncProducer::new(10 * ms, Duration::ZERO);
        assert!(s.poll(Duration::ZERO).is_some());
        assert!(s.poll(9 * ms).is_none());
        assert!(s.poll(10 * ms).is_some());
        assert_eq!(s.deadline(), 20 * ms);
        assert_eq!(s.count(), 2);
        // late by less than a period: on the grid, nothing left out
        assert!(s.poll(29 * ms).is_some());
        assert_eq!((s.deadline(), s.skipped()), (30 * ms, 0));
        // 25 ms late for the SYNC due at 30 ms: one SYNC now, the grid points 40 and 50 left
        // out, the next a period from now
        assert!(s.poll(55 * ms).is_some());
        assert!(s.poll(64 * ms).is_none());
        assert_eq!((s.deadline(), s.skipped(), s.count()), (65 * ms, 2, 4));
        // exactly one period late: the grid point 75 is left out
        assert!(s.poll(75 * ms).is_some());
        assert_eq!((s.deadline(), s.skipped()), (85 * ms, 3));
    }
}

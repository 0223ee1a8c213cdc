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
}

impl SyncProducer {
    /// A producer with `period`, first SYNC at `start`.
    pub fn new(period: Duration, start: Duration) -> Self {
        SyncProducer {
            period,
            next: start,
            count: 0,
        }
    }
    /// Returns the SYNC frame when due at `now`; late calls do not burst.
    pub fn poll(&mut self, now: Duration) -> Option<Frame> {
        if now < self.next {
            return None;
        }
        self.next += self.period;
        if self.next <= now {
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
    }
}

//! The socket front end [`TipReceiver`]: the UDP socket, its thread, the rate-limited notes, and access to
//! the filter's shared latest sample ([`TipReceiver::slot`]).

use super::config::TipReceiverConfig;
use super::filter::{RejectCounters, TipEvent, TipFilter, TipSlot};
use crate::error::CtrpError;
use crate::{CTRP_MAX_LEN, RejectReason};
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A report of the receiver thread (see [`TipReceiver::set_note_hook`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ReceiverNote {
    /// Datagrams rejected for `reason`: reported at most once per [`REJECT_NOTE_INTERVAL`] per reason;
    /// `suppressed` counts the rejections of that reason not reported since the previous note.
    Rejected {
        /// Why.
        reason: RejectReason,
        /// Source address of the datagram reported.
        source: SocketAddr,
        /// Rejections of this reason since the previous note that were not reported.
        suppressed: u64,
    },
    /// A new sender session was believed (see [`TipEvent::SessionSwitch`]).
    SessionSwitch {
        /// The previous session id.
        from: u32,
        /// The new session id.
        to: u32,
        /// Source address of its first datagram.
        source: SocketAddr,
    },
}

/// Shortest time between two [`ReceiverNote::Rejected`] of the same reason: 1 s.
pub const REJECT_NOTE_INTERVAL: Duration = Duration::from_secs(1);

/// Rate limiter of rejection notes: per reason, the time of the last note and the count since.
#[derive(Debug, Default)]
struct NoteLimiter {
    last: [Option<Duration>; RejectReason::ALL.len()],
    suppressed: [u64; RejectReason::ALL.len()],
}

impl NoteLimiter {
    /// `Some(suppressed)` when a note of `r` at `now` is due. Never allocates.
    fn due(&mut self, r: RejectReason, now: Duration) -> Option<u64> {
        let i = r.index();
        match self.last[i] {
            Some(t) if now.saturating_sub(t) < REJECT_NOTE_INTERVAL => {
                self.suppressed[i] += 1;
                None
            }
            _ => {
                self.last[i] = Some(now);
                Some(std::mem::take(&mut self.suppressed[i]))
            }
        }
    }
}

/// The receiver thread's note hook.
pub type NoteHook = Box<dyn FnMut(&ReceiverNote) + Send>;

/// A UDP socket plus a [`TipFilter`].
pub struct TipReceiver {
    socket: UdpSocket,
    filter: TipFilter,
    origin: Instant,
    notes: Option<NoteHook>,
    limiter: NoteLimiter,
}

impl TipReceiver {
    /// Binds the configured address (use port 0 for an ephemeral port).
    pub fn bind(cfg: TipReceiverConfig) -> Result<Self, CtrpError> {
        let filter = TipFilter::new(cfg)?;
        let socket = UdpSocket::bind(filter.cfg.bind.as_str())
            .map_err(|e| CtrpError::io("binding the tip UDP socket", e))?;
        socket
            .set_read_timeout(Some(Duration::from_millis(5)))
            .map_err(|e| CtrpError::io("setting the UDP read timeout", e))?;
        Ok(TipReceiver {
            socket,
            filter,
            origin: Instant::now(),
            notes: None,
            limiter: NoteLimiter::default(),
        })
    }

    /// Calls `hook` (on the receiver's thread) for every session switch and, rate-limited per reason
    /// ([`REJECT_NOTE_INTERVAL`]), for rejected datagrams, when they arrive. The hook may allocate (e.g.
    /// log); it runs on the receiver thread only, never on the control or I/O thread.
    pub fn set_note_hook(&mut self, hook: NoteHook) {
        self.notes = Some(hook);
    }

    /// The bound address.
    pub fn local_addr(&self) -> Result<SocketAddr, CtrpError> {
        self.socket
            .local_addr()
            .map_err(|e| CtrpError::io("reading the UDP address", e))
    }

    /// The validation core (counters, liveness).
    pub fn filter(&self) -> &TipFilter {
        &self.filter
    }

    /// The newest-valid-sample slot.
    pub fn slot(&self) -> Arc<TipSlot> {
        self.filter.slot()
    }

    /// The instant the receiver was created: [`TipSample::received`] is measured from it (lets a
    /// controller on another thread compare sample receive times with its own clock).
    ///
    /// [`TipSample::received`]: super::filter::TipSample::received
    pub fn origin(&self) -> Instant {
        self.origin
    }

    /// Time since the receiver was created (the clock of [`TipSample::received`]).
    ///
    /// [`TipSample::received`]: super::filter::TipSample::received
    pub fn now(&self) -> Duration {
        self.origin.elapsed()
    }

    /// Receives datagrams for up to `timeout`, processing every one that arrives; returns how many were
    /// processed. The buffer is larger than a datagram so that oversized datagrams are detected.
    pub fn poll(&mut self, timeout: Duration) -> Result<usize, CtrpError> {
        let end = Instant::now() + timeout;
        let mut buf = [0u8; 2048];
        let mut n = 0;
        loop {
            match self.socket.recv_from(&mut buf) {
                Ok((len, src)) => {
                    let rx = self.origin.elapsed();
                    let r = self
                        .filter
                        .accept(&buf[..len.min(buf.len())], Some(src.ip()), rx);
                    n += 1;
                    if let Some(hook) = self.notes.as_mut() {
                        let note = match r {
                            Err(reason) => self.limiter.due(reason, rx).map(|suppressed| {
                                ReceiverNote::Rejected {
                                    reason,
                                    source: src,
                                    suppressed,
                                }
                            }),
                            Ok(TipEvent::SessionSwitch { from, sample }) => {
                                Some(ReceiverNote::SessionSwitch {
                                    from,
                                    to: sample.session_id,
                                    source: src,
                                })
                            }
                            Ok(_) => None,
                        };
                        if let Some(note) = note {
                            hook(&note);
                        }
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(CtrpError::io("receiving a tip datagram", e)),
            }
            if Instant::now() >= end {
                return Ok(n);
            }
        }
    }

    /// Runs the receiver on a thread until `stop` is set; returns the final counters when joined.
    pub fn spawn(mut self, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<RejectCounters> {
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                if self.poll(Duration::from_millis(5)).is_err() {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            self.filter.counters()
        })
    }
}

const _: () = assert!(CTRP_MAX_LEN < 2048);

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn rejection_notes_are_rate_limited_per_reason() {
        let mut l = NoteLimiter::default();
        assert_eq!(l.due(RejectReason::Crc, ms(0)), Some(0));
        for k in 1..100 {
            assert_eq!(l.due(RejectReason::Crc, ms(k)), None);
        }
        assert_eq!(l.due(RejectReason::Magic, ms(100)), Some(0));
        assert_eq!(l.due(RejectReason::Crc, ms(1000)), Some(99));
        assert_eq!(l.due(RejectReason::Crc, ms(1001)), None);
    }
}

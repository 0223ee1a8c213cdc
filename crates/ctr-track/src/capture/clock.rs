//! The clocks capture times are read on (see the [`super`] module docs for which source uses which).

use super::SourceSpec;
use crate::error::TrackError;
use ctr_ctrp::{FLAG_UNIX_TIME, TipSender};
use std::time::Instant;

/// The clock capture times are read on (module docs: which source uses which).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CaptureClock {
    /// UNIX time, `CLOCK_REALTIME`, ns since 1970-01-01 UTC: shared with the robot PC (NTP/PTP); datagrams carry
    /// `FLAG_UNIX_TIME`. Can step when the system clock is set.
    Unix,
    /// The tracker's monotonic clock, ns since `origin` (for a source's default clock: when it was opened); never
    /// steps.
    Monotonic {
        /// Time zero of the clock.
        origin: Instant,
    },
}

impl CaptureClock {
    /// A monotonic clock starting now.
    pub fn monotonic() -> Self {
        CaptureClock::Monotonic {
            origin: Instant::now(),
        }
    }

    /// The default for a pair of sources: [`CaptureClock::Unix`] when either is a camera, else a monotonic clock
    /// starting now ([`CaptureClock::monotonic`]).
    pub fn for_sources(left: &SourceSpec, right: &SourceSpec) -> Self {
        Self::for_liveness(left.is_live() || right.is_live())
    }

    /// [`CaptureClock::Unix`] for `live`, else [`CaptureClock::monotonic`].
    pub fn for_liveness(live: bool) -> Self {
        if live {
            CaptureClock::Unix
        } else {
            Self::monotonic()
        }
    }

    /// Now, ns on this clock (UNIX time before 1970 reads 0). Does not allocate.
    pub fn now_ns(self) -> u64 {
        match self {
            CaptureClock::Unix => ctr_ctrp::unix_time_ns(),
            CaptureClock::Monotonic { origin } => origin.elapsed().as_nanos() as u64,
        }
    }

    /// True for [`CaptureClock::Unix`].
    pub fn is_unix(self) -> bool {
        matches!(self, CaptureClock::Unix)
    }

    /// The CTRP flag bits this clock implies: `FLAG_UNIX_TIME` for UNIX time, 0 for monotonic.
    pub fn datagram_flags(self) -> u8 {
        if self.is_unix() { FLAG_UNIX_TIME } else { 0 }
    }

    /// Parses `unix` or `monotonic` (the `--clock` values; a monotonic clock starts now). Errors name the value
    /// and what is allowed.
    pub fn parse(s: &str) -> Result<Self, TrackError> {
        match s {
            "unix" => Ok(CaptureClock::Unix),
            "monotonic" => Ok(Self::monotonic()),
            _ => Err(TrackError::config("--clock", s, "unix or monotonic")),
        }
    }

    /// `unix` or `monotonic`.
    pub fn label(self) -> &'static str {
        match self {
            CaptureClock::Unix => "unix",
            CaptureClock::Monotonic { .. } => "monotonic",
        }
    }
}

/// Configures `sender` for capture times read on `clock`: with [`CaptureClock::Unix`] every datagram carries
/// `FLAG_UNIX_TIME` (and the sender's own clock reads UNIX time); with [`CaptureClock::Monotonic`] the flag is
/// clear. Use it on the sender of every [`super::StereoSource`]'s frames, with [`super::StereoSource::clock`].
pub fn stamp_sender(sender: TipSender, clock: CaptureClock) -> TipSender {
    sender.with_unix_time(clock.is_unix())
}

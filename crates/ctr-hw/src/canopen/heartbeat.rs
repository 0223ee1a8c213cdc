//! Heartbeat producer (the master's own heartbeat) and consumer (per-node liveness and boot-up detection).

use super::nmt::{NmtState, decode_heartbeat, heartbeat_frame};
use crate::frame::Frame;
use std::time::Duration;

/// Produces this node's heartbeat every `period`.
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    node: u8,
    period: Duration,
    next: Duration,
    state: NmtState,
}

impl HeartbeatProducer {
    /// A producer for `node` with `period`, first beat at `now`.
    pub fn new(node: u8, period: Duration, now: Duration) -> Self {
        HeartbeatProducer {
            node,
            period,
            next: now,
            state: NmtState::Operational,
        }
    }
    /// Sets the NMT state reported in the beat.
    pub fn set_state(&mut self, state: NmtState) {
        self.state = state;
    }
    /// Returns a heartbeat frame when one is due at `now` (and schedules the next one).
    pub fn poll(&mut self, now: Duration) -> Option<Frame> {
        if self.period.is_zero() || now < self.next {
            return None;
        }
        self.next += self.period;
        if self.next <= now {
            self.next = now + self.period;
        }
        Some(heartbeat_frame(self.node, self.state))
    }
    /// The next deadline; `None` when the producer is off (period zero).
    pub fn deadline(&self) -> Option<Duration> {
        (!self.period.is_zero()).then_some(self.next)
    }
}

/// What the consumer observed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// A boot-up message (`700+n#00`) arrived.
    BootUp {
        /// Node id.
        node: u8,
    },
    /// A heartbeat with a state arrived.
    State {
        /// Node id.
        node: u8,
        /// Reported state.
        state: NmtState,
    },
    /// No heartbeat within the timeout.
    Lost {
        /// Node id.
        node: u8,
        /// Time since the last heartbeat.
        silent_for: Duration,
    },
}

#[derive(Debug, Clone, Copy)]
struct Watched {
    node: u8,
    last: Option<Duration>,
    state: Option<NmtState>,
    lost: bool,
}

/// Monitors heartbeats of up to 16 nodes (fixed capacity, no heap in `on_frame`/`poll`).
#[derive(Debug, Clone)]
pub struct HeartbeatConsumer {
    nodes: [Watched; 16],
    count: usize,
    timeout: Duration,
}

impl HeartbeatConsumer {
    /// Watches `nodes` (at most 16; extra ones are ignored) with `timeout`.
    pub fn new(nodes: &[u8], timeout: Duration) -> Self {
        let mut w = [Watched {
            node: 0,
            last: None,
            state: None,
            lost: false,
        }; 16];
        let count = nodes.len().min(16);
        for (slot, &n) in w.iter_mut().zip(nodes.iter()) {
            slot.node = n;
        }
        HeartbeatConsumer {
            nodes: w,
            count,
            timeout,
        }
    }

    /// Starts (or restarts) supervision at `now`: every node must beat within the timeout from now.
    pub fn arm(&mut self, now: Duration) {
        for w in &mut self.nodes[..self.count] {
            w.last = Some(now);
            w.lost = false;
        }
    }

    /// Stops supervision (e.g. during reset).
    pub fn disarm(&mut self) {
        for w in &mut self.nodes[..self.count] {
            w.last = None;
            w.lost = false;
        }
    }

    /// Feeds a frame; returns the event if it was a heartbeat of a watched node.
    pub fn on_frame(&mut self, now: Duration, frame: &Frame) -> Option<HeartbeatEvent> {
        let (node, state) = decode_heartbeat(frame)?;
        let w = self.nodes[..self.count]
            .iter_mut()
            .find(|w| w.node == node)?;
        if w.last.is_some() {
            w.last = Some(now);
        }
        w.lost = false;
        w.state = Some(state);
        Some(if state == NmtState::BootUp {
            HeartbeatEvent::BootUp { node }
        } else {
            HeartbeatEvent::State { node, state }
        })
    }

    /// Checks timeouts at `now`; reports each lost node once until it beats again.
    pub fn poll(&mut self, now: Duration) -> Option<HeartbeatEvent> {
        for w in &mut self.nodes[..self.count] {
            if let Some(last) = w.last {
                let silent = now.saturating_sub(last);
                if !w.lost && silent > self.timeout {
                    w.lost = true;
                    return Some(HeartbeatEvent::Lost {
                        node: w.node,
                        silent_for: silent,
                    });
                }
            }
        }
        None
    }

    /// Last state reported by `node`.
    pub fn state(&self, node: u8) -> Option<NmtState> {
        self.nodes[..self.count]
            .iter()
            .find(|w| w.node == node)
            .and_then(|w| w.state)
    }

    /// Earliest time at which a timeout may fire.
    pub fn deadline(&self) -> Option<Duration> {
        self.nodes[..self.count]
            .iter()
            .filter(|w| !w.lost)
            .filter_map(|w| w.last)
            .min()
            .map(|t| t + self.timeout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn producer_beats_on_period() {
        let mut p = HeartbeatProducer::new(0x7F, 100 * MS, Duration::ZERO);
        assert_eq!(p.poll(Duration::ZERO).unwrap().to_string(), "77F#05");
        assert!(p.poll(99 * MS).is_none());
        assert!(p.poll(100 * MS).is_some());
        assert_eq!(p.deadline(), Some(200 * MS));
        assert_eq!(
            HeartbeatProducer::new(1, Duration::ZERO, Duration::ZERO).deadline(),
            None
        );
        // A long gap does not produce a burst.
        assert!(p.poll(1000 * MS).is_some());
        assert!(p.poll(1001 * MS).is_none());
    }

    #[test]
    fn consumer_detects_loss_and_bootup() {
        let mut c = HeartbeatConsumer::new(&[1, 2], 250 * MS);
        c.arm(Duration::ZERO);
        assert_eq!(c.deadline(), Some(250 * MS));
        let hb1 = heartbeat_frame(1, NmtState::Operational);
        assert_eq!(
            c.on_frame(200 * MS, &hb1),
            Some(HeartbeatEvent::State {
                node: 1,
                state: NmtState::Operational
            })
        );
        assert_eq!(c.poll(249 * MS), None);
        assert_eq!(
            c.poll(251 * MS),
            Some(HeartbeatEvent::Lost {
                node: 2,
                silent_for: 251 * MS
            })
        );
        assert_eq!(c.poll(252 * MS), None, "reported once");
        assert!(matches!(
            c.poll(451 * MS),
            Some(HeartbeatEvent::Lost { node: 1, .. })
        ));
        assert_eq!(
            c.on_frame(500 * MS, &heartbeat_frame(2, NmtState::BootUp)),
            Some(HeartbeatEvent::BootUp { node: 2 })
        );
        assert_eq!(
            c.on_frame(500 * MS, &heartbeat_frame(9, NmtState::BootUp)),
            None
        );
        assert_eq!(c.state(2), Some(NmtState::BootUp));
    }
}

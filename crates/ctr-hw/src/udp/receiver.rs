//! The tip receiver: ordered validation with per-reason counters, speed gate with re-acquisition, staleness,
//! workspace bounds, and a latest-wins single-sample slot for the controller.

use super::{CTRP_V1_LEN, RejectReason, TipDatagram};
use crate::error::HwError;
use serde::{Deserialize, Serialize};
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Receiver configuration (part of the hardware/scenario TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipReceiverConfig {
    /// Local address to bind. Default `127.0.0.1:47800`.
    pub bind: String,
    /// Allowed source IPs (empty = any). Default empty.
    pub allowed_sources: Vec<IpAddr>,
    /// Maximum latency (receive minus capture, after clock-offset estimation) in ms. Default 50.
    pub max_latency_ms: f64,
    /// The tracker counts as lost when no valid sample arrived for this long, in ms. Default 100.
    pub lost_after_ms: f64,
    /// Workspace box lower corner in the robot base frame, metres. Default [-0.1, -0.1, -0.05].
    pub workspace_min_m: [f64; 3],
    /// Workspace box upper corner in the robot base frame, metres. Default [0.1, 0.1, 0.3].
    pub workspace_max_m: [f64; 3],
    /// Speed gate: maximum plausible tip speed in m/s. Default 0.5.
    pub max_speed_m_s: f64,
    /// Accept a sample anyway after this many consecutive speed-gate rejections (re-acquisition). Default 5.
    pub reacquire_after: u32,
    /// Rotation tracker -> base, row-major. Default identity.
    pub tracker_to_base_rotation: [[f64; 3]; 3],
    /// Translation tracker -> base in metres. Default zero.
    pub tracker_to_base_translation_m: [f64; 3],
}

impl Default for TipReceiverConfig {
    fn default() -> Self {
        TipReceiverConfig {
            bind: "127.0.0.1:47800".to_owned(),
            allowed_sources: Vec::new(),
            max_latency_ms: 50.0,
            lost_after_ms: 100.0,
            workspace_min_m: [-0.1, -0.1, -0.05],
            workspace_max_m: [0.1, 0.1, 0.3],
            max_speed_m_s: 0.5,
            reacquire_after: 5,
            tracker_to_base_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            tracker_to_base_translation_m: [0.0; 3],
        }
    }
}

impl TipReceiverConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), HwError> {
        let bad = |field: &str, value: String, constraint: &'static str| HwError::InvalidConfig {
            field: format!("tip_receiver.{field}"),
            value,
            constraint,
        };
        self.bind
            .parse::<SocketAddr>()
            .map_err(|_| bad("bind", self.bind.clone(), "an IP:port socket address"))?;
        for (name, v) in [
            ("max_latency_ms", self.max_latency_ms),
            ("lost_after_ms", self.lost_after_ms),
            ("max_speed_m_s", self.max_speed_m_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(name, v.to_string(), "finite and > 0"));
            }
        }
        for i in 0..3 {
            let (lo, hi) = (self.workspace_min_m[i], self.workspace_max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(bad(
                    "workspace_min_m",
                    format!("{lo}..{hi}"),
                    "finite with min < max per axis",
                ));
            }
        }
        if self.reacquire_after == 0 {
            return Err(bad("reacquire_after", "0".into(), ">= 1"));
        }
        let r = &self.tracker_to_base_rotation;
        let t = &self.tracker_to_base_translation_m;
        if r.iter().flatten().chain(t.iter()).any(|v| !v.is_finite()) {
            return Err(bad(
                "tracker_to_base_rotation",
                format!("{r:?}"),
                "finite values",
            ));
        }
        // Orthonormality within 1e-6.
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let e = if i == j { 1.0 } else { 0.0 };
                if (d - e).abs() > 1e-6 {
                    return Err(bad(
                        "tracker_to_base_rotation",
                        format!("{r:?}"),
                        "an orthonormal rotation matrix",
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A validated tip sample, in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipSample {
    /// Position in metres, robot base frame.
    pub position_m: [f64; 3],
    /// Sender capture time in ns (sender clock).
    pub capture_time_ns: u64,
    /// Local receive time (receiver clock, since the filter's origin).
    pub received: Duration,
    /// Estimated latency (receive minus capture, relative to the best seen).
    pub latency: Duration,
    /// Marker id.
    pub marker_id: u16,
    /// Sequence number.
    pub sequence: u32,
    /// RMS residual in metres (NaN = unknown).
    pub quality_m: f32,
    /// Covariance upper triangle (tracker frame) if present.
    pub covariance_m2: Option<[f32; 6]>,
    /// True when accepted through re-acquisition after speed-gate rejections.
    pub reacquired: bool,
}

/// What the filter did with a valid datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TipEvent {
    /// A valid sample (also published to the slot).
    Sample(TipSample),
    /// The tracker reports "no measurement" (marker lost); liveness only.
    NoMeasurement,
}

/// Per-reason rejection counters and totals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RejectCounters {
    /// Rejections per reason, indexed by [`RejectReason::index`].
    pub rejected: [u64; 12],
    /// Accepted samples.
    pub accepted: u64,
    /// "No measurement" datagrams.
    pub no_measurement: u64,
    /// Frames lost according to sequence gaps.
    pub lost: u64,
    /// Session changes (sender restarts).
    pub sessions: u64,
    /// Re-acquisitions after the speed gate.
    pub reacquisitions: u64,
}

impl RejectCounters {
    /// The count for one reason.
    pub fn get(&self, r: RejectReason) -> u64 {
        self.rejected[r.index()]
    }
}

/// The sans-IO validation core: datagram bytes + source + receive time in, sample or reason out.
#[derive(Debug, Clone)]
pub struct TipFilter {
    cfg: TipReceiverConfig,
    counters: RejectCounters,
    session: Option<u32>,
    last_seq: u32,
    min_offset_ns: Option<i128>,
    last_good: Option<(u64, [f64; 3])>,
    gate_rejects: u32,
    last_valid_rx: Option<Duration>,
    slot: Arc<TipSlot>,
}

impl TipFilter {
    /// A filter with a validated config.
    pub fn new(cfg: TipReceiverConfig) -> Result<Self, HwError> {
        cfg.validate()?;
        Ok(TipFilter {
            cfg,
            counters: RejectCounters::default(),
            session: None,
            last_seq: 0,
            min_offset_ns: None,
            last_good: None,
            gate_rejects: 0,
            last_valid_rx: None,
            slot: Arc::new(TipSlot::default()),
        })
    }

    /// The counters.
    pub fn counters(&self) -> RejectCounters {
        self.counters
    }

    /// The newest-valid-sample slot (shared with the controller).
    pub fn slot(&self) -> Arc<TipSlot> {
        Arc::clone(&self.slot)
    }

    /// True when no valid sample arrived within `lost_after_ms` before `now` (or never).
    pub fn is_lost(&self, now: Duration) -> bool {
        match self.last_valid_rx {
            None => true,
            Some(t) => now.saturating_sub(t).as_secs_f64() * 1e3 > self.cfg.lost_after_ms,
        }
    }

    fn reject(&mut self, r: RejectReason) -> Result<TipEvent, RejectReason> {
        self.counters.rejected[r.index()] += 1;
        Err(r)
    }

    /// Validates one datagram received from `source` at `rx` (receiver clock). Order: source, size, magic,
    /// version, reserved flags, CRC, (no-measurement), finite values, covariance, sequence, staleness, workspace,
    /// speed gate. Every rejection is counted. Never panics, never allocates.
    pub fn accept(
        &mut self,
        buf: &[u8],
        source: Option<IpAddr>,
        rx: Duration,
    ) -> Result<TipEvent, RejectReason> {
        if let Some(ip) = source
            && !self.cfg.allowed_sources.is_empty()
            && !self.cfg.allowed_sources.contains(&ip)
        {
            return self.reject(RejectReason::Source);
        }
        let d = match TipDatagram::decode(buf) {
            Ok(d) => d,
            Err(r) => return self.reject(r),
        };
        if !d.tracking_valid() {
            if self.sequence_ok(&d).is_err() {
                return self.reject(RejectReason::Sequence);
            }
            self.counters.no_measurement += 1;
            return Ok(TipEvent::NoMeasurement);
        }
        if let Err(r) = d.check_values() {
            return self.reject(r);
        }
        if self.sequence_ok(&d).is_err() {
            return self.reject(RejectReason::Sequence);
        }
        // Staleness with a running-minimum clock offset.
        let offset = rx.as_nanos() as i128 - i128::from(d.capture_time_ns);
        let min = self.min_offset_ns.map_or(offset, |m| m.min(offset));
        self.min_offset_ns = Some(min);
        let latency_ns = (offset - min).max(0);
        if latency_ns as f64 > self.cfg.max_latency_ms * 1e6 {
            return self.reject(RejectReason::Stale);
        }
        // Workspace in the base frame.
        let r = &self.cfg.tracker_to_base_rotation;
        let t = &self.cfg.tracker_to_base_translation_m;
        let p = d.position_m;
        let mut q = [0.0; 3];
        for i in 0..3 {
            q[i] = r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i];
        }
        if (0..3).any(|i| q[i] < self.cfg.workspace_min_m[i] || q[i] > self.cfg.workspace_max_m[i])
        {
            return self.reject(RejectReason::Workspace);
        }
        // Speed gate with re-acquisition.
        let mut reacquired = false;
        if let Some((t0, p0)) = self.last_good {
            let dt = (d.capture_time_ns.saturating_sub(t0)) as f64 * 1e-9;
            let dist =
                ((q[0] - p0[0]).powi(2) + (q[1] - p0[1]).powi(2) + (q[2] - p0[2]).powi(2)).sqrt();
            let too_fast = if dt > 0.0 {
                dist / dt > self.cfg.max_speed_m_s
            } else {
                dist > 0.0
            };
            if too_fast {
                self.gate_rejects += 1;
                if self.gate_rejects < self.cfg.reacquire_after {
                    return self.reject(RejectReason::SpeedGate);
                }
                reacquired = true;
                self.counters.reacquisitions += 1;
            }
        }
        self.gate_rejects = 0;
        self.last_good = Some((d.capture_time_ns, q));
        self.last_valid_rx = Some(rx);
        self.counters.accepted += 1;
        let s = TipSample {
            position_m: q,
            capture_time_ns: d.capture_time_ns,
            received: rx,
            latency: Duration::from_nanos(latency_ns.min(i128::from(u64::MAX)) as u64),
            marker_id: d.marker_id,
            sequence: d.sequence,
            quality_m: d.quality_m,
            covariance_m2: (d.flags & super::FLAG_COVARIANCE != 0).then_some(d.covariance_m2),
            reacquired,
        };
        self.slot.publish(s);
        Ok(TipEvent::Sample(s))
    }

    fn sequence_ok(&mut self, d: &TipDatagram) -> Result<(), ()> {
        if self.session != Some(d.session_id) {
            // New sender session: reset the state.
            self.session = Some(d.session_id);
            self.counters.sessions += 1;
            self.last_seq = d.sequence;
            self.min_offset_ns = None;
            self.last_good = None;
            self.gate_rejects = 0;
            return Ok(());
        }
        let diff = d.sequence.wrapping_sub(self.last_seq) as i32;
        if diff <= 0 {
            return Err(());
        }
        self.counters.lost += (diff - 1) as u64;
        self.last_seq = d.sequence;
        Ok(())
    }
}

/// A latest-wins single-sample cell shared between the receiver thread and the controller.
#[derive(Debug, Default)]
pub struct TipSlot {
    cell: Mutex<Option<TipSample>>,
}

impl TipSlot {
    /// Replaces the stored sample.
    pub fn publish(&self, s: TipSample) {
        if let Ok(mut g) = self.cell.lock() {
            *g = Some(s);
        }
    }
    /// The newest sample (copied), if any.
    pub fn latest(&self) -> Option<TipSample> {
        self.cell.lock().ok().and_then(|g| *g)
    }
    /// Takes the newest sample, leaving the slot empty.
    pub fn take(&self) -> Option<TipSample> {
        self.cell.lock().ok().and_then(|mut g| g.take())
    }
}

/// A UDP socket plus a [`TipFilter`].
pub struct TipReceiver {
    socket: UdpSocket,
    filter: TipFilter,
    origin: Instant,
}

impl TipReceiver {
    /// Binds the configured address (use port 0 for an ephemeral port).
    pub fn bind(cfg: TipReceiverConfig) -> Result<Self, HwError> {
        let filter = TipFilter::new(cfg)?;
        let socket = UdpSocket::bind(filter.cfg.bind.as_str())
            .map_err(|e| HwError::io("binding the tip UDP socket", e))?;
        socket
            .set_read_timeout(Some(Duration::from_millis(5)))
            .map_err(|e| HwError::io("setting the UDP read timeout", e))?;
        Ok(TipReceiver {
            socket,
            filter,
            origin: Instant::now(),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> Result<SocketAddr, HwError> {
        self.socket
            .local_addr()
            .map_err(|e| HwError::io("reading the UDP address", e))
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
    pub fn origin(&self) -> Instant {
        self.origin
    }

    /// Time since the receiver was created (the clock of [`TipSample::received`]).
    pub fn now(&self) -> Duration {
        self.origin.elapsed()
    }

    /// Receives datagrams for up to `timeout`, processing every one that arrives; returns how many were
    /// processed. The buffer is larger than a datagram so that oversized datagrams are detected.
    pub fn poll(&mut self, timeout: Duration) -> Result<usize, HwError> {
        let end = Instant::now() + timeout;
        let mut buf = [0u8; 2048];
        let mut n = 0;
        loop {
            match self.socket.recv_from(&mut buf) {
                Ok((len, src)) => {
                    let rx = self.origin.elapsed();
                    let _ = self
                        .filter
                        .accept(&buf[..len.min(buf.len())], Some(src.ip()), rx);
                    n += 1;
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(HwError::io("receiving a tip datagram", e)),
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

const _: () = assert!(CTRP_V1_LEN < 2048);

#[cfg(test)]
mod tests {
    use super::super::{FLAG_TRACKING_VALID, TipDatagram};
    use super::*;

    fn dg(seq: u32, t_ms: u64, p: [f64; 3]) -> [u8; 80] {
        TipDatagram {
            flags: FLAG_TRACKING_VALID,
            marker_id: 1,
            session_id: 9,
            sequence: seq,
            capture_time_ns: t_ms * 1_000_000,
            position_m: p,
            quality_m: f32::NAN,
            covariance_m2: [0.0; 6],
        }
        .encode()
    }

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn sequence_duplicates_reordering_loss_and_sessions() {
        let mut f = TipFilter::new(TipReceiverConfig::default()).unwrap();
        assert!(f.accept(&dg(10, 0, [0.0, 0.0, 0.1]), None, ms(1)).is_ok());
        assert_eq!(
            f.accept(&dg(10, 0, [0.0, 0.0, 0.1]), None, ms(2)),
            Err(RejectReason::Sequence)
        );
        assert!(f.accept(&dg(13, 30, [0.0, 0.0, 0.1]), None, ms(31)).is_ok());
        assert_eq!(f.counters().lost, 2);
        assert_eq!(
            f.accept(&dg(12, 20, [0.0, 0.0, 0.1]), None, ms(32)),
            Err(RejectReason::Sequence)
        );
        // Wrap-around is in order.
        let mut g = TipFilter::new(TipReceiverConfig::default()).unwrap();
        assert!(
            g.accept(&dg(u32::MAX, 0, [0.0, 0.0, 0.1]), None, ms(1))
                .is_ok()
        );
        assert!(g.accept(&dg(0, 10, [0.0, 0.0, 0.1]), None, ms(11)).is_ok());
        assert_eq!(f.counters().get(RejectReason::Sequence), 2);
    }

    #[test]
    fn staleness_workspace_and_speed_gate_with_reacquisition() {
        let mut f = TipFilter::new(TipReceiverConfig::default()).unwrap();
        assert!(f.accept(&dg(1, 0, [0.0, 0.0, 0.1]), None, ms(5)).is_ok());
        // Arrives 60 ms later than the best latency: stale.
        assert_eq!(
            f.accept(&dg(2, 10, [0.0, 0.0, 0.1]), None, ms(75)),
            Err(RejectReason::Stale)
        );
        assert_eq!(
            f.accept(&dg(3, 20, [0.0, 0.0, 0.5]), None, ms(25)),
            Err(RejectReason::Workspace)
        );
        // A 5 cm jump in 10 ms = 5 m/s: gated 4 times, then re-acquired.
        for k in 0..4 {
            let r = f.accept(
                &dg(4 + k, 30 + 10 * u64::from(k), [0.05, 0.0, 0.1]),
                None,
                ms(35 + 10 * u64::from(k)),
            );
            assert_eq!(r, Err(RejectReason::SpeedGate));
        }
        let Ok(TipEvent::Sample(s)) = f.accept(&dg(8, 70, [0.05, 0.0, 0.1]), None, ms(75)) else {
            panic!()
        };
        assert!(s.reacquired);
        assert_eq!(f.slot().latest().unwrap().sequence, 8);
        let c = f.counters();
        assert_eq!(
            (c.get(RejectReason::SpeedGate), c.reacquisitions, c.accepted),
            (4, 1, 2)
        );
        assert!(!f.is_lost(ms(100)));
        assert!(f.is_lost(ms(300)));
    }

    #[test]
    fn source_allow_list_and_transform() {
        let cfg = TipReceiverConfig {
            allowed_sources: vec!["127.0.0.1".parse().unwrap()],
            tracker_to_base_rotation: [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            tracker_to_base_translation_m: [0.0, 0.0, 0.05],
            ..TipReceiverConfig::default()
        };
        let mut f = TipFilter::new(cfg).unwrap();
        let other: IpAddr = "127.0.0.2".parse().unwrap();
        assert_eq!(
            f.accept(&dg(1, 0, [0.01, 0.0, 0.1]), Some(other), ms(1)),
            Err(RejectReason::Source)
        );
        let Ok(TipEvent::Sample(s)) = f.accept(
            &dg(1, 0, [0.01, 0.0, 0.1]),
            Some("127.0.0.1".parse().unwrap()),
            ms(1),
        ) else {
            panic!()
        };
        assert!((s.position_m[1] - 0.01).abs() < 1e-12 && (s.position_m[2] - 0.15).abs() < 1e-12);
        let bad = TipReceiverConfig {
            tracker_to_base_rotation: [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            ..TipReceiverConfig::default()
        };
        assert!(TipFilter::new(bad).is_err());
    }
}

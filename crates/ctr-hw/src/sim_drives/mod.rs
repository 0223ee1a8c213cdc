//! Simulated EPOS4 network with virtual time and fault injection.
//!
//! [`SimNetwork`] implements [`CanTransport`]: frames sent by the master reach every drive at once; drive frames
//! become receivable after an optional per-node delay. Virtual time advances only inside
//! [`CanTransport::recv`] (or [`SimNetwork::advance_to`]), in 1 ms physics ticks, so tests are deterministic and
//! fast. [`crate::socketcand::SocketcandHub::attach_sim`] serves the same network over TCP in real time.
//!
//! Steady-state operation (SYNC, PDOs, heartbeats) does not allocate.

pub mod drive;
pub mod od;
pub mod sdo_server;

use crate::epos4::config::HardwareConfig;
use crate::error::HwError;
use crate::frame::Frame;
use crate::transport::CanTransport;
pub use drive::{SimDrive, SimDriveConfig};
use std::collections::VecDeque;
use std::time::Duration;

const TICK: Duration = Duration::from_millis(1);

#[derive(Debug, Clone, Copy, Default)]
struct NodeFaults {
    drop_from: u32,
    drop_to: u32,
    drop_every_from: u32,
    counter: u32,
    delay: Duration,
}

/// A set of simulated drives on one virtual bus.
#[derive(Debug)]
pub struct SimNetwork {
    now: Duration,
    next_tick: Duration,
    drives: Vec<SimDrive>,
    faults: Vec<NodeFaults>,
    queue: VecDeque<(Duration, Frame)>,
    bus_off: bool,
    capture: Option<Vec<(Duration, Frame)>>,
    dropped: u64,
}

impl SimNetwork {
    /// A network with the given drives, time origin zero; drives boot after their boot delay.
    pub fn new(configs: &[SimDriveConfig]) -> Self {
        SimNetwork {
            now: Duration::ZERO,
            next_tick: TICK,
            drives: configs
                .iter()
                .map(|c| SimDrive::new(c.clone(), Duration::ZERO))
                .collect(),
            faults: vec![NodeFaults::default(); configs.len()],
            queue: VecDeque::with_capacity(1024),
            bus_off: false,
            capture: None,
            dropped: 0,
        }
    }

    /// One drive per axis of `cfg` (node ids and encoder resolutions from the config, hard stops at the
    /// software limits plus 5 %).
    pub fn from_config(cfg: &HardwareConfig) -> Result<Self, HwError> {
        cfg.validate()?;
        let mut v = Vec::new();
        for (i, a) in cfg.axes.iter().enumerate() {
            let s = a.scale()?;
            let mut d = SimDriveConfig::new(a.node_id, a.encoder_inc_per_rev);
            let span = a.position_max_m_or_rad - a.position_min_m_or_rad;
            d.hard_stops_inc = (
                s.to_inc(i, a.position_min_m_or_rad - 0.05 * span)?,
                s.to_inc(i, a.position_max_m_or_rad + 0.05 * span)?,
            );
            v.push(d);
        }
        Ok(Self::new(&v))
    }

    /// The drives.
    pub fn drives(&self) -> &[SimDrive] {
        &self.drives
    }

    /// The drive with node id `node`.
    pub fn drive(&self, node: u8) -> Option<&SimDrive> {
        self.drives.iter().find(|d| d.node() == node)
    }

    fn idx(&self, node: u8) -> Option<usize> {
        self.drives.iter().position(|d| d.node() == node)
    }

    /// Mutable access to a drive (for fault injection not covered below).
    pub fn drive_mut(&mut self, node: u8) -> Option<&mut SimDrive> {
        self.drives.iter_mut().find(|d| d.node() == node)
    }

    /// Starts recording every bus frame (master and drives) with its time.
    pub fn set_capture(&mut self, on: bool) {
        self.capture = on.then(Vec::new);
    }

    /// The recorded frames.
    pub fn captured(&self) -> &[(Duration, Frame)] {
        self.capture.as_deref().unwrap_or(&[])
    }

    /// Number of frames dropped by fault injection.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Fault: drop the next `count` frames sent by `node`.
    pub fn drop_from(&mut self, node: u8, count: u32) {
        if let Some(i) = self.idx(node) {
            self.faults[i].drop_from = count;
        }
    }

    /// Fault: drop every `n`-th frame sent by `node` (0 = off).
    pub fn drop_every_from(&mut self, node: u8, n: u32) {
        if let Some(i) = self.idx(node) {
            self.faults[i].drop_every_from = n;
        }
    }

    /// Fault: drop the next `count` frames addressed to (or broadcast and seen by) `node`.
    pub fn drop_to(&mut self, node: u8, count: u32) {
        if let Some(i) = self.idx(node) {
            self.faults[i].drop_to = count;
        }
    }

    /// Fault: delay every frame of `node` by `delay`.
    pub fn set_delay(&mut self, node: u8, delay: Duration) {
        if let Some(i) = self.idx(node) {
            self.faults[i].delay = delay;
        }
    }

    /// Fault: the drive reboots now (power dip): unexpected boot-up, all objects back to defaults.
    pub fn reboot(&mut self, node: u8) {
        let now = self.now;
        if let Some(d) = self.drive_mut(node) {
            d.reset_node(now);
        }
        self.collect();
    }

    /// Fault: the drive raises EMCY `code` and goes to Fault.
    pub fn raise_emcy(&mut self, node: u8, code: u16) {
        if let Some(d) = self.drive_mut(node) {
            d.raise_fault(code);
        }
        self.collect();
    }

    /// Fault: the drive's SDO server stops (or resumes) answering.
    pub fn set_sdo_silent(&mut self, node: u8, silent: bool) {
        if let Some(d) = self.drive_mut(node) {
            d.sdo_silent = silent;
        }
    }

    /// Fault: the drive loses power (silent, motor off) or gets it back (then boots).
    pub fn set_powered(&mut self, node: u8, on: bool) {
        let now = self.now;
        if let Some(d) = self.drive_mut(node) {
            if on && !d.powered {
                d.powered = true;
                d.reset_node(now);
            } else if !on {
                d.powered = false;
            }
        }
    }

    /// Fault: block the mechanics of `node` (position actual frozen, so the following error grows).
    pub fn set_stalled(&mut self, node: u8, stalled: bool) {
        if let Some(d) = self.drive_mut(node) {
            d.stalled = stalled;
        }
    }

    /// Fault: the host controller goes bus-off (the next receive fails with [`HwError::BusOff`]; while bus-off,
    /// the master's frames are lost).
    pub fn set_bus_off(&mut self, on: bool) {
        self.bus_off = on;
    }

    fn collect(&mut self) {
        for (i, d) in self.drives.iter_mut().enumerate() {
            while let Some(f) = d.outbox.pop_front() {
                let fl = &mut self.faults[i];
                if fl.drop_from > 0 {
                    fl.drop_from -= 1;
                    self.dropped += 1;
                    continue;
                }
                if fl.drop_every_from > 0 {
                    fl.counter += 1;
                    if fl.counter.is_multiple_of(fl.drop_every_from) {
                        self.dropped += 1;
                        continue;
                    }
                }
                if let Some(c) = self.capture.as_mut() {
                    c.push((self.now, f));
                }
                self.queue.push_back((self.now + fl.delay, f));
            }
        }
        // Drive-to-drive traffic (e.g. heartbeats) is not needed by the EPOS4 subset.
    }

    /// Delivers a frame from the master to all drives at the current time.
    pub fn inject(&mut self, frame: &Frame) {
        if let Some(c) = self.capture.as_mut() {
            c.push((self.now, *frame));
        }
        let now = self.now;
        for (i, d) in self.drives.iter_mut().enumerate() {
            let fl = &mut self.faults[i];
            if fl.drop_to > 0 {
                fl.drop_to -= 1;
                self.dropped += 1;
                continue;
            }
            d.on_frame(now, frame);
        }
        self.collect();
    }

    /// Advances virtual time to `t` (no-op if in the past), ticking the drives every 1 ms.
    pub fn advance_to(&mut self, t: Duration) {
        while self.next_tick <= t {
            self.now = self.next_tick;
            let now = self.now;
            for d in &mut self.drives {
                d.tick(now, TICK);
            }
            self.collect();
            self.next_tick += TICK;
        }
        if t > self.now {
            self.now = t;
        }
    }

    /// Pops a frame that is receivable now.
    pub fn pop_ready(&mut self) -> Option<Frame> {
        let now = self.now;
        let i = self.queue.iter().position(|(t, _)| *t <= now)?;
        self.queue.remove(i).map(|(_, f)| f)
    }

    fn next_event(&self) -> Duration {
        let q = self
            .queue
            .iter()
            .map(|(t, _)| *t)
            .min()
            .unwrap_or(Duration::MAX);
        q.min(self.next_tick)
    }
}

impl CanTransport for SimNetwork {
    fn send(&mut self, frame: &Frame) -> Result<(), HwError> {
        if self.bus_off {
            return Err(HwError::BusOff);
        }
        self.inject(frame);
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        if self.bus_off {
            return Err(HwError::BusOff);
        }
        let end = self.now + timeout;
        loop {
            if let Some(f) = self.pop_ready() {
                return Ok(Some(f));
            }
            if self.now >= end {
                return Ok(None);
            }
            let t = self.next_event().min(end);
            self.advance_to(t);
        }
    }

    fn now(&self) -> Duration {
        self.now
    }
}

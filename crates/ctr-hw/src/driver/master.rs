//! The generic blocking CANopen master (NMT, SDO, heartbeat, EMCY) and its background events.

use crate::canopen::emcy::Emcy;
use crate::canopen::heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use crate::canopen::nmt::{NmtCommand, nmt_frame};
use crate::canopen::sdo::{self, SdoClient, SdoStep};
use crate::error::HwError;
use crate::frame::Frame;
use crate::transport::CanTransport;
use std::collections::VecDeque;
use std::time::Duration;

/// A background event seen by the [`Master`] while it received frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MasterEvent {
    /// A heartbeat consumer event.
    Heartbeat(HeartbeatEvent),
    /// An emergency message.
    Emcy(Emcy),
}

/// Blocking CANopen master helpers over a transport: NMT, SDO (per node, serialised), heartbeat producer and
/// consumer, EMCY collection. Every wait uses the transport's clock, so it works in virtual time too.
pub struct Master<T: CanTransport> {
    bus: T,
    sdo: Vec<SdoClient>,
    hb_prod: HeartbeatProducer,
    hb: HeartbeatConsumer,
    events: VecDeque<MasterEvent>,
}

impl<T: CanTransport> Master<T> {
    /// A master for `nodes`, producing its own heartbeat as `master_node` every `master_hb` (zero = off),
    /// supervising node heartbeats with `hb_timeout` (once armed), SDO timeout `sdo_timeout`.
    pub fn new(
        bus: T,
        nodes: &[u8],
        master_node: u8,
        master_hb: Duration,
        hb_timeout: Duration,
        sdo_timeout: Duration,
    ) -> Self {
        let now = bus.now();
        Master {
            sdo: nodes
                .iter()
                .map(|&n| SdoClient::new(n, sdo_timeout))
                .collect(),
            hb_prod: HeartbeatProducer::new(master_node, master_hb, now),
            hb: HeartbeatConsumer::new(nodes, hb_timeout),
            events: VecDeque::with_capacity(64),
            bus,
        }
    }

    /// The transport.
    pub fn bus(&self) -> &T {
        &self.bus
    }

    /// The transport, mutably (e.g. for simulator fault injection).
    pub fn bus_mut(&mut self) -> &mut T {
        &mut self.bus
    }

    /// Consumes the master, returning the transport.
    pub fn into_bus(self) -> T {
        self.bus
    }

    /// The transport's time.
    pub fn now(&self) -> Duration {
        self.bus.now()
    }

    /// Sends one frame.
    pub fn send(&mut self, f: &Frame) -> Result<(), HwError> {
        self.bus.send(f)
    }

    /// Sends an NMT command to `node` (0 = all).
    pub fn nmt(&mut self, cmd: NmtCommand, node: u8) -> Result<(), HwError> {
        self.bus.send(&nmt_frame(cmd, node))
    }

    /// Starts heartbeat supervision of all nodes now.
    pub fn arm_heartbeat(&mut self) {
        let now = self.now();
        self.hb.arm(now);
    }

    /// Stops heartbeat supervision.
    pub fn disarm_heartbeat(&mut self) {
        self.hb.disarm();
    }

    /// Takes the oldest pending background event.
    pub fn take_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }

    fn push_event(&mut self, e: MasterEvent) {
        if self.events.len() == self.events.capacity() {
            self.events.pop_front();
        }
        self.events.push_back(e);
    }

    /// Sends the master heartbeat if due and checks heartbeat timeouts. Does not allocate.
    pub fn service(&mut self) -> Result<(), HwError> {
        let now = self.now();
        if let Some(f) = self.hb_prod.poll(now) {
            self.bus.send(&f)?;
        }
        while let Some(e) = self.hb.poll(now) {
            self.push_event(MasterEvent::Heartbeat(e));
        }
        Ok(())
    }

    /// Receives one frame (waiting at most `timeout`, bounded by the master's own deadlines), records heartbeat
    /// and EMCY events, and returns the frame. Does not allocate.
    pub fn poll_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        self.service()?;
        let now = self.now();
        let mut wait = timeout;
        if let Some(d) = self.hb_prod.deadline() {
            wait = wait.min(d.saturating_sub(now));
        }
        if let Some(d) = self.hb.deadline() {
            wait = wait.min(d.saturating_sub(now) + Duration::from_millis(1));
        }
        let f = self.bus.recv(wait)?;
        let now = self.now();
        if let Some(f) = &f {
            if let Some(e) = self.hb.on_frame(now, f) {
                self.push_event(MasterEvent::Heartbeat(e));
            } else if let Some(e) = Emcy::decode(f) {
                self.push_event(MasterEvent::Emcy(e));
            }
        }
        Ok(f)
    }

    /// Waits until `t`, handling background frames.
    pub fn pump_until(&mut self, t: Duration) -> Result<(), HwError> {
        loop {
            let now = self.now();
            if now >= t {
                return self.service();
            }
            self.poll_frame(t - now)?;
        }
    }

    /// Waits for a boot-up message from each of `nodes` (events for them are consumed), up to `timeout`.
    pub fn wait_boot_up(&mut self, nodes: &[u8], timeout: Duration) -> Result<(), HwError> {
        let end = self.now() + timeout;
        let mut seen = [false; 16];
        loop {
            while let Some(e) = self.take_event() {
                if let MasterEvent::Heartbeat(HeartbeatEvent::BootUp { node }) = e
                    && let Some(i) = nodes.iter().position(|&n| n == node)
                {
                    seen[i.min(15)] = true;
                }
            }
            if let Some(i) = (0..nodes.len().min(16)).find(|&i| !seen[i]) {
                let now = self.now();
                if now >= end {
                    return Err(HwError::Timeout {
                        node: nodes[i],
                        what: "boot-up",
                        timeout,
                    });
                }
                self.poll_frame(end - now)?;
            } else {
                return Ok(());
            }
        }
    }

    /// Receives and records every frame already waiting in the transport, without blocking, then drops the
    /// pending events: what was said before this point (old boot-ups, beats) cannot be mistaken for an answer.
    pub fn flush(&mut self) -> Result<(), HwError> {
        while self.poll_frame(Duration::ZERO)?.is_some() {}
        self.events.clear();
        Ok(())
    }

    fn client(&mut self, node: u8) -> Result<usize, HwError> {
        self.sdo
            .iter()
            .position(|c| c.node() == node)
            .ok_or(HwError::InvalidConfig {
                field: "node".to_owned(),
                value: node.to_string(),
                constraint: "node is not managed by this master",
            })
    }

    /// Runs one SDO transfer to its end. A transport error cancels it locally (the client is free
    /// for the next transfer; the server times out on its own) and is returned.
    fn transfer(&mut self, i: usize, first: Frame) -> Result<(), HwError> {
        let r = self.transfer_inner(i, first);
        if r.is_err() {
            // Nothing to send: the bus just failed, and the server's own timeout ends its side.
            let _ = self.sdo[i].cancel(sdo::ABORT_TIMEOUT);
        }
        r
    }

    fn transfer_inner(&mut self, i: usize, first: Frame) -> Result<(), HwError> {
        self.bus.send(&first)?;
        loop {
            let now = self.now();
            let step = self.sdo[i].poll(now);
            let step = match step {
                SdoStep::Idle => {
                    let wait = self.sdo[i].deadline().unwrap_or(now).saturating_sub(now);
                    match self.poll_frame(wait)? {
                        Some(f) => {
                            let now = self.now();
                            self.sdo[i].on_frame(now, &f)
                        }
                        None => continue,
                    }
                }
                s => s,
            };
            match step {
                SdoStep::Idle => {}
                SdoStep::Send(f) => self.bus.send(&f)?,
                SdoStep::Done => return Ok(()),
                SdoStep::Failed { error, abort } => {
                    if let Some(a) = abort {
                        self.bus.send(&a)?;
                    }
                    return Err(error);
                }
            }
        }
    }

    /// Reads `index:sub` of `node` (expedited or segmented); returns the bytes.
    pub fn sdo_read(&mut self, node: u8, index: u16, sub: u8) -> Result<Vec<u8>, HwError> {
        let i = self.client(node)?;
        let now = self.now();
        let f = self.sdo[i].upload(now, index, sub)?;
        self.transfer(i, f)?;
        Ok(self.sdo[i].data().to_vec())
    }

    /// Writes `data` to `index:sub` of `node` (expedited for 1..=4 bytes, segmented otherwise).
    pub fn sdo_write(&mut self, node: u8, index: u16, sub: u8, data: &[u8]) -> Result<(), HwError> {
        let i = self.client(node)?;
        let now = self.now();
        let f = self.sdo[i].download(now, index, sub, data)?;
        self.transfer(i, f)
    }

    /// Reads an integer object of `n` bytes (1 to 8), sign-extended when `signed`.
    pub fn read_int(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        n: usize,
        signed: bool,
    ) -> Result<i64, HwError> {
        if !(1..=8).contains(&n) {
            return Err(HwError::SdoProtocol {
                node,
                index,
                sub,
                detail: "an integer object has 1 to 8 bytes",
            });
        }
        let d = self.sdo_read(node, index, sub)?;
        if d.len() != n {
            return Err(HwError::SdoProtocol {
                node,
                index,
                sub,
                detail: "unexpected data length",
            });
        }
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&d);
        let raw = u64::from_le_bytes(b);
        Ok(if signed {
            let sh = 64 - 8 * n as u32;
            ((raw << sh) as i64) >> sh
        } else {
            raw as i64
        })
    }

    /// Writes the low `n` bytes (1, 2 or 4) of `v`.
    pub fn write_int(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        n: usize,
        v: i64,
    ) -> Result<(), HwError> {
        let b = v.to_le_bytes();
        self.sdo_write(node, index, sub, &b[..n.clamp(1, 8)])
    }

    /// Writes then reads back an integer object; errors with [`HwError::ReadBackMismatch`].
    pub fn write_verify(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        n: usize,
        signed: bool,
        v: i64,
    ) -> Result<(), HwError> {
        self.write_int(node, index, sub, n, v)?;
        let r = self.read_int(node, index, sub, n, signed)?;
        let mask = if n >= 8 { -1i64 } else { (1i64 << (8 * n)) - 1 };
        if (r & mask) != (v & mask) {
            return Err(HwError::ReadBackMismatch {
                node,
                index,
                sub,
                written: v,
                read: r,
            });
        }
        Ok(())
    }
}

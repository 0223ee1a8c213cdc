//! The end of a run: the quick-stop ramp, disabling every drive until its statusword shows the power stage
//! off, and leaving the bus so that a drive that could not be confirmed off keeps supervising the master.
//!
//! Order on the wire (per node): controlword 0x0002 (quick stop) for the ramp, then 0x0000 (disable voltage,
//! CiA 402 transitions 12 / 9 / 7 to Switch On Disabled) through the RPDOs until the TPDO statusword of every node
//! reads a power-off state; for a node whose PDO feedback does not confirm it, 0x0000 is written to 0x6040 by
//! SDO and 0x6041 read back. Only nodes confirmed off get their heartbeat consumer switched off
//! (0x1016:01 = 0); every node is then sent NMT enter pre-operational. A node that is not confirmed off keeps
//! watching the master's heartbeat, so it faults (and cuts its power stage) once the PC stops beating.

use super::{ALL, Drives};
use crate::canopen::cia402::{CW_DISABLE_VOLTAGE, State402};
use crate::canopen::nmt::NmtCommand;
use crate::driver::status::StopCause;
use crate::epos4::od;
use crate::error::HwError;
use crate::transport::CanTransport;
use std::fmt;
use std::time::Duration;

/// How the end state of a node was established.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Confirmation {
    /// The node's TPDO statusword showed the power stage off.
    Pdo,
    /// The statusword read back by SDO (after an SDO write of 0x0000 to the controlword) showed it off.
    Sdo,
    /// Neither the PDO feedback nor an SDO read confirmed the power stage off.
    NotConfirmed,
}

/// The end state of one node after [`Drives::shutdown`] / [`Drives::quick_stop_and_shutdown`].
#[derive(Debug, Clone, PartialEq)]
pub struct NodeEnd {
    /// Axis index.
    pub axis: usize,
    /// Node id.
    pub node: u8,
    /// The last statusword seen (PDO or SDO), if any.
    pub statusword: Option<u16>,
    /// Its CiA 402 state ([`State402::Unknown`] without a statusword).
    pub state: State402,
    /// How the state was established.
    pub confirmed: Confirmation,
    /// The heartbeat consumer (0x1016:01) was switched off (only for nodes confirmed off).
    pub supervision_off: bool,
    /// The last error met for this node (SDO abort, timeout, transport), if any.
    pub error: Option<String>,
}

impl NodeEnd {
    /// True when the node is confirmed to have its power stage off.
    pub fn is_off(&self) -> bool {
        self.confirmed != Confirmation::NotConfirmed && self.state.is_power_off()
    }
}

/// What the end of a run left behind, node by node.
#[derive(Debug, Clone, PartialEq)]
pub struct ShutdownReport {
    /// One entry per axis, in configuration order.
    pub nodes: Vec<NodeEnd>,
    /// Time spent in the quick-stop ramp (zero for an orderly disable).
    pub ramp: Duration,
    /// Time from the first disable command until every node was confirmed off (or the timeout).
    pub disable: Duration,
}

impl ShutdownReport {
    /// True when every node is confirmed off.
    pub fn all_off(&self) -> bool {
        self.nodes.iter().all(NodeEnd::is_off)
    }

    /// The nodes that are not confirmed off.
    pub fn not_off(&self) -> impl Iterator<Item = &NodeEnd> {
        self.nodes.iter().filter(|n| !n.is_off())
    }
}

impl fmt::Display for ShutdownReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, n) in self.nodes.iter().enumerate() {
            if k > 0 {
                f.write_str(", ")?;
            }
            match n.statusword {
                Some(sw) => write!(f, "node {} {:?} (0x{sw:04X}", n.node, n.state)?,
                None => write!(f, "node {} no statusword (", n.node)?,
            }
            match n.confirmed {
                Confirmation::Pdo => f.write_str(", PDO)")?,
                Confirmation::Sdo => f.write_str(", SDO)")?,
                Confirmation::NotConfirmed => f.write_str(", NOT CONFIRMED OFF)")?,
            }
        }
        Ok(())
    }
}

/// SDO attempts per node (write 0x0000 to the controlword, read the statusword) in the fallback, when the
/// transport fails (an SDO abort or timeout is not retried).
const SDO_ATTEMPTS: usize = 3;

/// Consecutive cycles without motion (at most one increment) after which a quick-stop ramp counts as done.
const STILL_CYCLES: u32 = 3;

impl<T: CanTransport> Drives<T> {
    /// Orderly end: disables every axis (controlword 0x0000 through the PDOs until each TPDO statusword shows
    /// the power stage off, up to `disable_timeout_ms`; SDO write of the controlword and SDO read of the
    /// statusword for a node not confirmed that way), switches off the heartbeat supervision of the nodes
    /// confirmed off (0x1016:01 = 0) and sends NMT enter pre-operational to every node. Afterwards
    /// [`Drives::cycle`] returns [`crate::HwError::NotBroughtUp`].
    ///
    /// Disabling wins over a pending quick stop: call [`Drives::quick_stop_and_shutdown`] to ramp down first.
    /// Returns the end state of every node (check [`ShutdownReport::all_off`]): a node that cannot be reached
    /// is reported [`Confirmation::NotConfirmed`] with the error met. Allocates.
    pub fn shutdown(&mut self) -> ShutdownReport {
        self.end(Duration::ZERO)
    }

    /// End after a fault or interruption: quick stop of all axes (controlword 0x0002; an existing stop keeps its
    /// cause), cycles until every axis is still for a few cycles or `ramp` after the stop began (whichever is
    /// first), then as [`Drives::shutdown`]. Allocates.
    pub fn quick_stop_and_shutdown(&mut self, ramp: Duration) -> ShutdownReport {
        self.end(ramp.max(Duration::from_nanos(1)))
    }

    fn end(&mut self, ramp: Duration) -> ShutdownReport {
        let n = self.axes.len();
        let mut seen: Vec<Option<u16>> = self
            .fb
            .iter()
            .map(|f| (f.statusword != 0 || f.fresh).then_some(f.statusword))
            .collect();
        let mut errors: Vec<Option<String>> = vec![None; n];
        let mut bus_error: Option<String> = None;
        let start = self.m.now();
        let mut ramp_took = Duration::ZERO;
        let mut disable_took = Duration::ZERO;
        let mut pdo_ok = vec![false; n];
        if self.running {
            // The ramp, timed from the start of the stop.
            if !ramp.is_zero() {
                if self.stop.is_none() {
                    self.set_stop(ALL, StopCause::Requested, start);
                }
                let began = self.stop.map_or(start, |s| s.at.min(start));
                let end = began + ramp;
                let mut still = vec![0u32; n];
                let mut last: Vec<i32> = self.fb.iter().map(|f| f.position_inc).collect();
                loop {
                    // A transport error (a lost send) does not end the ramp: only its time does.
                    if let Err(e) = self.cycle() {
                        bus_error = Some(e.to_string());
                        if self.m.now() >= end {
                            break;
                        }
                        continue;
                    }
                    for (i, f) in self.fb.iter().enumerate() {
                        if f.fresh {
                            seen[i] = Some(f.statusword);
                            if (f.position_inc - last[i]).abs() <= 1 || f.state.is_power_off() {
                                still[i] += 1;
                            } else {
                                still[i] = 0;
                            }
                            last[i] = f.position_inc;
                        }
                    }
                    if self.m.now() >= end || still.iter().all(|&s| s >= STILL_CYCLES) {
                        break;
                    }
                }
                ramp_took = self.m.now().saturating_sub(start);
            }
            // Disable through the PDOs.
            self.disabling = true;
            let t0 = self.m.now();
            let timeout = Duration::from_millis(u64::from(self.cfg.disable_timeout_ms));
            while self.m.now() < t0 + timeout {
                if let Err(e) = self.cycle() {
                    bus_error = Some(e.to_string());
                    continue;
                }
                for (i, f) in self.fb.iter().enumerate() {
                    if f.fresh {
                        seen[i] = Some(f.statusword);
                        // Only a statusword that answers the disable command counts.
                        pdo_ok[i] =
                            f.state.is_power_off() && self.axes[i].seq.last() == CW_DISABLE_VOLTAGE;
                    }
                }
                if pdo_ok.iter().all(|&o| o) {
                    break;
                }
            }
            disable_took = self.m.now().saturating_sub(t0);
        }
        self.running = false;
        self.m.disarm_heartbeat();
        // Nodes the PDOs did not confirm: disable and read back by SDO.
        let mut confirmed = vec![Confirmation::NotConfirmed; n];
        for i in 0..n {
            let node = self.axes[i].node;
            if pdo_ok[i] {
                confirmed[i] = Confirmation::Pdo;
                continue;
            }
            // Transport errors (a lost send) are retried; an SDO abort or timeout is an answer.
            let transport = |e: &HwError| {
                matches!(
                    e,
                    HwError::Io { .. } | HwError::BusOff | HwError::SdoBusy { .. }
                )
            };
            for _ in 0..SDO_ATTEMPTS {
                let w =
                    self.m
                        .write_int(node, od::CONTROLWORD, 0, 2, i64::from(CW_DISABLE_VOLTAGE));
                let r = self.m.read_int(node, od::STATUSWORD, 0, 2, false);
                let retry = w.as_ref().err().is_some_and(transport)
                    || r.as_ref().err().is_some_and(transport);
                if let Err(e) = w {
                    errors[i] = Some(e.to_string());
                }
                match r {
                    Ok(v) => {
                        let sw = v as u16;
                        seen[i] = Some(sw);
                        if State402::from_statusword(sw).is_power_off() {
                            confirmed[i] = Confirmation::Sdo;
                        }
                    }
                    Err(e) => errors[i] = Some(e.to_string()),
                }
                if confirmed[i] == Confirmation::Sdo || !retry {
                    break;
                }
            }
        }
        // Supervision off only where the power stage is confirmed off; every node leaves operational.
        let mut supervision_off = vec![false; n];
        for i in 0..n {
            let node = self.axes[i].node;
            if confirmed[i] != Confirmation::NotConfirmed {
                match self.m.write_int(node, od::CONSUMER_HEARTBEAT, 1, 4, 0) {
                    Ok(()) => supervision_off[i] = true,
                    Err(e) => errors[i] = Some(e.to_string()),
                }
            }
            if let Err(e) = self.m.nmt(NmtCommand::EnterPreOperational, node) {
                errors[i].get_or_insert_with(|| e.to_string());
            }
        }
        let nodes = (0..n)
            .map(|i| {
                let state = seen[i].map_or(State402::Unknown, State402::from_statusword);
                let confirmed = if state.is_power_off() {
                    confirmed[i]
                } else {
                    Confirmation::NotConfirmed
                };
                let error = match confirmed {
                    Confirmation::NotConfirmed => errors[i].clone().or_else(|| bus_error.clone()),
                    _ => errors[i].clone(),
                };
                NodeEnd {
                    axis: i,
                    node: self.axes[i].node,
                    statusword: seen[i],
                    state,
                    confirmed,
                    supervision_off: supervision_off[i],
                    error,
                }
            })
            .collect();
        ShutdownReport {
            nodes,
            ramp: ramp_took,
            disable: disable_took,
        }
    }
}

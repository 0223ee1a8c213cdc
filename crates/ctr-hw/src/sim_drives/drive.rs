//! One simulated EPOS4: object dictionary, SDO server, NMT/heartbeat, PDO engine, CiA 402 machine and motion.

use super::od::{Access, DataType, ObjectDictionary};
use super::sdo_server::{SdoServer, SdoTarget};
use crate::canopen::cia402::*;
use crate::canopen::emcy::Emcy;
use crate::canopen::nmt::{NmtCommand, NmtState, decode_heartbeat, decode_nmt, heartbeat_frame};
use crate::canopen::pdo::MapEntry;
use crate::canopen::sdo::{
    ABORT_CANNOT_STORE, ABORT_NOT_MAPPABLE, ABORT_PDO_LENGTH, ABORT_RANGE, ABORT_UNSUPPORTED_ACCESS,
};
use crate::canopen::{cob, sync::is_sync};
use crate::epos4::od::*;
use crate::frame::Frame;
use std::collections::VecDeque;
use std::time::Duration;

/// Parameters of one simulated drive.
#[derive(Debug, Clone, PartialEq)]
pub struct SimDriveConfig {
    /// Node id.
    pub node: u8,
    /// Encoder increments per motor revolution (0x3000:05).
    pub inc_per_rev: u32,
    /// Initial position actual (inc).
    pub initial_position_inc: i32,
    /// Mechanical hard stops (inc) used by current-threshold homing.
    pub hard_stops_inc: (i32, i32),
    /// Time from reset to the boot-up message.
    pub boot_delay: Duration,
    /// Position loop lag time constant.
    pub lag: Duration,
}

impl SimDriveConfig {
    /// Defaults for `node`.
    pub fn new(node: u8, inc_per_rev: u32) -> Self {
        SimDriveConfig {
            node,
            inc_per_rev,
            initial_position_inc: 0,
            hard_stops_inc: (-1_000_000, 1_000_000),
            boot_delay: Duration::from_millis(5),
            lag: Duration::from_millis(3),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Homing {
    Idle,
    Running { dir: f64 },
    Attained,
    Error,
}

/// One simulated EPOS4 drive.
#[derive(Debug)]
pub struct SimDrive {
    cfg: SimDriveConfig,
    od: ObjectDictionary,
    sdo: SdoServer,
    nmt: NmtState,
    /// Boot-up pending at this time (after a reset).
    boot_at: Option<Duration>,
    state: State402,
    last_cw: u16,
    actual: f64,
    demand: f64,
    vel: f64,
    target: f64,
    queued: Option<f64>,
    moving: bool,
    ack: bool,
    limit_active: bool,
    homing: Homing,
    csp_target: f64,
    hb_next: Duration,
    master_seen: Option<Duration>,
    hb_fault_raised: bool,
    rpdo_pending: [Option<Frame>; 4],
    tpdo_sync: [u16; 4],
    tpdo_last: [Option<Frame>; 4],
    tpdo_last_time: [Duration; 4],
    last_sync: Option<Duration>,
    now: Duration,
    pub(crate) outbox: VecDeque<Frame>,
    /// Fault injection: the drive answers no SDO.
    pub sdo_silent: bool,
    /// Fault injection: the drive is unpowered (silent, frozen).
    pub powered: bool,
    /// Fault injection: the mechanics are blocked (actual position frozen).
    pub stalled: bool,
    scratch: Vec<u8>,
    defer_cw: bool,
    deferred_cw: Option<u16>,
    csp_period_mismatch: bool,
}

const DEVICE_NAME_STR: &[u8] = b"EPOS4 Module 24/1.5 (simulated)";

fn build_od(cfg: &SimDriveConfig) -> ObjectDictionary {
    use Access::*;
    use DataType::*;
    let n = i64::from(cfg.node);
    let mut od = ObjectDictionary::default();
    od.add(DEVICE_TYPE, 0, U32, Ro, false, 0x0002_0192);
    od.add(ERROR_REGISTER, 0, U8, Ro, true, 0);
    od.add_range(0x1003, 0, U8, Rw, false, 0, 0, 0);
    for s in 1..=5 {
        od.add(0x1003, s, U32, Ro, false, 0);
    }
    od.add_range(COB_ID_SYNC, 0, U32, Const, false, 0x80, 0x80, 0x80);
    od.add_bytes(DEVICE_NAME, 0, Str, Const, DEVICE_NAME_STR, 64);
    od.add(0x1010, 0, U8, Const, false, 1);
    od.add(0x1010, 1, U32, Rw, false, 1);
    od.add(0x1014, 0, U32, Ro, false, 0x80 + n);
    od.add(CONSUMER_HEARTBEAT, 0, U8, Const, false, 2);
    od.add(CONSUMER_HEARTBEAT, 1, U32, Rw, false, 0);
    od.add(CONSUMER_HEARTBEAT, 2, U32, Rw, false, 0);
    od.add(PRODUCER_HEARTBEAT, 0, U16, Rw, false, 0);
    od.add(IDENTITY, 0, U8, Const, false, 4);
    od.add(IDENTITY, 1, U32, Ro, false, 0xFB);
    od.add(IDENTITY, 2, U32, Ro, false, 0x6050_0000);
    od.add(IDENTITY, 3, U32, Ro, false, 0x0170_0000);
    od.add(IDENTITY, 4, U32, Ro, false, 0x1000 + n);
    od.add(0x1200, 0, U8, Const, false, 2);
    od.add(0x1200, 1, U32, Ro, false, 0x600 + n);
    od.add(0x1200, 2, U32, Ro, false, 0x580 + n);
    for p in 0..4u16 {
        let rcob = i64::from(cob::RPDO[p as usize]) + n;
        let tcob = i64::from(cob::TPDO[p as usize]) + n;
        let rdef = if p == 0 { rcob } else { 0x8000_0000 | rcob };
        let tdef = if p == 0 {
            0x4000_0000 | tcob
        } else {
            0xC000_0000 | tcob
        };
        od.add(0x1400 + p, 0, U8, Const, false, 2);
        od.add(0x1400 + p, 1, U32, Rw, false, rdef);
        od.add(0x1400 + p, 2, U8, Rw, false, 255);
        od.add(0x1800 + p, 0, U8, Const, false, 3);
        od.add(0x1800 + p, 1, U32, Rw, false, tdef);
        od.add(0x1800 + p, 2, U8, Rw, false, 255);
        od.add(0x1800 + p, 3, U16, Rw, false, 10);
        let rmaps: [&[u32]; 4] = [
            &[0x6040_0010],
            &[0x6040_0010, 0x6060_0008],
            &[0x6040_0010, 0x607A_0020],
            &[0x6040_0010, 0x60FF_0020],
        ];
        let tmaps: [&[u32]; 4] = [
            &[0x6041_0010],
            &[0x6041_0010, 0x6061_0008],
            &[0x6041_0010, 0x6064_0020],
            &[0x6041_0010, 0x606C_0020],
        ];
        for (base, maps) in [(0x1600u16, rmaps), (0x1A00u16, tmaps)] {
            let m = maps[p as usize];
            od.add_range(base + p, 0, U8, Rw, false, m.len() as i64, 0, 8);
            for s in 1..=8u8 {
                let v = m.get(usize::from(s) - 1).copied().unwrap_or(0);
                od.add(base + p, s, U32, Rw, false, i64::from(v));
            }
        }
    }
    od.add(PROGRAM_DATA, 0, U8, Const, false, 1);
    od.add_bytes(PROGRAM_DATA, 1, Domain, Rw, &[], 1024);
    od.add(0x2100, 0, U8, Const, false, 1);
    od.add_bytes(
        0x2100,
        1,
        U64,
        Ro,
        &(0x0123_4567_89AB_CDEFu64 + n as u64).to_le_bytes(),
        8,
    );
    od.add(SENSOR_CONFIG, 0, U8, Const, false, 6);
    od.add(SENSOR_CONFIG, 5, U32, Ro, false, i64::from(cfg.inc_per_rev));
    od.add(HOME_POSITION, 0, I32, Rw, false, 0);
    od.add_range(ABORT_CONNECTION_OPTION, 0, I16, Rw, false, 3, 0, 3);
    od.add(ERROR_CODE, 0, U16, Ro, true, 0);
    od.add(CONTROLWORD, 0, U16, Rw, true, 0);
    od.add(STATUSWORD, 0, U16, Ro, true, 0);
    od.add_range(QUICK_STOP_OPTION, 0, I16, Rw, false, 6, 0, 8);
    od.add(MODES_OF_OPERATION, 0, I8, Rw, true, 1);
    od.add(MODES_DISPLAY, 0, I8, Ro, true, 1);
    od.add(POSITION_DEMAND, 0, I32, Ro, true, 0);
    od.add(POSITION_ACTUAL, 0, I32, Ro, true, 0);
    od.add(FOLLOWING_ERROR_WINDOW, 0, U32, Rw, false, 2000);
    od.add(POSITION_WINDOW, 0, U32, Rw, false, 0xFFFF_FFFF);
    od.add(VELOCITY_ACTUAL, 0, I32, Ro, true, 0);
    od.add(TARGET_POSITION, 0, I32, Rw, true, 0);
    od.add(SOFTWARE_LIMIT, 0, U8, Const, false, 2);
    od.add(SOFTWARE_LIMIT, 1, I32, Rw, false, 0);
    od.add(SOFTWARE_LIMIT, 2, I32, Rw, false, 0);
    od.add(MAX_PROFILE_VELOCITY, 0, U32, Rw, false, 50000);
    od.add(PROFILE_VELOCITY, 0, U32, Rw, true, 1000);
    od.add_range(
        PROFILE_ACCELERATION,
        0,
        U32,
        Rw,
        true,
        10000,
        1,
        0xFFFF_FFFF,
    );
    od.add_range(
        PROFILE_DECELERATION,
        0,
        U32,
        Rw,
        true,
        10000,
        1,
        0xFFFF_FFFF,
    );
    od.add_range(
        QUICK_STOP_DECELERATION,
        0,
        U32,
        Rw,
        false,
        10000,
        1,
        0xFFFF_FFFF,
    );
    od.add(0x6086, 0, I16, Rw, false, 0);
    od.add(HOMING_METHOD, 0, I8, Rw, false, 7);
    od.add(HOMING_SPEEDS, 0, U8, Const, false, 2);
    od.add(HOMING_SPEEDS, 1, U32, Rw, false, 100);
    od.add(HOMING_SPEEDS, 2, U32, Rw, false, 10);
    od.add(HOMING_ACCELERATION, 0, U32, Rw, false, 1000);
    od.add(INTERPOLATION_PERIOD, 0, U8, Const, false, 2);
    od.add_range(INTERPOLATION_PERIOD, 1, U8, Rw, false, 0, 0, 100);
    od.add_range(INTERPOLATION_PERIOD, 2, I8, Rw, false, -3, -6, 0);
    od.add(0x60B1, 0, I32, Rw, true, 0);
    od.add(FOLLOWING_ERROR_ACTUAL, 0, I32, Ro, true, 0);
    od.add(0x60FF, 0, I32, Rw, true, 0);
    od.add(SUPPORTED_MODES, 0, U32, Ro, false, 0x0000_03A5);
    od
}

impl SimDrive {
    /// A powered drive that boots (sends its boot-up) `boot_delay` after `now`.
    pub fn new(cfg: SimDriveConfig, now: Duration) -> Self {
        let od = build_od(&cfg);
        let pos = f64::from(cfg.initial_position_inc);
        let mut d = SimDrive {
            od,
            sdo: SdoServer::default(),
            nmt: NmtState::BootUp,
            boot_at: Some(now + cfg.boot_delay),
            state: State402::NotReadyToSwitchOn,
            last_cw: 0,
            actual: pos,
            demand: pos,
            vel: 0.0,
            target: pos,
            queued: None,
            moving: false,
            ack: false,
            limit_active: false,
            homing: Homing::Idle,
            csp_target: pos,
            hb_next: Duration::ZERO,
            master_seen: None,
            hb_fault_raised: false,
            rpdo_pending: [None; 4],
            tpdo_sync: [0; 4],
            tpdo_last: [None; 4],
            tpdo_last_time: [Duration::ZERO; 4],
            last_sync: None,
            now,
            outbox: VecDeque::with_capacity(64),
            sdo_silent: false,
            powered: true,
            stalled: false,
            scratch: Vec::with_capacity(64),
            defer_cw: false,
            deferred_cw: None,
            csp_period_mismatch: false,
            cfg,
        };
        d.update_od();
        d
    }

    /// The node id.
    pub fn node(&self) -> u8 {
        self.cfg.node
    }
    /// The NMT state.
    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }
    /// The CiA 402 state.
    pub fn state(&self) -> State402 {
        self.state
    }
    /// The position actual value (inc).
    pub fn position_inc(&self) -> i32 {
        self.actual.round() as i32
    }
    /// The demanded velocity (inc/s).
    pub fn velocity_inc_s(&self) -> f64 {
        self.vel
    }
    /// The last error code (0x603F).
    pub fn error_code(&self) -> u16 {
        self.od.value(ERROR_CODE, 0) as u16
    }
    /// Fault injection: sets an object's value internally (e.g. 0x1017 = 0 silences the heartbeat).
    pub fn set_object(&mut self, index: u16, sub: u8, value: i64) {
        self.od.set(index, sub, value);
    }
    /// The object dictionary.
    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }
    /// True when the motor is not driven: not enabled, or enabled/quick-stopped at zero speed and in quick stop,
    /// fault or disabled.
    pub fn is_stopped(&self) -> bool {
        !self.powered || (self.state != State402::OperationEnabled && self.vel.abs() < 1e-9)
    }

    fn emit(&mut self, f: Frame) {
        if self.powered {
            self.outbox.push_back(f);
        }
    }

    fn rpm_to_inc_s(&self, rpm: i64) -> f64 {
        rpm as f64 / 60.0 * f64::from(self.cfg.inc_per_rev)
    }

    /// Power cycle / reset node: all objects back to defaults, boot-up after the boot delay.
    pub fn reset_node(&mut self, now: Duration) {
        self.od.reset_range(0x1000..=0xFFFF);
        self.reset_comm(now);
        self.state = State402::NotReadyToSwitchOn;
        self.vel = 0.0;
        self.demand = self.actual;
        self.target = self.actual;
        self.moving = false;
        self.homing = Homing::Idle;
        self.last_cw = 0;
        self.update_od();
    }

    fn reset_comm(&mut self, now: Duration) {
        self.od.reset_range(0x1000..=0x1FFF);
        self.nmt = NmtState::BootUp;
        self.boot_at = Some(now + self.cfg.boot_delay);
        self.sdo.reset();
        self.master_seen = None;
        self.hb_fault_raised = false;
        self.rpdo_pending = [None; 4];
        self.tpdo_last = [None; 4];
        self.tpdo_sync = [0; 4];
    }

    /// Raises an error: EMCY, error code, fault reaction.
    pub fn raise_fault(&mut self, code: u16) {
        self.od.set(ERROR_CODE, 0, i64::from(code));
        self.od.set(
            ERROR_REGISTER,
            0,
            0x01 | if code >> 12 == 8 { 0x10 } else { 0 },
        );
        self.od.set(0x1003, 1, i64::from(code));
        let reg = self.od.value(ERROR_REGISTER, 0) as u8;
        if self.nmt != NmtState::Stopped && self.nmt != NmtState::BootUp {
            self.emit(Emcy::frame(self.cfg.node, code, reg, [0; 5]));
        }
        if !self.state.is_fault() {
            self.state = State402::FaultReactionActive;
            self.moving = false;
        }
    }

    /// Handles a frame from the bus at `now`.
    pub fn on_frame(&mut self, now: Duration, f: &Frame) {
        self.now = now;
        if !self.powered || self.boot_at.is_some() {
            if let Some((cmd, node)) = decode_nmt(f)
                && self.powered
                && (node == 0 || node == self.cfg.node)
            {
                match cmd {
                    NmtCommand::ResetNode => self.reset_node(now),
                    NmtCommand::ResetCommunication => self.reset_comm(now),
                    _ => {}
                }
            }
            return;
        }
        let node = self.cfg.node;
        if let Some((cmd, n)) = decode_nmt(f) {
            if n == 0 || n == node {
                match cmd {
                    NmtCommand::Start => self.nmt = NmtState::Operational,
                    NmtCommand::Stop => self.nmt = NmtState::Stopped,
                    NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
                    NmtCommand::ResetNode => self.reset_node(now),
                    NmtCommand::ResetCommunication => self.reset_comm(now),
                }
            }
            return;
        }
        if let Some((n, _)) = decode_heartbeat(f) {
            let c = self.od.value(CONSUMER_HEARTBEAT, 1);
            if c & 0xFFFF != 0 && ((c >> 16) & 0x7F) as u8 == n {
                self.master_seen = Some(now);
                self.hb_fault_raised = false;
            }
            return;
        }
        if self.nmt == NmtState::Stopped {
            return;
        }
        if f.id() == cob::SDO_RX + u16::from(node) {
            if self.sdo_silent {
                return;
            }
            let mut srv = std::mem::take(&mut self.sdo);
            let resp = srv.on_request(f.data8(), self);
            self.sdo = srv;
            if let Some(r) = resp {
                self.emit(Frame::from_array(cob::SDO_TX + u16::from(node), r, 8));
            }
            return;
        }
        if self.nmt != NmtState::Operational {
            return;
        }
        if is_sync(f) {
            self.on_sync(now);
            return;
        }
        for p in 0..4 {
            let cobv = self.od.value(0x1400 + p as u16, 1);
            if cobv & 0x8000_0000 == 0 && (cobv & 0x7FF) as u16 == f.id() {
                let tt = self.od.value(0x1400 + p as u16, 2);
                if tt <= 240 {
                    self.rpdo_pending[p] = Some(*f);
                } else {
                    self.apply_rpdo(p, f);
                }
            }
        }
    }

    fn mapping(&self, base: u16, p: usize) -> ([MapEntry; 8], usize, usize) {
        let mut e = [MapEntry::default(); 8];
        let k = (self.od.value(base + p as u16, 0) as usize).min(8);
        let mut bytes = 0;
        for (i, slot) in e.iter_mut().enumerate().take(k) {
            *slot = MapEntry::from_raw(self.od.value(base + p as u16, i as u8 + 1) as u32);
            bytes += usize::from(slot.bits / 8);
        }
        (e, k, bytes)
    }

    fn apply_rpdo(&mut self, p: usize, f: &Frame) {
        let (map, k, bytes) = self.mapping(0x1600, p);
        if f.len() < bytes {
            self.raise_fault(0x8210);
            return;
        }
        let d = f.data8();
        let mut off = 0;
        // The whole PDO is written first, the controlword acts last (the target travels with it).
        self.defer_cw = true;
        for e in &map[..k] {
            let n = usize::from(e.bits / 8);
            let mut b = [0u8; 4];
            b[..n].copy_from_slice(&d[off..off + n]);
            off += n;
            let _ = self.write_object(e.index, e.sub, &b[..n]);
        }
        self.defer_cw = false;
        if let Some(cw) = self.deferred_cw.take() {
            self.on_controlword(cw);
            self.update_od();
        }
    }

    fn on_sync(&mut self, now: Duration) {
        // CSP needs 0x60C2 (interpolation period, ms with index -3) equal to the SYNC period: flag a mismatch
        // with the warning bit, as the drive would follow badly.
        if let Some(last) = self.last_sync {
            let interval_ms = now.saturating_sub(last).as_secs_f64() * 1e3;
            let ip = self.od.value(INTERPOLATION_PERIOD, 1) as f64
                * 10f64.powi(self.od.value(INTERPOLATION_PERIOD, 2) as i32 + 3);
            self.csp_period_mismatch = self.od.value(MODES_DISPLAY, 0) == 8
                && (ip <= 0.0 || (interval_ms - ip).abs() > 0.5 * ip);
        }
        self.last_sync = Some(now);
        // Sample and send synchronous TPDOs first (feedback from before this cycle's commands).
        for p in 0..4 {
            let cobv = self.od.value(0x1800 + p as u16, 1);
            let tt = self.od.value(0x1800 + p as u16, 2);
            if cobv & 0x8000_0000 != 0 || !(1..=240).contains(&tt) {
                continue;
            }
            self.tpdo_sync[p] += 1;
            if i64::from(self.tpdo_sync[p]) >= tt {
                self.tpdo_sync[p] = 0;
                let f = self.pack_tpdo(p, (cobv & 0x7FF) as u16);
                self.emit(f);
            }
        }
        for p in 0..4 {
            if let Some(f) = self.rpdo_pending[p].take() {
                self.apply_rpdo(p, &f);
            }
        }
    }

    fn pack_tpdo(&self, p: usize, id: u16) -> Frame {
        let (map, k, _) = self.mapping(0x1A00, p);
        let mut d = [0u8; 8];
        let mut off = 0;
        for e in &map[..k] {
            let n = usize::from(e.bits / 8);
            let v = self.od.value(e.index, e.sub);
            d[off..off + n].copy_from_slice(&v.to_le_bytes()[..n]);
            off += n;
        }
        Frame::from_array(id, d, off as u8)
    }

    /// Writes an object from SDO or RPDO, with the drive's semantic checks.
    fn write_object(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let v = self.od.check_write(index, sub, data)?;
        match index {
            0x1400..=0x1403 | 0x1800..=0x1803 => {
                let p = usize::from(index & 3);
                let tpdo = index >= 0x1800;
                let base = if tpdo { cob::TPDO[p] } else { cob::RPDO[p] };
                let own = u32::from(base) + u32::from(self.cfg.node);
                let cur = self.od.value(index, 1);
                if sub == 1 {
                    let new_valid = v & 0x8000_0000 == 0;
                    if (v & 0x1FFF_FFFF) as u32 != own {
                        return Err(ABORT_RANGE);
                    }
                    if new_valid && cur & 0x8000_0000 == 0 && (cur & 0x7FF) != (v & 0x7FF) {
                        return Err(ABORT_RANGE);
                    }
                    if new_valid {
                        let (_, _, bytes) = self.mapping(if tpdo { 0x1A00 } else { 0x1600 }, p);
                        if bytes > 8 {
                            return Err(ABORT_PDO_LENGTH);
                        }
                    }
                } else if sub == 2 && !(v <= 240 || v >= 254) {
                    return Err(ABORT_RANGE);
                }
            }
            0x1600..=0x1603 | 0x1A00..=0x1A03 => {
                let tpdo = index >= 0x1A00;
                let comm = index - 0x200;
                if self.od.value(comm, 1) & 0x8000_0000 == 0 {
                    return Err(ABORT_UNSUPPORTED_ACCESS);
                }
                if sub == 0 {
                    let mut bits = 0;
                    for s in 1..=v as u8 {
                        let e = MapEntry::from_raw(self.od.value(index, s) as u32);
                        self.check_mappable(e, tpdo)?;
                        bits += u32::from(e.bits);
                    }
                    if bits > 64 {
                        return Err(ABORT_PDO_LENGTH);
                    }
                } else {
                    if self.od.value(index, 0) != 0 {
                        return Err(ABORT_UNSUPPORTED_ACCESS);
                    }
                    if v != 0 {
                        self.check_mappable(MapEntry::from_raw(v as u32), tpdo)?;
                    }
                }
            }
            0x1003 if v != 0 => return Err(ABORT_RANGE),
            0x1003 => {
                for s in 1..=5 {
                    self.od.set(0x1003, s, 0);
                }
            }
            0x1010 if v != 0x6576_6173 => return Err(ABORT_CANNOT_STORE),
            MODES_OF_OPERATION if ![1, 3, 6, 8, 9, 10].contains(&v) => return Err(ABORT_RANGE),
            _ => {}
        }
        self.od.store(index, sub, v, data);
        match index {
            CONTROLWORD if self.defer_cw => self.deferred_cw = Some(v as u16),
            CONTROLWORD => self.on_controlword(v as u16),
            MODES_OF_OPERATION => {
                self.od.set(MODES_DISPLAY, 0, v);
                self.homing = Homing::Idle;
                self.target = self.demand;
                self.csp_target = self.demand;
            }
            TARGET_POSITION if self.od.value(MODES_DISPLAY, 0) == 8 => {
                self.csp_target = v as f64;
            }
            _ => {}
        }
        self.update_od();
        Ok(())
    }

    fn check_mappable(&self, e: MapEntry, tpdo: bool) -> Result<(), u32> {
        let Some(obj) = self.od.get(e.index, e.sub) else {
            return Err(ABORT_NOT_MAPPABLE);
        };
        let writable = matches!(obj.access, Access::Rw | Access::Wo);
        if !obj.pdo
            || (!tpdo && !writable)
            || obj.ty.size().map(|s| s * 8) != Some(usize::from(e.bits))
        {
            return Err(ABORT_NOT_MAPPABLE);
        }
        Ok(())
    }

    fn limits(&self) -> Option<(f64, f64)> {
        let lo = self.od.value(SOFTWARE_LIMIT, 1);
        let hi = self.od.value(SOFTWARE_LIMIT, 2);
        (lo < hi).then_some((lo as f64, hi as f64))
    }

    fn clamp_limits(&mut self, x: f64) -> f64 {
        match self.limits() {
            Some((lo, hi)) if x < lo || x > hi => {
                self.limit_active = true;
                x.clamp(lo, hi)
            }
            _ => x,
        }
    }

    fn on_controlword(&mut self, cw: u16) {
        use State402::*;
        let rising = |bit: u16| cw & bit != 0 && self.last_cw & bit == 0;
        let fault_edge = rising(CW_FAULT_RESET);
        let new_sp = rising(CW_NEW_SETPOINT);
        let sp_fall = cw & CW_NEW_SETPOINT == 0 && self.last_cw & CW_NEW_SETPOINT != 0;
        self.last_cw = cw;
        let before = self.state;
        if self.state == Fault {
            if fault_edge {
                self.state = SwitchOnDisabled;
                self.od.set(ERROR_CODE, 0, 0);
                self.od.set(ERROR_REGISTER, 0, 0);
                self.emit(Emcy::frame(self.cfg.node, 0, 0, [0; 5]));
            }
            return;
        }
        if matches!(self.state, FaultReactionActive | NotReadyToSwitchOn) {
            return;
        }
        let disable_voltage = cw & 0x0002 == 0;
        let quick_stop = !disable_voltage && cw & 0x0004 == 0;
        let shutdown = cw & 0x0087 == 0x0006;
        let switch_on = cw & 0x008F == 0x0007;
        let enable = cw & 0x008F == 0x000F;
        self.state = match self.state {
            _ if disable_voltage => SwitchOnDisabled,
            OperationEnabled if quick_stop => QuickStopActive,
            QuickStopActive if enable => OperationEnabled,
            QuickStopActive => QuickStopActive,
            _ if quick_stop => SwitchOnDisabled,
            SwitchOnDisabled if shutdown => ReadyToSwitchOn,
            ReadyToSwitchOn if switch_on => SwitchedOn,
            ReadyToSwitchOn | SwitchedOn if enable => OperationEnabled,
            SwitchedOn | OperationEnabled if shutdown => ReadyToSwitchOn,
            OperationEnabled if switch_on => SwitchedOn,
            s => s,
        };
        if self.state == OperationEnabled && before != OperationEnabled && before != QuickStopActive
        {
            self.demand = self.actual;
            self.target = self.actual;
            self.csp_target = self.actual;
            self.vel = 0.0;
            self.moving = false;
            self.ack = false;
        }
        if self.state != OperationEnabled {
            self.ack = false;
            return;
        }
        let mode = self.od.value(MODES_DISPLAY, 0);
        if mode == 1 {
            if new_sp && !self.ack {
                let mut t = self.od.value(TARGET_POSITION, 0) as f64;
                if cw & CW_RELATIVE != 0 {
                    t += self.target;
                }
                self.limit_active = false;
                let t = self.clamp_limits(t);
                if cw & CW_CHANGE_IMMEDIATELY != 0 || !self.moving {
                    self.target = t;
                    self.queued = None;
                    self.moving = true;
                } else {
                    self.queued = Some(t);
                }
                self.ack = true;
            } else if sp_fall {
                self.ack = false;
            }
        } else if mode == 6 {
            if new_sp {
                let method = self.od.value(HOMING_METHOD, 0);
                self.homing = match method {
                    35 | 37 => {
                        self.set_home();
                        Homing::Attained
                    }
                    -3 => Homing::Running { dir: 1.0 },
                    -4..=34 => Homing::Running { dir: -1.0 },
                    _ => Homing::Error,
                };
            }
            if cw & CW_NEW_SETPOINT == 0 && matches!(self.homing, Homing::Running { .. }) {
                self.homing = Homing::Idle;
                self.vel = 0.0;
            }
        }
    }

    fn set_home(&mut self) {
        let h = self.od.value(HOME_POSITION, 0) as f64;
        self.actual = h;
        self.demand = h;
        self.target = h;
        self.csp_target = h;
        self.vel = 0.0;
    }

    /// Advances the drive by `dt` ending at `now`: boot, heartbeats, motion, faults.
    pub fn tick(&mut self, now: Duration, dt: Duration) {
        self.now = now;
        if !self.powered {
            return;
        }
        if let Some(t) = self.boot_at {
            if now < t {
                return;
            }
            self.boot_at = None;
            self.nmt = NmtState::PreOperational;
            if self.state == State402::NotReadyToSwitchOn {
                self.state = State402::SwitchOnDisabled;
            }
            self.emit(heartbeat_frame(self.cfg.node, NmtState::BootUp));
            self.hb_next = now;
            self.update_od();
        }
        // Heartbeat producer.
        let period = self.od.value(PRODUCER_HEARTBEAT, 0) as u64;
        if period > 0 {
            if now >= self.hb_next {
                let f = heartbeat_frame(self.cfg.node, self.nmt);
                self.emit(f);
                self.hb_next = now + Duration::from_millis(period);
            }
        } else {
            self.hb_next = now;
        }
        // Heartbeat consumer: after the first beat of the watched node.
        let c = self.od.value(CONSUMER_HEARTBEAT, 1);
        let timeout = Duration::from_millis((c & 0xFFFF) as u64);
        if let Some(seen) = self.master_seen
            && !timeout.is_zero()
            && !self.hb_fault_raised
            && now.saturating_sub(seen) > timeout
        {
            self.hb_fault_raised = true;
            self.raise_fault(0x8130);
        }
        self.motion(dt.as_secs_f64());
        // Change-of-state TPDOs (254/255) with inhibit time.
        if self.nmt == NmtState::Operational {
            for p in 0..4 {
                let cobv = self.od.value(0x1800 + p as u16, 1);
                let tt = self.od.value(0x1800 + p as u16, 2);
                if cobv & 0x8000_0000 != 0 || tt < 254 {
                    continue;
                }
                let f = self.pack_tpdo(p, (cobv & 0x7FF) as u16);
                let inhibit =
                    Duration::from_micros(100 * self.od.value(0x1800 + p as u16, 3) as u64);
                if self.tpdo_last[p] != Some(f)
                    && now.saturating_sub(self.tpdo_last_time[p]) >= inhibit
                {
                    self.tpdo_last[p] = Some(f);
                    self.tpdo_last_time[p] = now;
                    self.emit(f);
                }
            }
        }
    }

    fn motion(&mut self, dt: f64) {
        use State402::*;
        let qs_dec = self.rpm_to_inc_s(self.od.value(QUICK_STOP_DECELERATION, 0));
        match self.state {
            OperationEnabled => {
                let mode = self.od.value(MODES_DISPLAY, 0);
                let halt = self.last_cw & CW_HALT != 0;
                if mode == 1 {
                    let vmax = self.rpm_to_inc_s(
                        self.od
                            .value(PROFILE_VELOCITY, 0)
                            .min(self.od.value(MAX_PROFILE_VELOCITY, 0)),
                    );
                    let acc = self.rpm_to_inc_s(self.od.value(PROFILE_ACCELERATION, 0));
                    let dec = self.rpm_to_inc_s(self.od.value(PROFILE_DECELERATION, 0));
                    if halt {
                        self.brake(dec, dt);
                    } else if self.moving {
                        self.profile_step(vmax, acc, dec, dt);
                    }
                } else if mode == 8 {
                    let t = self.clamp_limits(self.csp_target);
                    self.vel = (t - self.demand) / dt.max(1e-6);
                    self.demand = t;
                    if (t - self.demand).abs() < 0.5 {
                        self.vel = 0.0;
                    }
                } else if mode == 6
                    && let Homing::Running { dir } = self.homing
                {
                    let speed = self.rpm_to_inc_s(self.od.value(HOMING_SPEEDS, 1));
                    self.vel = dir * speed;
                    self.demand += self.vel * dt;
                    let (lo, hi) = self.cfg.hard_stops_inc;
                    if self.demand <= f64::from(lo) || self.demand >= f64::from(hi) {
                        self.set_home();
                        self.homing = Homing::Attained;
                    }
                }
            }
            QuickStopActive | FaultReactionActive => {
                self.brake(qs_dec, dt);
                if self.state == FaultReactionActive && self.vel == 0.0 {
                    self.state = Fault;
                }
            }
            _ => {
                self.vel = 0.0;
                self.demand = self.actual;
            }
        }
        if !self.stalled {
            let k = (dt / self.cfg.lag.as_secs_f64().max(1e-6)).min(1.0);
            self.actual += (self.demand - self.actual) * k;
            if (self.demand - self.actual).abs() < 0.01 {
                self.actual = self.demand;
            }
        }
        let fe = self.demand - self.actual;
        let window = self.od.value(FOLLOWING_ERROR_WINDOW, 0) as f64;
        if matches!(self.state, OperationEnabled | QuickStopActive) && fe.abs() > window {
            self.raise_fault(0x8611);
        }
        if self.state == Fault {
            // Motor off: the axis rests where it is.
            self.demand = self.actual;
            self.vel = 0.0;
        }
        self.update_od();
    }

    fn brake(&mut self, dec: f64, dt: f64) {
        let dv = dec * dt;
        if self.vel.abs() <= dv {
            self.vel = 0.0;
        } else {
            self.vel -= dv * self.vel.signum();
        }
        self.demand += self.vel * dt;
        self.target = self.demand;
        self.moving = false;
    }

    fn profile_step(&mut self, vmax: f64, acc: f64, dec: f64, dt: f64) {
        let dist = self.target - self.demand;
        let dir = if dist >= 0.0 { 1.0 } else { -1.0 };
        let v = self.vel;
        if dist.abs() <= 0.5 && v.abs() <= dec * dt * 1.5 {
            self.demand = self.target;
            self.vel = 0.0;
            if let Some(q) = self.queued.take() {
                self.target = q;
            } else {
                self.moving = false;
            }
            return;
        }
        let stop = v * v / (2.0 * dec);
        let nv = if v * dir < 0.0 {
            v + dir * dec * dt
        } else if stop >= dist.abs() - v.abs() * dt {
            let nv = v - dir * dec * dt;
            if nv * dir < 0.0 { 0.0 } else { nv }
        } else {
            (v + dir * acc * dt).clamp(-vmax, vmax)
        };
        let mut nv = nv.clamp(-vmax.max(1.0), vmax.max(1.0));
        let mut step = nv * dt;
        if (step > 0.0 && self.demand + step > self.target && dir > 0.0)
            || (step < 0.0 && self.demand + step < self.target && dir < 0.0)
        {
            step = self.target - self.demand;
            nv = step / dt;
        }
        if nv == 0.0 && dist.abs() > 0.5 {
            // Creep so that a short profile always completes.
            step = dir * (acc * dt * dt).max(0.5).min(dist.abs());
        }
        self.vel = nv;
        self.demand += step;
    }

    fn update_od(&mut self) {
        let mut sw = self.state.statusword_bits() | SW_REMOTE;
        if matches!(
            self.state,
            State402::SwitchedOn
                | State402::OperationEnabled
                | State402::QuickStopActive
                | State402::FaultReactionActive
        ) {
            sw |= SW_VOLTAGE_ENABLED;
        }
        let mode = self.od.value(MODES_DISPLAY, 0);
        if self.state == State402::OperationEnabled {
            match mode {
                1 => {
                    if !self.moving {
                        sw |= SW_TARGET_REACHED;
                    }
                    if self.ack {
                        sw |= SW_SETPOINT_ACK;
                    }
                }
                6 => match self.homing {
                    Homing::Attained => sw |= SW_SETPOINT_ACK | SW_TARGET_REACHED,
                    Homing::Error => sw |= SW_FOLLOWING_ERROR,
                    _ => {}
                },
                8 => sw |= SW_SETPOINT_ACK,
                _ => {}
            }
            if self.limit_active {
                sw |= SW_INTERNAL_LIMIT;
            }
        } else if self.vel == 0.0 {
            sw |= SW_TARGET_REACHED;
        }
        if self.csp_period_mismatch {
            sw |= SW_WARNING;
        }
        let fe = self.demand - self.actual;
        self.od.set(STATUSWORD, 0, i64::from(sw));
        self.od.set(POSITION_ACTUAL, 0, self.actual.round() as i64);
        self.od.set(POSITION_DEMAND, 0, self.demand.round() as i64);
        self.od.set(FOLLOWING_ERROR_ACTUAL, 0, fe.round() as i64);
        self.od.set(
            VELOCITY_ACTUAL,
            0,
            (self.vel / f64::from(self.cfg.inc_per_rev) * 60.0).round() as i64,
        );
    }
}

impl SdoTarget for SimDrive {
    fn sdo_read(&mut self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), u32> {
        self.od.read_into(index, sub, out)
    }
    fn sdo_write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let mut tmp = std::mem::take(&mut self.scratch);
        tmp.clear();
        tmp.extend_from_slice(data);
        let r = self.write_object(index, sub, &tmp);
        self.scratch = tmp;
        r
    }
}

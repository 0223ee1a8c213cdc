//! Sans-IO CANopen (CiA 301) and CiA 402 protocol state machines.
//!
//! Every machine is fed `(now, frame)` and returns frames to send and deadlines; none of them does I/O or reads a
//! clock. Times are `Duration`s from the transport's origin.

pub mod cia402;
pub mod emcy;
pub mod heartbeat;
pub mod nmt;
pub mod pdo;
pub mod sdo;
pub mod sync;

/// COB-ID bases of the pre-defined connection set (add the node id).
pub mod cob {
    /// NMT command (master to all).
    pub const NMT: u16 = 0x000;
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// EMCY base (0x080 + node).
    pub const EMCY: u16 = 0x080;
    /// TPDO1..4 bases (drive to master).
    pub const TPDO: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
    /// RPDO1..4 bases (master to drive).
    pub const RPDO: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
    /// SDO response base (server to client).
    pub const SDO_TX: u16 = 0x580;
    /// SDO request base (client to server).
    pub const SDO_RX: u16 = 0x600;
    /// Heartbeat / boot-up base.
    pub const HEARTBEAT: u16 = 0x700;
}

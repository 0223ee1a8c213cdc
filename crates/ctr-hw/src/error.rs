//! The crate's error type.

use std::time::Duration;

/// Every error the hardware layer reports.
///
/// Variants carry the data needed to act on them (node id, object index, abort code, ...).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HwError {
    /// The named SocketCAN interface does not exist (ENODEV): plug in the adapter or fix the name.
    #[error(
        "CAN interface {interface:?} is missing (no such device); check the adapter and `ip link`"
    )]
    InterfaceMissing {
        /// Interface name, e.g. `can0`.
        interface: String,
    },
    /// The running kernel has no CAN support (EAFNOSUPPORT).
    #[error(
        "the kernel has no CAN support (AF_CAN unavailable) while opening {interface:?}; load the `can`/`can_raw` modules"
    )]
    KernelLacksCan {
        /// Interface name, e.g. `can0`.
        interface: String,
    },
    /// The CAN interface exists but is down (ENETDOWN).
    #[error("CAN interface {interface:?} is down; bring it up with `ip link set {interface} up`")]
    InterfaceDown {
        /// Interface name.
        interface: String,
    },
    /// Any other I/O error of a transport.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: &'static str,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The CAN controller reported bus-off.
    #[error("CAN bus off")]
    BusOff,
    /// A frame could not be built (id > 0x7FF or more than 8 data bytes).
    #[error("invalid CAN frame: id 0x{id:X}, {len} data bytes")]
    InvalidFrame {
        /// Requested identifier.
        id: u32,
        /// Requested data length.
        len: usize,
    },
    /// A socketcand peer violated the ASCII protocol.
    #[error("socketcand protocol error: {detail}")]
    Socketcand {
        /// What was wrong.
        detail: String,
    },
    /// An SDO server aborted a transfer (or we aborted it).
    #[error("SDO abort from node {node} on 0x{index:04X}:{sub:02X}: 0x{code:08X} ({name})")]
    SdoAbort {
        /// Node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Raw abort code.
        code: u32,
        /// Name of the abort code.
        name: &'static str,
    },
    /// An SDO transfer did not get an answer in time (we sent abort 0x05040000).
    #[error("SDO timeout on node {node} 0x{index:04X}:{sub:02X} after {timeout:?}")]
    SdoTimeout {
        /// Node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The timeout that elapsed.
        timeout: Duration,
    },
    /// An SDO server answered something that does not fit the transfer.
    #[error("SDO protocol error from node {node} on 0x{index:04X}:{sub:02X}: {detail}")]
    SdoProtocol {
        /// Node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What was wrong.
        detail: &'static str,
    },
    /// An SDO transfer was started while another one is running on the same client.
    #[error("SDO client of node {node} is busy")]
    SdoBusy {
        /// Node id.
        node: u8,
    },
    /// A value read back differs from the value written.
    #[error(
        "read-back mismatch on node {node} 0x{index:04X}:{sub:02X}: wrote {written}, read {read}"
    )]
    ReadBackMismatch {
        /// Node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Value written.
        written: i64,
        /// Value read.
        read: i64,
    },
    /// A wait (boot-up, state change, homing) did not complete in time.
    #[error("timeout after {timeout:?} waiting for {what} (node {node})")]
    Timeout {
        /// Node id (0 = several).
        node: u8,
        /// What was awaited.
        what: &'static str,
        /// How long we waited.
        timeout: Duration,
    },
    /// A node sent a boot-up message (it reset) while we waited for something else from it.
    #[error("node {node} booted up (reset) while waiting for {during}")]
    UnexpectedBootUp {
        /// Node id.
        node: u8,
        /// What was awaited.
        during: &'static str,
    },
    /// A PDO mapping is invalid (too long, too many entries).
    #[error("invalid PDO mapping: {detail}")]
    PdoMapping {
        /// What was wrong.
        detail: &'static str,
    },
    /// A motor command was not a finite number or was out of the configured range.
    #[error("invalid command for axis {axis}: {value} ({reason})")]
    InvalidCommand {
        /// Axis index.
        axis: usize,
        /// The rejected value (SI units).
        value: f64,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// The robot was stopped because of an event on one axis.
    #[error("robot stopped: axis {axis} (node {node}): {cause}")]
    Stopped {
        /// Axis index.
        axis: usize,
        /// Node id.
        node: u8,
        /// Why.
        cause: crate::driver::StopCause,
    },
    /// A drive is in a state that does not allow the requested operation.
    #[error("axis {axis} (node {node}) in state {state:?}: {what}")]
    WrongState {
        /// Axis index.
        axis: usize,
        /// Node id.
        node: u8,
        /// Current CiA 402 state.
        state: crate::canopen::cia402::State402,
        /// What was attempted.
        what: &'static str,
    },
    /// The robot has not been brought up (call `Drives::bring_up` first) or was shut down.
    #[error("the robot is not brought up (call bring_up first)")]
    NotBroughtUp,
    /// A configuration value is invalid.
    #[error("invalid configuration: {field} = {value}: {constraint}")]
    InvalidConfig {
        /// Field path, e.g. `axes[2].gear_ratio`.
        field: String,
        /// The offending value.
        value: String,
        /// The allowed range or rule.
        constraint: &'static str,
    },
    /// A configuration file could not be parsed.
    #[error("{file}: {message}")]
    ConfigParse {
        /// File name (or `<string>`).
        file: String,
        /// Parser message, with line and field.
        message: String,
    },
    /// The tip datagram layer ([`crate::udp`], the `ctr-ctrp` crate) failed: its message unchanged.
    #[error(transparent)]
    Ctrp(#[from] ctr_ctrp::CtrpError),
}

impl HwError {
    /// Wraps an I/O error with a context.
    pub fn io(context: &'static str, source: std::io::Error) -> Self {
        HwError::Io { context, source }
    }
}

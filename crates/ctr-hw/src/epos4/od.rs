//! EPOS4 object dictionary indices used by the driver and the simulator (from the reference notes, not the EDS file).

/// Device type (u32, ro).
pub const DEVICE_TYPE: u16 = 0x1000;
/// Error register (u8, ro).
pub const ERROR_REGISTER: u16 = 0x1001;
/// COB-ID SYNC (u32, const 0x80).
pub const COB_ID_SYNC: u16 = 0x1005;
/// Manufacturer device name (VISIBLE_STRING, needs segmented upload).
pub const DEVICE_NAME: u16 = 0x1008;
/// Consumer heartbeat time (array of u32 `(node << 16) | ms`).
pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
/// Producer heartbeat time (u16 ms).
pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
/// Identity object (sub1 vendor id, sub2 product code, sub3 revision, sub4 serial).
pub const IDENTITY: u16 = 0x1018;
/// Program data (DOMAIN; segmented download/upload).
pub const PROGRAM_DATA: u16 = 0x1F50;
/// Main sensor resolution (0x3000:05, u32 inc per motor revolution).
pub const SENSOR_CONFIG: u16 = 0x3000;
/// Home position (i32 inc), EPOS4's replacement of 0x607C.
pub const HOME_POSITION: u16 = 0x30B0;
/// Abort connection option code (i16).
pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
/// Error code (u16, ro).
pub const ERROR_CODE: u16 = 0x603F;
/// Controlword (u16).
pub const CONTROLWORD: u16 = 0x6040;
/// Statusword (u16, ro).
pub const STATUSWORD: u16 = 0x6041;
/// Quick stop option code (i16, default 6).
pub const QUICK_STOP_OPTION: u16 = 0x605A;
/// Modes of operation (i8).
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// Modes of operation display (i8, ro).
pub const MODES_DISPLAY: u16 = 0x6061;
/// Position demand value (i32 inc, ro).
pub const POSITION_DEMAND: u16 = 0x6062;
/// Position actual value (i32 inc, ro).
pub const POSITION_ACTUAL: u16 = 0x6064;
/// Following error window (u32 inc).
pub const FOLLOWING_ERROR_WINDOW: u16 = 0x6065;
/// Position window (u32 inc).
pub const POSITION_WINDOW: u16 = 0x6067;
/// Velocity actual value (i32 rpm).
pub const VELOCITY_ACTUAL: u16 = 0x606C;
/// Target position (i32 inc).
pub const TARGET_POSITION: u16 = 0x607A;
/// Software position limit (sub1 min, sub2 max, i32 inc).
pub const SOFTWARE_LIMIT: u16 = 0x607D;
/// Max profile velocity (u32 rpm).
pub const MAX_PROFILE_VELOCITY: u16 = 0x607F;
/// Profile velocity (u32 rpm).
pub const PROFILE_VELOCITY: u16 = 0x6081;
/// Profile acceleration (u32 rpm/s).
pub const PROFILE_ACCELERATION: u16 = 0x6083;
/// Profile deceleration (u32 rpm/s).
pub const PROFILE_DECELERATION: u16 = 0x6084;
/// Quick stop deceleration (u32 rpm/s).
pub const QUICK_STOP_DECELERATION: u16 = 0x6085;
/// Homing method (i8).
pub const HOMING_METHOD: u16 = 0x6098;
/// Homing speeds (sub1 switch search, sub2 zero search; u32 rpm).
pub const HOMING_SPEEDS: u16 = 0x6099;
/// Homing acceleration (u32 rpm/s).
pub const HOMING_ACCELERATION: u16 = 0x609A;
/// Interpolation time period (sub1 value u8 0..=100, sub2 index i8, -3 = ms).
pub const INTERPOLATION_PERIOD: u16 = 0x60C2;
/// Following error actual value (i32 inc, ro).
pub const FOLLOWING_ERROR_ACTUAL: u16 = 0x60F4;
/// Supported drive modes (u32, ro).
pub const SUPPORTED_MODES: u16 = 0x6502;

/// Modes of operation values (0x6060). With the `clap` feature, a clap `ValueEnum` of the two
/// modes a run may choose (`ppm`, `csp`; homing is entered by the driver only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum OperationMode {
    /// Profile position (1): one target per sample through the new-set-point handshake; the
    /// drive plans the ramp.
    Ppm,
    /// Homing mode (6).
    #[cfg_attr(feature = "clap", value(skip))]
    Hmm,
    /// Cyclic synchronous position (8): the host ramps each sample's target over its SYNC
    /// periods.
    Csp,
}

impl OperationMode {
    /// The value of 0x6060.
    pub const fn code(self) -> i8 {
        match self {
            OperationMode::Ppm => 1,
            OperationMode::Hmm => 6,
            OperationMode::Csp => 8,
        }
    }
}

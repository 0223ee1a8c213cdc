//! SDO client (CiA 301): expedited and segmented upload/download, aborts decoded to names, timeouts with abort.
//!
//! The client is sans-IO: start a transfer with [`SdoClient::upload`] or [`SdoClient::download`] (which return the
//! first request frame), then feed every received frame to [`SdoClient::on_frame`] and call [`SdoClient::poll`] with
//! the time; both return an [`SdoStep`]. Expedited transfers reuse an internal buffer and do not allocate once warm;
//! segmented transfers grow it as needed.

use super::cob;
use crate::error::HwError;
use crate::frame::Frame;
use std::time::Duration;

/// Abort code: toggle bit not alternated.
pub const ABORT_TOGGLE: u32 = 0x0503_0000;
/// Abort code: SDO protocol timed out.
pub const ABORT_TIMEOUT: u32 = 0x0504_0000;
/// Abort code: client/server command specifier not valid or unknown.
pub const ABORT_BAD_COMMAND: u32 = 0x0504_0001;
/// Abort code: unsupported access to an object.
pub const ABORT_UNSUPPORTED_ACCESS: u32 = 0x0601_0000;
/// Abort code: attempt to read a write-only object.
pub const ABORT_WRITE_ONLY: u32 = 0x0601_0001;
/// Abort code: attempt to write a read-only object.
pub const ABORT_READ_ONLY: u32 = 0x0601_0002;
/// Abort code: object does not exist in the object dictionary.
pub const ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// Abort code: object cannot be mapped to the PDO.
pub const ABORT_NOT_MAPPABLE: u32 = 0x0604_0041;
/// Abort code: number and length of objects to be mapped would exceed PDO length.
pub const ABORT_PDO_LENGTH: u32 = 0x0604_0042;
/// Abort code: general parameter incompatibility.
pub const ABORT_PARAM_INCOMPATIBLE: u32 = 0x0604_0043;
/// Abort code: data type does not match, length of service parameter does not match.
pub const ABORT_TYPE_LENGTH: u32 = 0x0607_0010;
/// Abort code: data type does not match, length of service parameter too high.
pub const ABORT_LENGTH_HIGH: u32 = 0x0607_0012;
/// Abort code: data type does not match, length of service parameter too low.
pub const ABORT_LENGTH_LOW: u32 = 0x0607_0013;
/// Abort code: sub-index does not exist.
pub const ABORT_NO_SUB: u32 = 0x0609_0011;
/// Abort code: value range of parameter exceeded.
pub const ABORT_RANGE: u32 = 0x0609_0030;
/// Abort code: value of parameter written too high.
pub const ABORT_TOO_HIGH: u32 = 0x0609_0031;
/// Abort code: value of parameter written too low.
pub const ABORT_TOO_LOW: u32 = 0x0609_0032;
/// Abort code: general error.
pub const ABORT_GENERAL: u32 = 0x0800_0000;
/// Abort code: data cannot be transferred or stored.
pub const ABORT_CANNOT_STORE: u32 = 0x0800_0020;
/// Abort code: data cannot be transferred because of the present device state.
pub const ABORT_DEVICE_STATE: u32 = 0x0800_0022;

/// The name of an SDO abort code (CiA 301 and EPOS4-specific codes); `"unknown abort code"` otherwise.
pub fn abort_name(code: u32) -> &'static str {
    match code {
        0x0503_0000 => "toggle bit not alternated",
        0x0504_0000 => "SDO protocol timed out",
        0x0504_0001 => "command specifier not valid or unknown",
        0x0504_0002 => "invalid block size",
        0x0504_0003 => "invalid sequence number",
        0x0504_0004 => "CRC error",
        0x0504_0005 => "out of memory",
        0x0601_0000 => "unsupported access to an object",
        0x0601_0001 => "attempt to read a write-only object",
        0x0601_0002 => "attempt to write a read-only object",
        0x0602_0000 => "object does not exist in the object dictionary",
        0x0604_0041 => "object cannot be mapped to the PDO",
        0x0604_0042 => "number and length of mapped objects would exceed PDO length",
        0x0604_0043 => "general parameter incompatibility",
        0x0604_0047 => "general internal incompatibility in the device",
        0x0606_0000 => "access failed due to a hardware error",
        0x0607_0010 => "data type does not match, length of service parameter does not match",
        0x0607_0012 => "data type does not match, length of service parameter too high",
        0x0607_0013 => "data type does not match, length of service parameter too low",
        0x0609_0011 => "sub-index does not exist",
        0x0609_0030 => "value range of parameter exceeded",
        0x0609_0031 => "value of parameter written too high",
        0x0609_0032 => "value of parameter written too low",
        0x0609_0036 => "maximum value is less than minimum value",
        0x0800_0000 => "general error",
        0x0800_0020 => "data cannot be transferred or stored",
        0x0800_0021 => "data cannot be transferred or stored because of local control",
        0x0800_0022 => "data cannot be transferred or stored because of the present device state",
        0x0800_0023 => {
            "object dictionary dynamic generation failed or no object dictionary present"
        }
        0x0800_0024 => "no data available",
        0x0F00_FFBE => "EPOS4: password incorrect",
        0x0F00_FFBF => "EPOS4: illegal command",
        0x0F00_FFC0 => "EPOS4: wrong NMT state",
        _ => "unknown abort code",
    }
}

/// Encodes an abort frame on COB-ID `cob_id`: `80 idx sub code32`.
pub fn abort_frame(cob_id: u16, index: u16, sub: u8, code: u32) -> Frame {
    let i = index.to_le_bytes();
    let c = code.to_le_bytes();
    Frame::from_array(cob_id, [0x80, i[0], i[1], sub, c[0], c[1], c[2], c[3]], 8)
}

/// Encodes an expedited upload (read) request: `40 idx sub 00 00 00 00`.
pub fn upload_request(node: u8, index: u16, sub: u8) -> Frame {
    let i = index.to_le_bytes();
    Frame::from_array(
        cob::SDO_RX + u16::from(node),
        [0x40, i[0], i[1], sub, 0, 0, 0, 0],
        8,
    )
}

/// Encodes an expedited download (write) request of 1..=4 bytes; `None` for other lengths.
pub fn expedited_download_request(node: u8, index: u16, sub: u8, data: &[u8]) -> Option<Frame> {
    if data.is_empty() || data.len() > 4 {
        return None;
    }
    let i = index.to_le_bytes();
    let mut d = [0u8; 8];
    d[0] = 0x23 | (((4 - data.len()) as u8) << 2);
    d[1] = i[0];
    d[2] = i[1];
    d[3] = sub;
    d[4..4 + data.len()].copy_from_slice(data);
    Some(Frame::from_array(cob::SDO_RX + u16::from(node), d, 8))
}

/// Result of feeding the client.
#[derive(Debug)]
pub enum SdoStep {
    /// Nothing to do (frame not for this client, or no deadline passed).
    Idle,
    /// Send this frame; the transfer continues.
    Send(Frame),
    /// The transfer completed; for an upload, read the data with [`SdoClient::data`].
    Done,
    /// The transfer failed; send `abort` if present.
    Failed {
        /// Why.
        error: HwError,
        /// Abort frame to send to the server, if the client aborts.
        abort: Option<Frame>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    UploadInit,
    UploadSeg,
    DownloadInit { expedited: bool },
    DownloadSeg { last: bool },
}

/// One SDO client talking to the server of one node (one transfer at a time).
#[derive(Debug)]
pub struct SdoClient {
    node: u8,
    timeout: Duration,
    phase: Phase,
    deadline: Duration,
    index: u16,
    sub: u8,
    toggle: bool,
    buf: Vec<u8>,
    offset: usize,
    size: Option<usize>,
}

impl SdoClient {
    /// A client for `node` with a per-response `timeout` (100-500 ms is typical).
    pub fn new(node: u8, timeout: Duration) -> Self {
        SdoClient {
            node,
            timeout,
            phase: Phase::Idle,
            deadline: Duration::ZERO,
            index: 0,
            sub: 0,
            toggle: false,
            buf: Vec::with_capacity(64),
            offset: 0,
            size: None,
        }
    }

    /// The node id.
    pub fn node(&self) -> u8 {
        self.node
    }

    /// True while a transfer runs.
    pub fn busy(&self) -> bool {
        self.phase != Phase::Idle
    }

    /// The deadline of the running transfer.
    pub fn deadline(&self) -> Option<Duration> {
        self.busy().then_some(self.deadline)
    }

    /// Data of the last completed upload.
    pub fn data(&self) -> &[u8] {
        &self.buf
    }

    fn tx(&self) -> u16 {
        cob::SDO_RX + u16::from(self.node)
    }

    fn rx(&self) -> u16 {
        cob::SDO_TX + u16::from(self.node)
    }

    /// Starts reading `index:sub`; returns the request frame. Errors with [`HwError::SdoBusy`].
    pub fn upload(&mut self, now: Duration, index: u16, sub: u8) -> Result<Frame, HwError> {
        self.start(now, index, sub)?;
        self.buf.clear();
        self.phase = Phase::UploadInit;
        Ok(upload_request(self.node, index, sub))
    }

    /// Starts writing `data` to `index:sub` (expedited for 1..=4 bytes, segmented otherwise); returns the first
    /// frame. Errors with [`HwError::SdoBusy`].
    pub fn download(
        &mut self,
        now: Duration,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<Frame, HwError> {
        self.start(now, index, sub)?;
        self.buf.clear();
        self.buf.extend_from_slice(data);
        if let Some(f) = expedited_download_request(self.node, index, sub, data) {
            self.phase = Phase::DownloadInit { expedited: true };
            return Ok(f);
        }
        self.phase = Phase::DownloadInit { expedited: false };
        let i = index.to_le_bytes();
        let s = (data.len() as u32).to_le_bytes();
        Ok(Frame::from_array(
            self.tx(),
            [0x21, i[0], i[1], sub, s[0], s[1], s[2], s[3]],
            8,
        ))
    }

    fn start(&mut self, now: Duration, index: u16, sub: u8) -> Result<(), HwError> {
        if self.busy() {
            return Err(HwError::SdoBusy { node: self.node });
        }
        self.index = index;
        self.sub = sub;
        self.toggle = false;
        self.offset = 0;
        self.size = None;
        self.deadline = now + self.timeout;
        Ok(())
    }

    /// Cancels the running transfer; returns the abort frame to send (code `code`), if one was running.
    pub fn cancel(&mut self, code: u32) -> Option<Frame> {
        if !self.busy() {
            return None;
        }
        self.phase = Phase::Idle;
        Some(abort_frame(self.tx(), self.index, self.sub, code))
    }

    /// Checks the timeout at `now`: on expiry the transfer fails and an abort 0x05040000 must be sent.
    pub fn poll(&mut self, now: Duration) -> SdoStep {
        if self.busy() && now >= self.deadline {
            let abort = self.cancel(ABORT_TIMEOUT);
            return SdoStep::Failed {
                error: HwError::SdoTimeout {
                    node: self.node,
                    index: self.index,
                    sub: self.sub,
                    timeout: self.timeout,
                },
                abort,
            };
        }
        SdoStep::Idle
    }

    fn fail_protocol(&mut self, code: u32, detail: &'static str) -> SdoStep {
        let abort = self.cancel(code);
        SdoStep::Failed {
            error: HwError::SdoProtocol {
                node: self.node,
                index: self.index,
                sub: self.sub,
                detail,
            },
            abort,
        }
    }

    fn next_download_segment(&mut self) -> Frame {
        let rest = self.buf.len() - self.offset;
        let n = rest.min(7);
        let last = rest <= 7;
        let mut d = [0u8; 8];
        d[0] = (u8::from(self.toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
        d[1..1 + n].copy_from_slice(&self.buf[self.offset..self.offset + n]);
        self.offset += n;
        self.phase = Phase::DownloadSeg { last };
        Frame::from_array(self.tx(), d, 8)
    }

    /// Feeds a received frame (any frame; only this node's SDO responses are used).
    pub fn on_frame(&mut self, now: Duration, frame: &Frame) -> SdoStep {
        if !self.busy() || frame.id() != self.rx() || frame.is_empty() {
            return SdoStep::Idle;
        }
        let d = frame.data8();
        let cs = d[0];
        let idx = u16::from_le_bytes([d[1], d[2]]);
        let sub = d[3];
        if cs == 0x80 {
            let code = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
            self.phase = Phase::Idle;
            return SdoStep::Failed {
                error: HwError::SdoAbort {
                    node: self.node,
                    index: self.index,
                    sub: self.sub,
                    code,
                    name: abort_name(code),
                },
                abort: None,
            };
        }
        self.deadline = now + self.timeout;
        match self.phase {
            Phase::Idle => SdoStep::Idle,
            Phase::UploadInit => {
                if cs & 0xE0 != 0x40 {
                    return self
                        .fail_protocol(ABORT_BAD_COMMAND, "unexpected response to upload request");
                }
                if idx != self.index || sub != self.sub {
                    return self.fail_protocol(ABORT_GENERAL, "response for another object");
                }
                let e = cs & 0x02 != 0;
                let s = cs & 0x01 != 0;
                if e {
                    let n = if s {
                        4 - usize::from((cs >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.buf.clear();
                    self.buf.extend_from_slice(&d[4..4 + n]);
                    self.phase = Phase::Idle;
                    SdoStep::Done
                } else {
                    if s {
                        self.size = Some(u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
                    }
                    self.phase = Phase::UploadSeg;
                    self.toggle = false;
                    SdoStep::Send(Frame::from_array(self.tx(), [0x60, 0, 0, 0, 0, 0, 0, 0], 8))
                }
            }
            Phase::UploadSeg => {
                if cs & 0xE0 != 0x00 {
                    return self
                        .fail_protocol(ABORT_BAD_COMMAND, "unexpected response to upload segment");
                }
                if (cs & 0x10 != 0) != self.toggle {
                    return self.fail_protocol(ABORT_TOGGLE, "toggle bit not alternated");
                }
                let n = 7 - usize::from((cs >> 1) & 0x07);
                let last = cs & 0x01 != 0;
                if let Some(size) = self.size
                    && self.buf.len() + n > size
                {
                    return self
                        .fail_protocol(ABORT_LENGTH_HIGH, "more data than the indicated size");
                }
                if self.buf.len() + n > 1 << 20 {
                    return self.fail_protocol(ABORT_GENERAL, "upload larger than 1 MiB");
                }
                self.buf.extend_from_slice(&d[1..1 + n]);
                if last {
                    if let Some(size) = self.size
                        && self.buf.len() != size
                    {
                        return self
                            .fail_protocol(ABORT_LENGTH_LOW, "less data than the indicated size");
                    }
                    self.phase = Phase::Idle;
                    return SdoStep::Done;
                }
                self.toggle = !self.toggle;
                let cs = 0x60 | (u8::from(self.toggle) << 4);
                SdoStep::Send(Frame::from_array(self.tx(), [cs, 0, 0, 0, 0, 0, 0, 0], 8))
            }
            Phase::DownloadInit { expedited } => {
                if cs != 0x60 {
                    return self.fail_protocol(
                        ABORT_BAD_COMMAND,
                        "unexpected response to download request",
                    );
                }
                if idx != self.index || sub != self.sub {
                    return self.fail_protocol(ABORT_GENERAL, "response for another object");
                }
                if expedited {
                    self.phase = Phase::Idle;
                    return SdoStep::Done;
                }
                self.toggle = false;
                SdoStep::Send(self.next_download_segment())
            }
            Phase::DownloadSeg { last } => {
                if cs & 0xE0 != 0x20 {
                    return self.fail_protocol(
                        ABORT_BAD_COMMAND,
                        "unexpected response to download segment",
                    );
                }
                if (cs & 0x10 != 0) != self.toggle {
                    return self.fail_protocol(ABORT_TOGGLE, "toggle bit not alternated");
                }
                if last {
                    self.phase = Phase::Idle;
                    return SdoStep::Done;
                }
                self.toggle = !self.toggle;
                SdoStep::Send(self.next_download_segment())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const T0: Duration = Duration::ZERO;

    fn f(id: u16, d: [u8; 8]) -> Frame {
        Frame::from_array(id, d, 8)
    }

    #[test]
    fn golden_expedited_requests() {
        assert_eq!(
            upload_request(1, 0x1018, 1).to_string(),
            "601#4018100100000000"
        );
        let w1 = expedited_download_request(2, 0x6060, 0, &[1]).unwrap();
        assert_eq!(w1.to_string(), "602#2F60600001000000");
        let w2 = expedited_download_request(2, 0x1017, 0, &100u16.to_le_bytes()).unwrap();
        assert_eq!(w2.to_string(), "602#2B17100064000000");
        let w3 = expedited_download_request(3, 0x2000, 1, &[1, 2, 3]).unwrap();
        assert_eq!(w3.to_string(), "603#2700200101020300");
        let w4 = expedited_download_request(4, 0x607A, 0, &(-1000i32).to_le_bytes()).unwrap();
        assert_eq!(w4.to_string(), "604#237A600018FCFFFF");
        assert!(expedited_download_request(4, 0, 0, &[]).is_none());
        assert_eq!(
            abort_frame(0x581, 0x1017, 0, ABORT_TYPE_LENGTH).to_string(),
            "581#8017100010000706"
        );
    }

    #[test]
    fn expedited_upload_and_download() {
        let mut c = SdoClient::new(1, Duration::from_millis(100));
        c.upload(T0, 0x1018, 1).unwrap();
        assert!(matches!(
            c.upload(T0, 0x1018, 1),
            Err(HwError::SdoBusy { node: 1 })
        ));
        // Other frames are ignored.
        assert!(matches!(
            c.on_frame(T0, &f(0x582, [0x43, 0x18, 0x10, 1, 0, 0, 0, 0])),
            SdoStep::Idle
        ));
        let r = c.on_frame(T0, &f(0x581, [0x43, 0x18, 0x10, 1, 0xFB, 0, 0, 0]));
        assert!(matches!(r, SdoStep::Done));
        assert_eq!(c.data(), &[0xFB, 0, 0, 0]);
        c.upload(T0, 0x6041, 0).unwrap();
        assert!(matches!(
            c.on_frame(T0, &f(0x581, [0x4B, 0x41, 0x60, 0, 0x37, 0x02, 0, 0])),
            SdoStep::Done
        ));
        assert_eq!(c.data(), &[0x37, 0x02]);
        c.upload(T0, 0x6061, 0).unwrap();
        assert!(matches!(
            c.on_frame(T0, &f(0x581, [0x4F, 0x61, 0x60, 0, 8, 0, 0, 0])),
            SdoStep::Done
        ));
        assert_eq!(c.data(), &[8]);
        c.download(T0, 0x1017, 0, &[100, 0]).unwrap();
        assert!(matches!(
            c.on_frame(T0, &f(0x581, [0x60, 0x17, 0x10, 0, 0, 0, 0, 0])),
            SdoStep::Done
        ));
    }

    #[test]
    fn segmented_upload_golden() {
        let mut c = SdoClient::new(1, Duration::from_millis(100));
        c.upload(T0, 0x1008, 0).unwrap();
        let s = c.on_frame(T0, &f(0x581, [0x41, 0x08, 0x10, 0, 10, 0, 0, 0]));
        let SdoStep::Send(req) = s else {
            panic!("{s:?}")
        };
        assert_eq!(req.to_string(), "601#6000000000000000");
        let s = c.on_frame(
            T0,
            &f(0x581, [0x00, b'E', b'P', b'O', b'S', b'4', b' ', b'M']),
        );
        let SdoStep::Send(req) = s else {
            panic!("{s:?}")
        };
        assert_eq!(req.to_string(), "601#7000000000000000");
        // 3 bytes, last: t=1, n=4 -> 0x10 | 4<<1 | 1 = 0x19
        let s = c.on_frame(T0, &f(0x581, [0x19, b'o', b'd', b'!', 0, 0, 0, 0]));
        assert!(matches!(s, SdoStep::Done));
        assert_eq!(c.data(), b"EPOS4 Mod!");
    }

    #[test]
    fn segmented_download_golden() {
        let mut c = SdoClient::new(5, Duration::from_millis(100));
        let data: Vec<u8> = (1..=9).collect();
        let init = c.download(T0, 0x2100, 1, &data).unwrap();
        assert_eq!(init.to_string(), "605#2100210109000000");
        let SdoStep::Send(s1) = c.on_frame(T0, &f(0x585, [0x60, 0x00, 0x21, 1, 0, 0, 0, 0])) else {
            panic!()
        };
        assert_eq!(s1.to_string(), "605#0001020304050607");
        let SdoStep::Send(s2) = c.on_frame(T0, &f(0x585, [0x20, 0, 0, 0, 0, 0, 0, 0])) else {
            panic!()
        };
        // t=1, n=5 -> 0x10 | 5<<1 | 1 = 0x1B
        assert_eq!(s2.to_string(), "605#1B08090000000000");
        assert!(matches!(
            c.on_frame(T0, &f(0x585, [0x30, 0, 0, 0, 0, 0, 0, 0])),
            SdoStep::Done
        ));
    }

    #[test]
    fn toggle_error_aborts() {
        let mut c = SdoClient::new(1, Duration::from_millis(100));
        c.upload(T0, 0x1008, 0).unwrap();
        let _ = c.on_frame(T0, &f(0x581, [0x41, 0x08, 0x10, 0, 20, 0, 0, 0]));
        let s = c.on_frame(T0, &f(0x581, [0x10, 1, 2, 3, 4, 5, 6, 7]));
        let SdoStep::Failed { abort: Some(a), .. } = s else {
            panic!("{s:?}")
        };
        assert_eq!(a.to_string(), "601#8008100000000305");
        assert!(!c.busy());
    }

    #[test]
    fn abort_is_decoded() {
        let mut c = SdoClient::new(1, Duration::from_millis(100));
        c.download(T0, 0x6041, 0, &[1, 0]).unwrap();
        let s = c.on_frame(T0, &abort_frame(0x581, 0x6041, 0, ABORT_READ_ONLY));
        let SdoStep::Failed { error, abort: None } = s else {
            panic!("{s:?}")
        };
        match error {
            HwError::SdoAbort {
                code, name, index, ..
            } => {
                assert_eq!(code, ABORT_READ_ONLY);
                assert_eq!(index, 0x6041);
                assert_eq!(name, "attempt to write a read-only object");
            }
            e => panic!("{e}"),
        }
        assert_eq!(abort_name(0x0F00_FFC0), "EPOS4: wrong NMT state");
        assert_eq!(abort_name(0x1234_5678), "unknown abort code");
    }

    #[test]
    fn timeout_sends_abort() {
        let ms = Duration::from_millis(1);
        let mut c = SdoClient::new(3, 100 * ms);
        c.upload(T0, 0x6064, 0).unwrap();
        assert!(matches!(c.poll(99 * ms), SdoStep::Idle));
        assert_eq!(c.deadline(), Some(100 * ms));
        let s = c.poll(100 * ms);
        let SdoStep::Failed {
            error: HwError::SdoTimeout { node: 3, .. },
            abort: Some(a),
        } = s
        else {
            panic!("{s:?}")
        };
        assert_eq!(a.to_string(), "603#8064600000000405");
        assert!(!c.busy());
        // Late answers are ignored.
        assert!(matches!(
            c.on_frame(101 * ms, &f(0x583, [0x43, 0x64, 0x60, 0, 0, 0, 0, 0])),
            SdoStep::Idle
        ));
    }

    #[test]
    fn garbage_responses_do_not_panic() {
        let mut c = SdoClient::new(1, Duration::from_millis(100));
        for cs in 0..=255u8 {
            for phase in 0..3 {
                let _ = c.cancel(0);
                match phase {
                    0 => drop(c.upload(T0, 0x1008, 0)),
                    1 => drop(c.download(T0, 0x1008, 0, &[1; 20])),
                    _ => drop(c.download(T0, 0x1008, 0, &[1; 2])),
                }
                let _ = c.on_frame(T0, &f(0x581, [0x41, 0x08, 0x10, 0, 0xFF, 0xFF, 0xFF, 0xFF]));
                let _ = c.on_frame(T0, &f(0x581, [cs, 0x08, 0x10, 0, 1, 2, 3, 4]));
                let _ = c.on_frame(T0, &Frame::new(0x581, &[cs]).unwrap());
            }
        }
    }
}

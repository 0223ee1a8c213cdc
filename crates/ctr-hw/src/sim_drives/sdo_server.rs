//! SDO server of the simulated drive: expedited and segmented transfers with the CiA 301 abort codes.

use crate::canopen::sdo::{ABORT_BAD_COMMAND, ABORT_LENGTH_HIGH, ABORT_LENGTH_LOW, ABORT_TOGGLE};

/// The object access the server needs from its drive.
pub trait SdoTarget {
    /// Reads `index:sub` into `out` or returns an abort code.
    fn sdo_read(&mut self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), u32>;
    /// Writes `data` to `index:sub` or returns an abort code.
    fn sdo_write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32>;
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    Upload { offset: usize },
    Download { size: Option<usize> },
}

/// A sans-IO SDO server: request bytes in, response bytes out.
#[derive(Debug)]
pub struct SdoServer {
    state: State,
    index: u16,
    sub: u8,
    toggle: bool,
    buf: Vec<u8>,
}

impl Default for SdoServer {
    fn default() -> Self {
        SdoServer {
            state: State::Idle,
            index: 0,
            sub: 0,
            toggle: false,
            buf: Vec::with_capacity(64),
        }
    }
}

fn abort(index: u16, sub: u8, code: u32) -> [u8; 8] {
    let i = index.to_le_bytes();
    let c = code.to_le_bytes();
    [0x80, i[0], i[1], sub, c[0], c[1], c[2], c[3]]
}

impl SdoServer {
    /// Resets any running transfer.
    pub fn reset(&mut self) {
        self.state = State::Idle;
    }

    /// Handles one request (8 bytes, zero-padded); returns the response, if any.
    pub fn on_request(&mut self, req: [u8; 8], target: &mut dyn SdoTarget) -> Option<[u8; 8]> {
        let cs = req[0];
        let index = u16::from_le_bytes([req[1], req[2]]);
        let sub = req[3];
        let idx = [req[1], req[2], sub];
        match cs >> 5 {
            4 => {
                self.state = State::Idle;
                None
            }
            2 => {
                self.state = State::Idle;
                self.index = index;
                self.sub = sub;
                let mut buf = std::mem::take(&mut self.buf);
                let r = target.sdo_read(index, sub, &mut buf);
                self.buf = buf;
                if let Err(code) = r {
                    return Some(abort(index, sub, code));
                }
                let n = self.buf.len();
                if (1..=4).contains(&n) {
                    let mut d = [
                        0x43 | (((4 - n) as u8) << 2),
                        idx[0],
                        idx[1],
                        idx[2],
                        0,
                        0,
                        0,
                        0,
                    ];
                    d[4..4 + n].copy_from_slice(&self.buf);
                    Some(d)
                } else {
                    let s = (n as u32).to_le_bytes();
                    self.state = State::Upload { offset: 0 };
                    self.toggle = false;
                    Some([0x41, idx[0], idx[1], idx[2], s[0], s[1], s[2], s[3]])
                }
            }
            3 => {
                let State::Upload { offset } = self.state else {
                    return Some(abort(self.index, self.sub, ABORT_BAD_COMMAND));
                };
                if (cs & 0x10 != 0) != self.toggle {
                    self.state = State::Idle;
                    return Some(abort(self.index, self.sub, ABORT_TOGGLE));
                }
                let rest = self.buf.len() - offset;
                let n = rest.min(7);
                let last = rest <= 7;
                let mut d = [0u8; 8];
                d[0] = (u8::from(self.toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
                d[1..1 + n].copy_from_slice(&self.buf[offset..offset + n]);
                self.toggle = !self.toggle;
                self.state = if last {
                    State::Idle
                } else {
                    State::Upload { offset: offset + n }
                };
                Some(d)
            }
            1 => {
                self.state = State::Idle;
                self.index = index;
                self.sub = sub;
                let e = cs & 0x02 != 0;
                let s = cs & 0x01 != 0;
                if e {
                    let n = if s { 4 - usize::from((cs >> 2) & 3) } else { 4 };
                    return Some(match target.sdo_write(index, sub, &req[4..4 + n]) {
                        Ok(()) => [0x60, idx[0], idx[1], idx[2], 0, 0, 0, 0],
                        Err(code) => abort(index, sub, code),
                    });
                }
                let size = s.then(|| u32::from_le_bytes([req[4], req[5], req[6], req[7]]) as usize);
                if size.is_some_and(|n| n > 4096) {
                    return Some(abort(index, sub, ABORT_LENGTH_HIGH));
                }
                self.buf.clear();
                self.toggle = false;
                self.state = State::Download { size };
                Some([0x60, idx[0], idx[1], idx[2], 0, 0, 0, 0])
            }
            0 => {
                let State::Download { size } = self.state else {
                    return Some(abort(self.index, self.sub, ABORT_BAD_COMMAND));
                };
                if (cs & 0x10 != 0) != self.toggle {
                    self.state = State::Idle;
                    return Some(abort(self.index, self.sub, ABORT_TOGGLE));
                }
                let n = 7 - usize::from((cs >> 1) & 7);
                self.buf.extend_from_slice(&req[1..1 + n]);
                let resp = [0x20 | (u8::from(self.toggle) << 4), 0, 0, 0, 0, 0, 0, 0];
                self.toggle = !self.toggle;
                if size.is_some_and(|s| self.buf.len() > s) || self.buf.len() > 4096 {
                    self.state = State::Idle;
                    return Some(abort(self.index, self.sub, ABORT_LENGTH_HIGH));
                }
                if cs & 0x01 != 0 {
                    self.state = State::Idle;
                    if size.is_some_and(|s| self.buf.len() < s) {
                        return Some(abort(self.index, self.sub, ABORT_LENGTH_LOW));
                    }
                    let buf = std::mem::take(&mut self.buf);
                    let r = target.sdo_write(self.index, self.sub, &buf);
                    self.buf = buf;
                    return Some(match r {
                        Ok(()) => resp,
                        Err(code) => abort(self.index, self.sub, code),
                    });
                }
                Some(resp)
            }
            _ => {
                self.state = State::Idle;
                Some(abort(index, sub, ABORT_BAD_COMMAND))
            }
        }
    }
}

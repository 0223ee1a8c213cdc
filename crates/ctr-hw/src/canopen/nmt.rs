//! NMT commands, NMT states and boot-up detection.

use super::cob;
use crate::frame::Frame;

/// NMT command specifiers (byte 0 of COB-ID 0x000).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NmtCommand {
    /// Start remote node (to Operational).
    Start = 0x01,
    /// Stop remote node (to Stopped).
    Stop = 0x02,
    /// Enter Pre-operational.
    EnterPreOperational = 0x80,
    /// Reset node (application).
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// Decodes a command specifier.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// Encodes an NMT command frame for `node` (0 = all nodes): `000#cs nn`.
pub fn nmt_frame(cmd: NmtCommand, node: u8) -> Frame {
    Frame::from_array(cob::NMT, [cmd as u8, node, 0, 0, 0, 0, 0, 0], 2)
}

/// Decodes an NMT command frame into `(command, node)`.
pub fn decode_nmt(frame: &Frame) -> Option<(NmtCommand, u8)> {
    if frame.id() != cob::NMT || frame.len() != 2 {
        return None;
    }
    Some((NmtCommand::from_byte(frame.data()[0])?, frame.data()[1]))
}

/// NMT states as carried in a heartbeat byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// 0x00: boot-up (initialising).
    BootUp,
    /// 0x04: stopped.
    Stopped,
    /// 0x05: operational.
    Operational,
    /// 0x7F: pre-operational.
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte of this state.
    pub const fn byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }
    /// Decodes a heartbeat byte (the toggle bit 7 is ignored).
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }
}

/// Encodes a heartbeat (or boot-up when `state == BootUp`) frame of `node`: `700+n#ss`.
pub fn heartbeat_frame(node: u8, state: NmtState) -> Frame {
    Frame::from_array(
        cob::HEARTBEAT + u16::from(node & 0x7F),
        [state.byte(), 0, 0, 0, 0, 0, 0, 0],
        1,
    )
}

/// Decodes a heartbeat frame into `(node, state)`; `None` for other frames or unknown state bytes.
pub fn decode_heartbeat(frame: &Frame) -> Option<(u8, NmtState)> {
    if frame.function() != cob::HEARTBEAT || frame.node() == 0 || frame.len() != 1 {
        return None;
    }
    Some((frame.node(), NmtState::from_byte(frame.data()[0])?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_nmt_frames() {
        assert_eq!(nmt_frame(NmtCommand::Start, 0).to_string(), "000#0100");
        assert_eq!(nmt_frame(NmtCommand::Stop, 3).to_string(), "000#0203");
        assert_eq!(
            nmt_frame(NmtCommand::EnterPreOperational, 1).to_string(),
            "000#8001"
        );
        assert_eq!(nmt_frame(NmtCommand::ResetNode, 0).to_string(), "000#8100");
        assert_eq!(
            nmt_frame(NmtCommand::ResetCommunication, 6).to_string(),
            "000#8206"
        );
        for c in [
            NmtCommand::Start,
            NmtCommand::Stop,
            NmtCommand::EnterPreOperational,
            NmtCommand::ResetNode,
            NmtCommand::ResetCommunication,
        ] {
            assert_eq!(decode_nmt(&nmt_frame(c, 5)), Some((c, 5)));
        }
        assert_eq!(decode_nmt(&Frame::new(0, &[0x55, 1]).unwrap()), None);
    }

    #[test]
    fn golden_heartbeats() {
        assert_eq!(heartbeat_frame(1, NmtState::BootUp).to_string(), "701#00");
        assert_eq!(heartbeat_frame(2, NmtState::Stopped).to_string(), "702#04");
        assert_eq!(
            heartbeat_frame(3, NmtState::Operational).to_string(),
            "703#05"
        );
        assert_eq!(
            heartbeat_frame(0x7F, NmtState::PreOperational).to_string(),
            "77F#7F"
        );
        assert_eq!(
            decode_heartbeat(&Frame::new(0x705, &[0x85]).unwrap()),
            Some((5, NmtState::Operational))
        );
        assert_eq!(decode_heartbeat(&Frame::new(0x705, &[0x33]).unwrap()), None);
        assert_eq!(decode_heartbeat(&Frame::new(0x705, &[]).unwrap()), None);
        assert_eq!(decode_heartbeat(&Frame::new(0x605, &[5]).unwrap()), None);
    }
}

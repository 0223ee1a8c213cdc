//! CiA 402 drive state machine: statusword decoding, controlword commands, and a sequencer with edge-triggered
//! fault reset and quick stop.

use std::time::Duration;

/// Controlword: shutdown (to Ready to switch on).
pub const CW_SHUTDOWN: u16 = 0x0006;
/// Controlword: switch on / disable operation.
pub const CW_SWITCH_ON: u16 = 0x0007;
/// Controlword: enable operation.
pub const CW_ENABLE_OPERATION: u16 = 0x000F;
/// Controlword: disable voltage.
pub const CW_DISABLE_VOLTAGE: u16 = 0x0000;
/// Controlword: quick stop (bit 2 low with voltage enabled).
pub const CW_QUICK_STOP: u16 = 0x0002;
/// Controlword bit 7: fault reset (rising edge).
pub const CW_FAULT_RESET: u16 = 0x0080;
/// Controlword bit 4 (PPM): new set-point. In HMM: start homing.
pub const CW_NEW_SETPOINT: u16 = 0x0010;
/// Controlword bit 5 (PPM): change set immediately.
pub const CW_CHANGE_IMMEDIATELY: u16 = 0x0020;
/// Controlword bit 6 (PPM): relative target.
pub const CW_RELATIVE: u16 = 0x0040;
/// Controlword bit 8: halt.
pub const CW_HALT: u16 = 0x0100;

/// Statusword bit 4: voltage enabled.
pub const SW_VOLTAGE_ENABLED: u16 = 1 << 4;
/// Statusword bit 5: quick stop (1 = not in quick stop).
pub const SW_QUICK_STOP: u16 = 1 << 5;
/// Statusword bit 7: warning.
pub const SW_WARNING: u16 = 1 << 7;
/// Statusword bit 9: remote.
pub const SW_REMOTE: u16 = 1 << 9;
/// Statusword bit 10: target reached.
pub const SW_TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 11: internal limit active.
pub const SW_INTERNAL_LIMIT: u16 = 1 << 11;
/// Statusword bit 12: PPM set-point acknowledge / CSP following / HMM homing attained.
pub const SW_SETPOINT_ACK: u16 = 1 << 12;
/// Statusword bit 13: PPM/CSP following error / HMM homing error.
pub const SW_FOLLOWING_ERROR: u16 = 1 << 13;

/// The CiA 402 power state machine states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State402 {
    /// Not ready to switch on.
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
    /// A statusword that matches no state.
    Unknown,
}

impl State402 {
    /// Decodes a statusword (masks from CiA 402).
    pub fn from_statusword(sw: u16) -> Self {
        match sw & 0x004F {
            0x0000 => return State402::NotReadyToSwitchOn,
            0x0040 => return State402::SwitchOnDisabled,
            0x000F => return State402::FaultReactionActive,
            0x0008 => return State402::Fault,
            _ => {}
        }
        match sw & 0x006F {
            0x0021 => State402::ReadyToSwitchOn,
            0x0023 => State402::SwitchedOn,
            0x0027 => State402::OperationEnabled,
            0x0007 => State402::QuickStopActive,
            _ => State402::Unknown,
        }
    }

    /// The canonical statusword bits of this state (used by the simulator).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State402::NotReadyToSwitchOn => 0x0000,
            State402::SwitchOnDisabled => 0x0040,
            State402::ReadyToSwitchOn => 0x0021,
            State402::SwitchedOn => 0x0023,
            State402::OperationEnabled => 0x0027,
            State402::QuickStopActive => 0x0007,
            State402::FaultReactionActive => 0x000F,
            State402::Fault => 0x0008,
            State402::Unknown => 0x0000,
        }
    }

    /// True in Fault or Fault reaction active.
    pub fn is_fault(self) -> bool {
        matches!(self, State402::Fault | State402::FaultReactionActive)
    }

    /// True in the states where the power stage is off (CiA 402 "power disabled" and Fault): Not Ready to
    /// Switch On, Switch On Disabled, Ready to Switch On, Fault. Switched On, Operation Enabled, Quick Stop
    /// Active and Fault Reaction Active have it on; [`State402::Unknown`] does not count as off.
    pub fn is_power_off(self) -> bool {
        matches!(
            self,
            State402::NotReadyToSwitchOn
                | State402::SwitchOnDisabled
                | State402::ReadyToSwitchOn
                | State402::Fault
        )
    }
}

/// The state the sequencer drives to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target402 {
    /// Operation enabled (clearing faults with an edge on the way).
    OperationEnabled,
    /// Switch on disabled (voltage off).
    Disabled,
    /// Quick stop: decelerate on the quick-stop ramp (EPOS4 option 6 stays in Quick stop active).
    QuickStop,
}

/// Computes the next controlword from the drive's state; fault reset is always a 0 to 1 edge held at least
/// `edge_low` low, retried after `edge_retry`.
#[derive(Debug, Clone)]
pub struct Cia402Sequencer {
    last_cw: u16,
    since: Duration,
    edge_low: Duration,
    edge_retry: Duration,
}

impl Cia402Sequencer {
    /// A sequencer with the given minimum low time before a fault-reset edge and the retry time.
    pub fn new(edge_low: Duration, edge_retry: Duration) -> Self {
        Cia402Sequencer {
            last_cw: 0,
            since: Duration::ZERO,
            edge_low,
            edge_retry,
        }
    }

    /// The last controlword returned.
    pub fn last(&self) -> u16 {
        self.last_cw
    }

    fn set(&mut self, now: Duration, cw: u16) -> u16 {
        if (cw & CW_FAULT_RESET) != (self.last_cw & CW_FAULT_RESET) {
            self.since = now;
        }
        self.last_cw = cw;
        cw
    }

    /// The controlword to send at `now` given the decoded `state` and the `target`. `mode_bits` (bits 4-6, 8) are
    /// added in Operation enabled only.
    pub fn next(
        &mut self,
        now: Duration,
        state: State402,
        target: Target402,
        mode_bits: u16,
    ) -> u16 {
        let cw = match (target, state) {
            (_, State402::Fault) => {
                if target != Target402::OperationEnabled {
                    CW_DISABLE_VOLTAGE
                } else if self.last_cw & CW_FAULT_RESET == 0 {
                    if self.last_cw != CW_DISABLE_VOLTAGE {
                        // Start the low phase now.
                        self.since = now;
                        self.last_cw = CW_DISABLE_VOLTAGE;
                        return CW_DISABLE_VOLTAGE;
                    }
                    if now.saturating_sub(self.since) >= self.edge_low {
                        CW_FAULT_RESET
                    } else {
                        CW_DISABLE_VOLTAGE
                    }
                } else if now.saturating_sub(self.since) >= self.edge_retry {
                    CW_DISABLE_VOLTAGE
                } else {
                    CW_FAULT_RESET
                }
            }
            (
                _,
                State402::FaultReactionActive | State402::NotReadyToSwitchOn | State402::Unknown,
            ) => CW_DISABLE_VOLTAGE,
            (Target402::Disabled, _) => CW_DISABLE_VOLTAGE,
            (Target402::QuickStop, State402::SwitchOnDisabled) => CW_DISABLE_VOLTAGE,
            (Target402::QuickStop, _) => CW_QUICK_STOP,
            (Target402::OperationEnabled, State402::SwitchOnDisabled) => CW_SHUTDOWN,
            (Target402::OperationEnabled, State402::ReadyToSwitchOn) => CW_SWITCH_ON,
            (Target402::OperationEnabled, State402::SwitchedOn) => CW_ENABLE_OPERATION,
            (Target402::OperationEnabled, State402::OperationEnabled) => {
                CW_ENABLE_OPERATION | (mode_bits & (0x0070 | CW_HALT))
            }
            (Target402::OperationEnabled, State402::QuickStopActive) => CW_DISABLE_VOLTAGE,
        };
        self.set(now, cw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use State402::*;

    #[test]
    fn every_statusword_state() {
        let cases = [
            (0x0000, NotReadyToSwitchOn),
            (0x0040, SwitchOnDisabled),
            (0x0021, ReadyToSwitchOn),
            (0x0023, SwitchedOn),
            (0x0027, OperationEnabled),
            (0x0007, QuickStopActive),
            (0x000F, FaultReactionActive),
            (0x0008, Fault),
        ];
        // Bits outside the masks (warning, remote, target reached, limits, mode bits, manufacturer) never change the state.
        let noise = [
            0u16,
            SW_WARNING,
            SW_REMOTE,
            SW_TARGET_REACHED,
            SW_INTERNAL_LIMIT,
            SW_SETPOINT_ACK,
            SW_FOLLOWING_ERROR,
            0x0100,
            0xC000,
            0xFF90,
        ];
        for (sw, st) in cases {
            assert_eq!(State402::from_statusword(sw), st, "sw {sw:#06X}");
            assert_eq!(st.statusword_bits(), sw);
            for n in noise {
                let extra = if matches!(
                    st,
                    NotReadyToSwitchOn | SwitchOnDisabled | Fault | FaultReactionActive
                ) {
                    n & !0x004F
                } else {
                    n & !0x006F
                };
                // For the 0x004F-masked states, bit 5 is free; for the others it is part of the state.
                assert_eq!(
                    State402::from_statusword(sw | extra),
                    st,
                    "sw {:#06X}",
                    sw | extra
                );
            }
        }
        // Real EPOS4 words: 0x0237 = operation enabled + remote; 0x0640 switch on disabled + remote + target reached.
        assert_eq!(State402::from_statusword(0x0237), OperationEnabled);
        assert_eq!(State402::from_statusword(0x0640), SwitchOnDisabled);
        assert_eq!(State402::from_statusword(0x0260), SwitchOnDisabled);
        // Bit 5 distinguishes quick stop active from operation enabled.
        assert_eq!(State402::from_statusword(0x0017), QuickStopActive);
        assert_eq!(State402::from_statusword(0x0037), OperationEnabled);
        // Bit 3 (fault) with voltage bits.
        assert_eq!(State402::from_statusword(0x0218), Fault);
        assert_eq!(State402::from_statusword(0x0029), Unknown);
        assert!(Fault.is_fault() && FaultReactionActive.is_fault() && !OperationEnabled.is_fault());
        let off = [NotReadyToSwitchOn, SwitchOnDisabled, ReadyToSwitchOn, Fault];
        for st in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
            Unknown,
        ] {
            assert_eq!(st.is_power_off(), off.contains(&st), "{st:?}");
        }
        // The end state: 0x0617 (Quick Stop Active, voltage enabled) is not off.
        assert!(!State402::from_statusword(0x0617).is_power_off());
    }

    #[test]
    fn sequencer_walks_to_enabled() {
        let mut s = Cia402Sequencer::new(Duration::from_millis(2), Duration::from_millis(100));
        let t = Duration::ZERO;
        let en = Target402::OperationEnabled;
        assert_eq!(s.next(t, SwitchOnDisabled, en, 0), CW_SHUTDOWN);
        assert_eq!(s.next(t, ReadyToSwitchOn, en, 0), CW_SWITCH_ON);
        assert_eq!(s.next(t, SwitchedOn, en, 0), CW_ENABLE_OPERATION);
        assert_eq!(s.next(t, OperationEnabled, en, 0x0030), 0x003F);
        assert_eq!(
            s.next(t, OperationEnabled, Target402::QuickStop, 0),
            CW_QUICK_STOP
        );
        assert_eq!(
            s.next(t, QuickStopActive, Target402::QuickStop, 0),
            CW_QUICK_STOP
        );
        assert_eq!(s.next(t, QuickStopActive, en, 0), CW_DISABLE_VOLTAGE);
        assert_eq!(
            s.next(t, OperationEnabled, Target402::Disabled, 0),
            CW_DISABLE_VOLTAGE
        );
    }

    #[test]
    fn fault_reset_is_an_edge() {
        let ms = Duration::from_millis(1);
        let mut s = Cia402Sequencer::new(2 * ms, 50 * ms);
        let en = Target402::OperationEnabled;
        s.next(Duration::ZERO, OperationEnabled, en, 0);
        // Entering fault: first low, held >= 2 ms, then high.
        assert_eq!(s.next(10 * ms, Fault, en, 0), 0);
        assert_eq!(s.next(11 * ms, Fault, en, 0), 0);
        assert_eq!(s.next(12 * ms, Fault, en, 0), CW_FAULT_RESET);
        assert_eq!(
            s.next(20 * ms, Fault, en, 0),
            CW_FAULT_RESET,
            "held high while the drive resets"
        );
        // No reaction for 50 ms: go low again to make a new edge.
        assert_eq!(s.next(62 * ms, Fault, en, 0), 0);
        assert_eq!(s.next(63 * ms, Fault, en, 0), 0);
        assert_eq!(s.next(64 * ms, Fault, en, 0), CW_FAULT_RESET);
        // Left fault: shutdown clears bit 7.
        assert_eq!(s.next(65 * ms, SwitchOnDisabled, en, 0), CW_SHUTDOWN);
        // Fault while quick-stopping: no reset.
        assert_eq!(s.next(66 * ms, Fault, Target402::QuickStop, 0), 0);
        assert_eq!(s.next(70 * ms, Fault, Target402::QuickStop, 0), 0);
    }
}

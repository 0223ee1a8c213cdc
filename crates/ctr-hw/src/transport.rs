//! The CAN transport trait and its SocketCAN implementation.
//!
//! Implementations: [`SocketCanBus`] (Linux SocketCAN), [`crate::sim_drives::SimNetwork`] (in-process simulated
//! EPOS4 network with virtual time) and [`crate::socketcand::SocketcandBus`] (socketcand TCP client).

use crate::error::HwError;
use crate::frame::Frame;
use std::time::Duration;

/// A CAN bus endpoint: send a frame, receive one with a timeout, read the transport's clock.
pub trait CanTransport {
    /// Sends one frame. Must not allocate in steady state.
    fn send(&mut self, frame: &Frame) -> Result<(), HwError>;
    /// Receives one frame, waiting at most `timeout` (zero = poll). `Ok(None)` on timeout.
    ///
    /// Errors: [`HwError::BusOff`] when the controller went bus-off, I/O errors otherwise.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError>;
    /// The transport's monotonic clock (virtual time for the simulator), measured from an arbitrary origin.
    fn now(&self) -> Duration;
}

impl<T: CanTransport + ?Sized> CanTransport for Box<T> {
    fn send(&mut self, frame: &Frame) -> Result<(), HwError> {
        (**self).send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        (**self).recv(timeout)
    }
    fn now(&self) -> Duration {
        (**self).now()
    }
}

/// Maps an OS error of opening a CAN socket to the crate's distinct errors (ENODEV, EAFNOSUPPORT, ENETDOWN).
pub fn classify_open_error(interface: &str, err: std::io::Error) -> HwError {
    match err.raw_os_error() {
        Some(19) => HwError::InterfaceMissing {
            interface: interface.to_owned(),
        },
        Some(97) => HwError::KernelLacksCan {
            interface: interface.to_owned(),
        },
        Some(100) => HwError::InterfaceDown {
            interface: interface.to_owned(),
        },
        _ => HwError::io("opening CAN socket", err),
    }
}

#[cfg(target_os = "linux")]
pub use linux::SocketCanBus;

#[cfg(target_os = "linux")]
mod linux {
    use super::*;
    use socketcan::{
        CanFrame, CanSocket, EmbeddedFrame, Frame as _, Socket, SocketOptions, StandardId,
    };
    use std::time::Instant;

    /// SocketCAN transport (classic frames, error frames enabled so that bus-off is reported).
    pub struct SocketCanBus {
        socket: CanSocket,
        origin: Instant,
    }

    impl SocketCanBus {
        /// Opens `interface` (e.g. `can0`).
        ///
        /// Errors: [`HwError::InterfaceMissing`] (no such device), [`HwError::KernelLacksCan`] (no AF_CAN),
        /// [`HwError::InterfaceDown`], or [`HwError::Io`].
        pub fn open(interface: &str) -> Result<Self, HwError> {
            let socket =
                CanSocket::open(interface).map_err(|e| classify_open_error(interface, e))?;
            socket
                .set_error_filter_accept_all()
                .map_err(|e| HwError::io("enabling CAN error frames", e))?;
            Ok(SocketCanBus {
                socket,
                origin: Instant::now(),
            })
        }
    }

    impl CanTransport for SocketCanBus {
        fn send(&mut self, frame: &Frame) -> Result<(), HwError> {
            let id = StandardId::new(frame.id()).ok_or(HwError::InvalidFrame {
                id: u32::from(frame.id()),
                len: frame.len(),
            })?;
            let f = CanFrame::new(id, frame.data()).ok_or(HwError::InvalidFrame {
                id: u32::from(frame.id()),
                len: frame.len(),
            })?;
            self.socket
                .write_frame_insist(&f)
                .map_err(|e| HwError::io("writing CAN frame", e))
        }

        fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
            let deadline = Instant::now() + timeout;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.socket.read_frame_timeout(left) {
                    Ok(CanFrame::Data(f)) => {
                        if f.is_extended() {
                            continue;
                        }
                        let raw = f.raw_id();
                        match Frame::new(raw as u16, f.data()) {
                            Ok(fr) => return Ok(Some(fr)),
                            Err(_) => continue,
                        }
                    }
                    Ok(CanFrame::Remote(_)) => continue,
                    Ok(CanFrame::Error(e)) => {
                        // Class bit 0x040 = bus off.
                        if e.error_bits() & 0x040 != 0 {
                            return Err(HwError::BusOff);
                        }
                        continue;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => return Ok(None),
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                    Err(e) => return Err(HwError::io("reading CAN frame", e)),
                }
            }
        }

        fn now(&self) -> Duration {
            self.origin.elapsed()
        }
    }
}

/// Opens the transport named by `cfg.interface`: SocketCAN (Linux), a socketcand server (5 s connect timeout), or
/// the in-process simulated network built from the axes. Errors as the chosen transport's `open`/`connect`.
pub fn open_transport(
    cfg: &crate::epos4::config::HardwareConfig,
) -> Result<Box<dyn CanTransport + Send>, HwError> {
    use crate::epos4::config::InterfaceConfig;
    match &cfg.interface {
        #[cfg(target_os = "linux")]
        InterfaceConfig::Socketcan { name } => Ok(Box::new(SocketCanBus::open(name)?)),
        #[cfg(not(target_os = "linux"))]
        InterfaceConfig::Socketcan { name } => Err(HwError::KernelLacksCan {
            interface: name.clone(),
        }),
        InterfaceConfig::Socketcand { address, channel } => {
            let addr = address.parse().map_err(|_| HwError::InvalidConfig {
                field: "interface.address".to_owned(),
                value: address.clone(),
                constraint: "an IP:port socket address",
            })?;
            Ok(Box::new(crate::socketcand::SocketcandBus::connect(
                addr,
                channel,
                Duration::from_secs(5),
            )?))
        }
        InterfaceConfig::Sim => Ok(Box::new(crate::sim_drives::SimNetwork::from_config(cfg)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_errors_are_distinct() {
        let e = classify_open_error("can9", std::io::Error::from_raw_os_error(19));
        assert!(matches!(e, HwError::InterfaceMissing { .. }));
        assert!(e.to_string().contains("missing"));
        let e = classify_open_error("can0", std::io::Error::from_raw_os_error(97));
        assert!(matches!(e, HwError::KernelLacksCan { .. }));
        assert!(e.to_string().contains("kernel"));
        let e = classify_open_error("can0", std::io::Error::from_raw_os_error(100));
        assert!(matches!(e, HwError::InterfaceDown { .. }));
        let e = classify_open_error("can0", std::io::Error::from_raw_os_error(1));
        assert!(matches!(e, HwError::Io { .. }));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn socketcan_open_reports_a_clear_error_without_kernel_can() {
        // On machines without kernel CAN: an unknown name is "missing"; `lo` exists but AF_CAN fails.
        match SocketCanBus::open("ctrnocan0") {
            Err(HwError::InterfaceMissing { interface }) => assert_eq!(interface, "ctrnocan0"),
            Err(HwError::KernelLacksCan { .. }) => {}
            Err(other) => panic!("unexpected error {other}"),
            Ok(_) => panic!("interface ctrnocan0 should not exist"),
        }
        match SocketCanBus::open("lo") {
            Err(HwError::KernelLacksCan { .. }) => {}
            // With kernel CAN, binding a CAN socket to `lo` fails otherwise; any error is fine, success is not.
            Err(_) => {}
            Ok(_) => panic!("lo is not a CAN interface"),
        }
    }
}

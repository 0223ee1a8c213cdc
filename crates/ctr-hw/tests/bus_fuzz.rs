//! Fuzz-style robustness: random CAN frames into the simulated drives, the protocol decoders and the running
//! driver never cause a panic (seeded, deterministic).

use ctr_hw::canopen::cia402::State402;
use ctr_hw::canopen::emcy::Emcy;
use ctr_hw::canopen::heartbeat::HeartbeatConsumer;
use ctr_hw::canopen::nmt::{decode_heartbeat, decode_nmt};
use ctr_hw::canopen::sdo::SdoClient;
use ctr_hw::sim_drives::{SimDriveConfig, SimNetwork};
use ctr_hw::socketcand::parse_message;
use ctr_hw::{CanTransport, Drives, Frame, HardwareConfig, HwError, InterfaceConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

fn random_frame(rng: &mut ChaCha8Rng) -> Frame {
    let node = rng.random_range(0..8u16);
    let base = [0x000, 0x080, 0x180, 0x200, 0x300, 0x580, 0x600, 0x700][rng.random_range(0..8)];
    let id = if rng.random_bool(0.8) {
        base + node
    } else {
        rng.random_range(0..0x800)
    };
    let len = rng.random_range(0..=8usize);
    let mut d = [0u8; 8];
    rng.fill(&mut d[..len]);
    if rng.random_bool(0.3) {
        // Plausible command specifiers reach deeper into the SDO server.
        d[0] =
            [0x40, 0x60, 0x70, 0x21, 0x23, 0x2B, 0x2F, 0x00, 0x10, 0x80][rng.random_range(0..10)];
    }
    Frame::new(id & 0x7FF, &d[..len]).unwrap()
}

#[test]
fn simulated_drives_survive_random_frames() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cfgs: Vec<_> = (1..=3).map(|n| SimDriveConfig::new(n, 4096)).collect();
    let mut sim = SimNetwork::new(&cfgs);
    for i in 0..60_000 {
        let f = random_frame(&mut rng);
        sim.send(&f).unwrap();
        if i % 20 == 0 {
            while sim.recv(Duration::from_millis(1)).unwrap().is_some() {}
        }
    }
    for d in sim.drives() {
        let _ = d.state();
    }
}

#[test]
fn decoders_survive_random_frames() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut sdo = SdoClient::new(1, Duration::from_millis(100));
    let mut hb = HeartbeatConsumer::new(&[1, 2, 3], Duration::from_millis(100));
    hb.arm(Duration::ZERO);
    for i in 0..100_000u64 {
        let f = random_frame(&mut rng);
        let now = Duration::from_micros(i);
        if !sdo.busy() {
            let _ = if i % 2 == 0 {
                sdo.upload(now, 0x1008, 0)
            } else {
                sdo.download(now, 0x1F50, 1, &[1; 20])
            };
        }
        let _ = sdo.on_frame(now, &f);
        let _ = sdo.poll(now);
        let _ = hb.on_frame(now, &f);
        let _ = hb.poll(now);
        let _ = Emcy::decode(&f).map(|e| e.to_string());
        let _ = decode_heartbeat(&f);
        let _ = decode_nmt(&f);
        let d = f.data8();
        let _ = State402::from_statusword(u16::from_le_bytes([d[0], d[1]]));
        let text: String = (0..rng.random_range(0..40))
            .map(|_| rng.random_range(0x20u8..0x7F) as char)
            .collect();
        let _ = parse_message(&format!("< {text} >"));
    }
}

/// Wraps the simulator and adds random frames to what the driver receives.
struct Noisy {
    sim: SimNetwork,
    rng: ChaCha8Rng,
}

impl CanTransport for Noisy {
    fn send(&mut self, frame: &Frame) -> Result<(), HwError> {
        self.sim.send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        if self.rng.random_bool(0.05) {
            return Ok(Some(random_frame(&mut self.rng)));
        }
        self.sim.recv(timeout)
    }
    fn now(&self) -> Duration {
        self.sim.now()
    }
}

#[test]
fn running_driver_survives_random_frames_and_stops_safely() {
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let sim = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, sim).unwrap();
    r.bring_up().unwrap();
    let sim = std::mem::replace(r.bus_mut(), SimNetwork::new(&[]));
    let cfg = r.config().clone();
    drop(r);
    let mut r = Drives::new(
        cfg,
        Noisy {
            sim,
            rng: ChaCha8Rng::seed_from_u64(9),
        },
    )
    .unwrap();
    // Without bring-up, the driver only watches; feed it noise for a while, then bring up and run.
    for _ in 0..50 {
        let _ = r.cycle();
    }
    let _ = r.bring_up();
    for _ in 0..300 {
        let _ = r.cycle();
        let _ = r.command_position(0, 0.1);
    }
    // Random EMCY/boot-up frames make a stop likely; whatever happened, the reported cause names an axis.
    if let Some(e) = r.stop_event() {
        assert!(e.axis < 6);
    }
}

//! socketcand (ASCII over TCP) client transport and a loopback hub/server.
//!
//! Protocol subset (raw mode): server `< hi >`; client `< open CH >`, server `< ok >`; client `< rawmode >`, server
//! `< ok >`; then client `< send ID LEN B0 B1 .. >` (hex id, hex length, hex bytes) and server
//! `< frame ID SEC.USEC HEXDATA >`. Standard ids are written with exactly three hex digits (python-can infers
//! "extended" from the length).
//!
//! [`SocketcandHub`] is a server where every TCP client is a node on one virtual bus (frames from one client go
//! to all others), optionally with a [`SimNetwork`] attached and run in real time.

use crate::error::HwError;
use crate::frame::Frame;
use crate::sim_drives::SimNetwork;
use crate::transport::CanTransport;
use rustix::event::{PollFd, PollFlags, Timespec};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A parsed socketcand message.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// `< hi >`.
    Hi,
    /// `< ok >`.
    Ok,
    /// `< open CH >`.
    Open(String),
    /// `< rawmode >`.
    RawMode,
    /// `< send ... >` or `< frame ... >` with a standard id.
    Frame(Frame),
    /// `< error ... >` from the server.
    Error,
    /// Anything else (including extended frames), ignored.
    Other,
}

/// Parses one `< ... >` message (the angle brackets included). Never panics.
pub fn parse_message(msg: &str) -> Message {
    let inner = msg
        .trim()
        .trim_start_matches('<')
        .trim_end_matches('>')
        .trim();
    let mut it = inner.split_ascii_whitespace();
    match it.next() {
        Some("hi") => Message::Hi,
        Some("ok") => Message::Ok,
        Some("rawmode") => Message::RawMode,
        Some("open") => Message::Open(it.next().unwrap_or("").to_owned()),
        Some("error") => Message::Error,
        Some("send") => {
            let (Some(id), Some(len)) = (it.next(), it.next()) else {
                return Message::Other;
            };
            if id.len() != 3 {
                return Message::Other;
            }
            let (Ok(id), Ok(len)) = (u16::from_str_radix(id, 16), usize::from_str_radix(len, 16))
            else {
                return Message::Other;
            };
            let mut d = [0u8; 8];
            let mut n = 0;
            for b in it {
                if n >= 8 {
                    return Message::Other;
                }
                let Ok(v) = u8::from_str_radix(b, 16) else {
                    return Message::Other;
                };
                d[n] = v;
                n += 1;
            }
            if n != len {
                return Message::Other;
            }
            Frame::new(id, &d[..n]).map_or(Message::Other, Message::Frame)
        }
        Some("frame") => {
            let (Some(id), Some(_ts)) = (it.next(), it.next()) else {
                return Message::Other;
            };
            if id.len() != 3 {
                return Message::Other;
            }
            let Ok(id) = u16::from_str_radix(id, 16) else {
                return Message::Other;
            };
            let hex = it.next().unwrap_or("");
            if !hex.len().is_multiple_of(2) || hex.len() > 16 || it.next().is_some() {
                return Message::Other;
            }
            let mut d = [0u8; 8];
            for (i, slot) in d.iter_mut().enumerate().take(hex.len() / 2) {
                let Some(Ok(v)) = hex.get(2 * i..2 * i + 2).map(|s| u8::from_str_radix(s, 16))
                else {
                    return Message::Other;
                };
                *slot = v;
            }
            Frame::new(id, &d[..hex.len() / 2]).map_or(Message::Other, Message::Frame)
        }
        _ => Message::Other,
    }
}

/// Formats a frame as a client `send` message (python-can style: hex length, unpadded hex bytes).
pub fn format_send(f: &Frame) -> String {
    let mut s = format!("< send {:03X} {:X} ", f.id(), f.len());
    for b in f.data() {
        s.push_str(&format!("{b:x} "));
    }
    s.push('>');
    s
}

/// Formats a frame as a server `frame` message with a timestamp.
pub fn format_frame(f: &Frame, t: Duration) -> String {
    let mut hex = String::with_capacity(16);
    for b in f.data() {
        hex.push_str(&format!("{b:02X}"));
    }
    format!(
        "< frame {:03X} {}.{:06} {} >",
        f.id(),
        t.as_secs(),
        t.subsec_micros(),
        hex
    )
}

/// Splits complete `< ... >` messages off the front of `buf`.
fn split_messages(buf: &mut String, out: &mut Vec<String>) {
    loop {
        let Some(start) = buf.find('<') else {
            buf.clear();
            return;
        };
        let Some(end) = buf[start..].find('>') else {
            if buf.len() > 4096 {
                buf.clear();
            } else if start > 0 {
                buf.drain(..start);
            }
            return;
        };
        out.push(buf[start..start + end + 1].to_owned());
        buf.drain(..start + end + 1);
    }
}

fn io(context: &'static str) -> impl FnOnce(std::io::Error) -> HwError {
    move |e| HwError::io(context, e)
}

/// A socketcand client transport (raw mode).
pub struct SocketcandBus {
    stream: TcpStream,
    buf: String,
    pending: std::collections::VecDeque<Frame>,
    origin: Instant,
    scratch: Vec<String>,
}

impl SocketcandBus {
    /// Connects to `addr` and opens `channel` in raw mode; the handshake must finish within `timeout`.
    pub fn connect(addr: SocketAddr, channel: &str, timeout: Duration) -> Result<Self, HwError> {
        let stream =
            TcpStream::connect_timeout(&addr, timeout).map_err(io("connecting to socketcand"))?;
        stream
            .set_nodelay(true)
            .map_err(io("setting TCP_NODELAY"))?;
        let mut bus = SocketcandBus {
            stream,
            buf: String::new(),
            pending: std::collections::VecDeque::with_capacity(256),
            origin: Instant::now(),
            scratch: Vec::new(),
        };
        bus.expect(Message::Hi, timeout)?;
        bus.write(&format!("< open {channel} >"))?;
        bus.expect(Message::Ok, timeout)?;
        bus.write("< rawmode >")?;
        bus.expect(Message::Ok, timeout)?;
        Ok(bus)
    }

    fn write(&mut self, s: &str) -> Result<(), HwError> {
        self.stream
            .write_all(s.as_bytes())
            .map_err(io("writing to socketcand"))
    }

    fn expect(&mut self, want: Message, timeout: Duration) -> Result<(), HwError> {
        let end = Instant::now() + timeout;
        loop {
            let mut msgs = Vec::new();
            split_messages(&mut self.buf, &mut msgs);
            let mut found = false;
            for m in msgs {
                let p = parse_message(&m);
                if found {
                    // Frames that arrived right behind the handshake reply are kept.
                    if let Message::Frame(f) = p {
                        self.pending.push_back(f);
                    }
                    continue;
                }
                if p == want {
                    found = true;
                    continue;
                }
                if p == Message::Error {
                    return Err(HwError::Socketcand {
                        detail: format!("server answered {m}"),
                    });
                }
            }
            if found {
                return Ok(());
            }
            let left = end.saturating_duration_since(Instant::now());
            if (left.is_zero() || !self.fill(left)?) && Instant::now() >= end {
                return Err(HwError::Socketcand {
                    detail: format!("no {want:?} within {timeout:?}"),
                });
            }
        }
    }

    /// Reads available bytes (waiting up to `timeout`; zero: only a look); false on timeout.
    ///
    /// The wait is poll(2) with a nanosecond timeout (ppoll on Linux), not a socket read
    /// timeout: `SO_RCVTIMEO` rounds up to the kernel's timer tick, so a 0.3-3 ms wait for the
    /// next SYNC deadline blocked about 8 ms on the CI kernel and the SYNC interval alternated
    /// 7-8 and 11-12 ms (std 3.6 ms at a 10 ms period). After poll reports the socket readable
    /// (data, end of stream or an error) the read returns at once.
    fn fill(&mut self, timeout: Duration) -> Result<bool, HwError> {
        let ts = Timespec {
            tv_sec: timeout.as_secs().min(i64::MAX as u64) as i64,
            tv_nsec: i64::from(timeout.subsec_nanos()),
        };
        let ready = loop {
            let mut fds = [PollFd::new(&self.stream, PollFlags::IN)];
            match rustix::event::poll(&mut fds, Some(&ts)) {
                Ok(n) => break n,
                Err(rustix::io::Errno::INTR) => continue,
                Err(e) => return Err(HwError::io("waiting for socketcand", e.into())),
            }
        };
        if ready == 0 {
            return Ok(false);
        }
        let mut b = [0u8; 4096];
        match self.stream.read(&mut b) {
            Ok(0) => Err(HwError::Socketcand {
                detail: "server closed the connection".to_owned(),
            }),
            Ok(n) => {
                self.buf.push_str(&String::from_utf8_lossy(&b[..n]));
                Ok(true)
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Ok(false)
            }
            Err(e) => Err(HwError::io("reading from socketcand", e)),
        }
    }

    fn parse_pending(&mut self) {
        let mut msgs = std::mem::take(&mut self.scratch);
        split_messages(&mut self.buf, &mut msgs);
        for m in msgs.drain(..) {
            if let Message::Frame(f) = parse_message(&m) {
                self.pending.push_back(f);
            }
        }
        self.scratch = msgs;
    }
}

impl CanTransport for SocketcandBus {
    fn send(&mut self, frame: &Frame) -> Result<(), HwError> {
        let s = format_send(frame);
        self.write(&s)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(f) = self.pending.pop_front() {
                return Ok(Some(f));
            }
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                // One look (a zero poll) so that a zero timeout still drains the socket.
                self.fill(Duration::ZERO)?;
                self.parse_pending();
                return Ok(self.pending.pop_front());
            }
            if self.fill(left)? {
                self.parse_pending();
            }
        }
    }

    fn now(&self) -> Duration {
        self.origin.elapsed()
    }
}

type Clients = Arc<Mutex<Vec<(usize, TcpStream)>>>;

/// A socketcand server on a loopback port: a virtual CAN bus whose nodes are its TCP clients and, optionally, an
/// attached [`SimNetwork`] stepped in real time. Stops (and joins its threads) on drop.
pub struct SocketcandHub {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    clients: Clients,
    sim: Option<Arc<Mutex<SimNetwork>>>,
    to_sim: Arc<Mutex<Option<mpsc::Sender<Frame>>>>,
    threads: Vec<JoinHandle<()>>,
    origin: Instant,
}

fn broadcast(clients: &Clients, from: Option<usize>, f: &Frame, t: Duration) {
    let msg = format_frame(f, t);
    if let Ok(mut cl) = clients.lock() {
        cl.retain_mut(|(id, s)| Some(*id) == from || s.write_all(msg.as_bytes()).is_ok());
    }
}

impl SocketcandHub {
    /// Binds `bind` (must be a loopback address, e.g. `127.0.0.1:0`) and serves bus `channel`.
    pub fn bind(bind: &str, channel: &str) -> Result<Self, HwError> {
        let listener = TcpListener::bind(bind).map_err(io("binding the socketcand hub"))?;
        let addr = listener
            .local_addr()
            .map_err(io("socketcand hub address"))?;
        if !addr.ip().is_loopback() {
            return Err(HwError::InvalidConfig {
                field: "bind".to_owned(),
                value: addr.to_string(),
                constraint: "the hub only serves loopback addresses",
            });
        }
        listener
            .set_nonblocking(true)
            .map_err(io("socketcand hub nonblocking"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let clients: Clients = Arc::new(Mutex::new(Vec::new()));
        let to_sim: Arc<Mutex<Option<mpsc::Sender<Frame>>>> = Arc::new(Mutex::new(None));
        let origin = Instant::now();
        let channel = channel.to_owned();
        let (st, cl, ts) = (Arc::clone(&stop), Arc::clone(&clients), Arc::clone(&to_sim));
        let accept = std::thread::spawn(move || {
            let mut next_id = 0usize;
            let mut readers = Vec::new();
            while !st.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((stream, _)) => {
                        next_id += 1;
                        let id = next_id;
                        let (st2, cl2, ts2, ch) = (
                            Arc::clone(&st),
                            Arc::clone(&cl),
                            Arc::clone(&ts),
                            channel.clone(),
                        );
                        readers.push(std::thread::spawn(move || {
                            let _ = serve_client(id, stream, &ch, &st2, &cl2, &ts2, origin);
                        }));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(2)),
                }
            }
            for r in readers {
                let _ = r.join();
            }
        });
        Ok(SocketcandHub {
            addr,
            stop,
            clients,
            sim: None,
            to_sim,
            threads: vec![accept],
            origin,
        })
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Attaches a simulated network that is stepped in real time (1 ms): every client frame reaches the drives,
    /// and every drive frame reaches all clients. At most one network.
    pub fn attach_sim(&mut self, sim: SimNetwork) {
        let sim = Arc::new(Mutex::new(sim));
        let (tx, rx) = mpsc::channel::<Frame>();
        if let Ok(mut g) = self.to_sim.lock() {
            *g = Some(tx);
        }
        let (st, cl, s2) = (
            Arc::clone(&self.stop),
            Arc::clone(&self.clients),
            Arc::clone(&sim),
        );
        let origin = self.origin;
        self.threads.push(std::thread::spawn(move || {
            let start_virtual = s2.lock().map(|s| s.now()).unwrap_or_default();
            let start = Instant::now();
            while !st.load(Ordering::Relaxed) {
                let mut out = Vec::new();
                if let Ok(mut s) = s2.lock() {
                    s.advance_to(start_virtual + start.elapsed());
                    while let Ok(f) = rx.try_recv() {
                        s.inject(&f);
                    }
                    while let Some(f) = s.pop_ready() {
                        out.push(f);
                    }
                }
                for f in &out {
                    broadcast(&cl, None, f, origin.elapsed());
                }
                std::thread::sleep(Duration::from_micros(500));
            }
        }));
        self.sim = Some(sim);
    }

    /// Runs `f` on the attached simulated network (None when there is none).
    pub fn with_sim<R>(&self, f: impl FnOnce(&mut SimNetwork) -> R) -> Option<R> {
        let sim = self.sim.as_ref()?;
        let mut g = sim.lock().ok()?;
        Some(f(&mut g))
    }

    /// Number of connected clients.
    pub fn clients(&self) -> usize {
        self.clients.lock().map_or(0, |c| c.len())
    }
}

fn serve_client(
    id: usize,
    stream: TcpStream,
    channel: &str,
    stop: &AtomicBool,
    clients: &Clients,
    to_sim: &Mutex<Option<mpsc::Sender<Frame>>>,
    origin: Instant,
) -> Result<(), HwError> {
    stream
        .set_nonblocking(false)
        .map_err(io("client blocking"))?;
    stream.set_nodelay(true).map_err(io("client nodelay"))?;
    stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .map_err(io("client read timeout"))?;
    let mut w = stream
        .try_clone()
        .map_err(io("cloning the client stream"))?;
    let mut r = stream;
    w.write_all(b"< hi >").map_err(io("greeting"))?;
    let mut buf = String::new();
    let mut msgs = Vec::new();
    let mut raw = false;
    let mut opened = false;
    let mut b = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        match r.read(&mut b) {
            Ok(0) => break,
            Ok(n) => buf.push_str(&String::from_utf8_lossy(&b[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(_) => break,
        }
        split_messages(&mut buf, &mut msgs);
        for m in msgs.drain(..) {
            match parse_message(&m) {
                Message::Open(ch) if !opened => {
                    if ch == channel {
                        opened = true;
                        w.write_all(b"< ok >").map_err(io("ok"))?;
                    } else {
                        w.write_all(b"< error could not open bus >")
                            .map_err(io("error"))?;
                    }
                }
                Message::RawMode if opened && !raw => {
                    // Confirm and join the bus under the clients lock: no frame can overtake the `< ok >`
                    // (python-can compares the reply exactly), and none sent after it is missed.
                    let mut c = clients.lock().map_err(|_| HwError::Socketcand {
                        detail: "hub state poisoned".to_owned(),
                    })?;
                    w.write_all(b"< ok >").map_err(io("ok"))?;
                    c.push((id, w.try_clone().map_err(io("cloning the client stream"))?));
                    raw = true;
                }
                Message::Frame(f) if raw => {
                    broadcast(clients, Some(id), &f, origin.elapsed());
                    if let Ok(g) = to_sim.lock()
                        && let Some(tx) = g.as_ref()
                    {
                        let _ = tx.send(f);
                    }
                }
                _ => {}
            }
        }
    }
    if let Ok(mut c) = clients.lock() {
        c.retain(|(i, _)| *i != id);
    }
    Ok(())
}

impl Drop for SocketcandHub {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_messages() {
        let f = Frame::new(0x601, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]).unwrap();
        assert_eq!(format_send(&f), "< send 601 8 40 18 10 1 0 0 0 0 >");
        assert_eq!(
            parse_message("< send 601 8 40 18 10 1 0 0 0 0 >"),
            Message::Frame(f)
        );
        assert_eq!(
            format_frame(&f, Duration::from_micros(1_000_002)),
            "< frame 601 1.000002 4018100100000000 >"
        );
        assert_eq!(
            parse_message("< frame 601 1.000002 4018100100000000 >"),
            Message::Frame(f)
        );
        let sync = Frame::new(0x80, &[]).unwrap();
        assert_eq!(
            format_frame(&sync, Duration::ZERO),
            "< frame 080 0.000000  >"
        );
        assert_eq!(
            parse_message("< frame 080 0.000000  >"),
            Message::Frame(sync)
        );
        assert_eq!(parse_message("< hi >"), Message::Hi);
        assert_eq!(parse_message("< ok >"), Message::Ok);
        assert_eq!(parse_message("< open can0 >"), Message::Open("can0".into()));
        assert_eq!(parse_message("< rawmode >"), Message::RawMode);
        // Extended ids, bad hex, wrong lengths: ignored, never a panic.
        for bad in [
            "< frame 00000601 1.0 00 >",
            "< send 601 2 1 >",
            "< send 601 9 1 2 3 4 5 6 7 8 9 >",
            "< frame 601 1.0 0G >",
            "< frame 601 1.0 012 >",
            "< send zz 1 1 >",
            "<>",
            "< send 6ä1 1 1 >",
            "< frame 6ä1 1 00 >",
            "< frame 601 1 ää >",
        ] {
            assert_eq!(parse_message(bad), Message::Other, "{bad}");
        }
    }

    #[test]
    fn splitter_handles_partial_messages() {
        let mut b = String::from("junk< hi >< ok ><frame 1");
        let mut out = Vec::new();
        split_messages(&mut b, &mut out);
        assert_eq!(out, vec!["< hi >".to_owned(), "< ok >".to_owned()]);
        assert_eq!(b, "<frame 1");
    }

    #[test]
    fn hub_relays_between_clients_and_serves_the_sim() {
        let mut hub = SocketcandHub::bind("127.0.0.1:0", "can0").unwrap();
        assert!(SocketcandBus::connect(hub.addr(), "can1", Duration::from_secs(2)).is_err());
        let mut a = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(2)).unwrap();
        let mut b = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(2)).unwrap();
        let f = Frame::new(0x123, &[1, 2, 3]).unwrap();
        a.send(&f).unwrap();
        assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), Some(f));
        assert_eq!(
            a.recv(Duration::from_millis(50)).unwrap(),
            None,
            "no echo to the sender"
        );
        let cfg = crate::HardwareConfig::six_axis_example(crate::InterfaceConfig::Sim);
        hub.attach_sim(SimNetwork::from_config(&cfg).unwrap());
        // Drives boot after 5 ms of real time; then an SDO upload of 0x1018:01 over TCP.
        std::thread::sleep(Duration::from_millis(30));
        while a.recv(Duration::from_millis(10)).unwrap().is_some() {}
        a.send(&crate::canopen::sdo::upload_request(2, 0x1018, 1))
            .unwrap();
        let end = Instant::now() + Duration::from_secs(2);
        loop {
            let r = a.recv(Duration::from_millis(100)).unwrap();
            if let Some(r) = r
                && r.id() == 0x582
            {
                assert_eq!(r.data(), &[0x43, 0x18, 0x10, 0x01, 0xFB, 0, 0, 0]);
                break;
            }
            assert!(Instant::now() < end, "no SDO answer");
        }
        assert_eq!(hub.with_sim(|s| s.drives().len()), Some(6));
    }
}

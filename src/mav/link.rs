//! Link addresses and transports: UDP (in/out), TCP (out/in) and serial, one background reader and
//! one writer task per link, frames fanned out to subscribers over a broadcast channel.
//!
//! Address forms are those MAVProxy and MAVSDK users know:
//! `udpin:HOST:PORT` (listen; MAVProxy also writes `udp:`), `udpout:HOST:PORT` (send to),
//! `tcpout:HOST:PORT` (connect; also `tcp:`), `tcpin:HOST:PORT` (accept one client),
//! `serial:DEVICE:BAUD`. The MAVSDK spellings with `://` (`udpin://0.0.0.0:14540`,
//! `serial:///dev/ttyACM0:57600`) are accepted too.
//!
//! A `udpin` link answers whoever spoke to it last (as PX4 and MAVProxy do); before anyone spoke,
//! outgoing frames are dropped and counted in [`LinkStats::dropped_no_peer`].

use std::collections::VecDeque;
use std::fmt;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mavlink::MavHeader;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::frame::{encode_v2, DecodeStats, Decoder, Frame};
pub use super::impair::Impairment;
use super::impair::{raw_msg_id, Direction, LossPattern};
use super::signing::{Signer, SigningKey, Verifier};
use super::tlog::{TlogError, TlogSink};
use super::MavMessage;

/// Where a link goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkAddress {
    /// Listen for UDP on HOST:PORT and answer the last sender.
    UdpIn(String),
    /// Send UDP to HOST:PORT from an ephemeral local port.
    UdpOut(String),
    /// Connect over TCP to HOST:PORT.
    TcpOut(String),
    /// Accept one TCP client on HOST:PORT.
    TcpIn(String),
    /// A serial device at a baud rate.
    Serial {
        /// Device path, e.g. `/dev/ttyACM0`.
        device: String,
        /// Baud rate, e.g. 57600 or 921600.
        baud: u32,
    },
}

/// Errors of address parsing and of the link itself.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The address string is not one of the accepted forms.
    #[error("bad link address {0:?}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE:BAUD")]
    BadAddress(String),
    /// Opening the socket or device failed.
    #[error("cannot open {address}: {source}")]
    Open {
        /// The address.
        address: String,
        /// Why.
        source: std::io::Error,
    },
    /// The serial port could not be opened.
    #[error("cannot open serial port {device}: {reason}")]
    Serial {
        /// Device path.
        device: String,
        /// Why.
        reason: String,
    },
    /// The tlog could not be created.
    #[error(transparent)]
    Tlog(#[from] TlogError),
    /// Nothing arrived within the timeout.
    #[error("no matching message within {0:?}")]
    Timeout(Duration),
    /// The link's tasks have stopped (socket closed or link dropped).
    #[error("link closed")]
    Closed,
}

fn host_port(s: &str) -> Option<String> {
    let s = s.trim_start_matches("//");
    let (host, port) = s.rsplit_once(':')?;
    port.parse::<u16>().ok()?;
    let host = if host.is_empty() { "0.0.0.0" } else { host };
    Some(format!("{host}:{port}"))
}

impl FromStr for LinkAddress {
    type Err = LinkError;
    fn from_str(s: &str) -> Result<Self, LinkError> {
        let bad = || LinkError::BadAddress(s.to_owned());
        let (scheme, rest) = s.split_once(':').ok_or_else(bad)?;
        Ok(match scheme {
            "udpin" | "udp" => Self::UdpIn(host_port(rest).ok_or_else(bad)?),
            "udpout" => Self::UdpOut(host_port(rest).ok_or_else(bad)?),
            "tcpout" | "tcp" => Self::TcpOut(host_port(rest).ok_or_else(bad)?),
            "tcpin" => Self::TcpIn(host_port(rest).ok_or_else(bad)?),
            "serial" => {
                let rest = rest.strip_prefix("//").unwrap_or(rest);
                let (dev, baud) = rest.rsplit_once(':').ok_or_else(bad)?;
                let baud = baud.parse().map_err(|_| bad())?;
                if dev.is_empty() {
                    return Err(bad());
                }
                Self::Serial {
                    device: dev.to_owned(),
                    baud,
                }
            }
            _ => return Err(bad()),
        })
    }
}

impl fmt::Display for LinkAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::TcpOut(a) => write!(f, "tcpout:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

/// Signing policy of one link.
#[derive(Debug, Clone, Default)]
pub enum Signing {
    /// No signing: frames go out unsigned; incoming signatures are not checked.
    #[default]
    Off,
    /// Sign every outgoing frame and drop (and count) every incoming frame that is unsigned,
    /// wrongly signed or replayed.
    Required(SigningKey),
}

/// Whom a `udpin` link answers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum UdpPeer {
    /// Whoever sent the last datagram (MAVProxy, ArduPilot).
    #[default]
    Last,
    /// The first sender, for good (PX4, per shared/NOTES.md): a companion should keep a fixed port.
    First,
}

impl FromStr for UdpPeer {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "last" => Ok(Self::Last),
            "first" => Ok(Self::First),
            _ => Err(format!("expected first or last, got {s:?}")),
        }
    }
}

/// Everything needed to open a link.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// Where to connect.
    pub address: LinkAddress,
    /// Our system id in outgoing headers (changeable later with [`Link::set_identity`]).
    pub system_id: u8,
    /// Our component id in outgoing headers.
    pub component_id: u8,
    /// Signing policy.
    pub signing: Signing,
    /// MAVLink 2 signature link id of our outgoing frames.
    pub link_id: u8,
    /// Record every frame in and out to this `.tlog`.
    pub tlog: Option<PathBuf>,
    /// Loss and latency to apply (none by default).
    pub impairment: Impairment,
    /// Whom a `udpin` link answers (default: the last sender).
    pub udp_peer: UdpPeer,
}

impl LinkConfig {
    /// A config with component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), system id 1 until the
    /// autopilot's id is known, no signing, no tlog.
    pub fn new(address: LinkAddress) -> Self {
        Self {
            address,
            system_id: 1,
            component_id: super::COMPANION_COMPONENT_ID,
            signing: Signing::Off,
            link_id: 0,
            tlog: None,
            impairment: Impairment::default(),
            udp_peer: UdpPeer::Last,
        }
    }
}

/// A frame as received, with its arrival time.
#[derive(Debug, Clone)]
pub struct Received {
    /// The frame.
    pub frame: Frame,
    /// When the reader task decoded it.
    pub at: Instant,
}

/// Counters of one link. Monotonic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Decoder counters (frames in, garbage, CRC errors, unknown, bad signatures, ...).
    pub rx: DecodeStats,
    /// Frames written to the transport.
    pub frames_out: u64,
    /// Frames lost by the configured impairment (both ways).
    pub impaired_dropped: u64,
    /// Outgoing frames dropped because a udpin link had no peer yet.
    pub dropped_no_peer: u64,
    /// Frames a slow subscriber missed (broadcast lag).
    pub subscriber_lagged: u64,
}

#[derive(Debug, Default)]
struct Counters {
    frames_out: AtomicU64,
    impaired_dropped: AtomicU64,
    dropped_no_peer: AtomicU64,
    subscriber_lagged: AtomicU64,
}

#[derive(Debug)]
struct Inner {
    tx: mpsc::Sender<Outgoing>,
    frames: broadcast::Sender<Arc<Received>>,
    rx_stats: watch::Receiver<DecodeStats>,
    counters: Arc<Counters>,
    system_id: Arc<AtomicU8>,
    component_id: Arc<AtomicU8>,
    local_addr: Option<SocketAddr>,
    tasks: Vec<JoinHandle<()>>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

#[derive(Debug)]
enum Outgoing {
    Msg(Box<MavMessage>),
    Raw(Vec<u8>),
}

/// An open link; clone it freely (clones share the link, which closes when the last one drops).
#[derive(Debug, Clone)]
pub struct Link {
    inner: Arc<Inner>,
}

enum Transport {
    Udp {
        sock: Arc<UdpSocket>,
        fixed_peer: Option<SocketAddr>,
    },
    Stream {
        read: Box<dyn AsyncRead + Unpin + Send>,
        write: Box<dyn AsyncWrite + Unpin + Send>,
    },
}

async fn resolve(addr: &str) -> Result<SocketAddr, LinkError> {
    let open = |source| LinkError::Open {
        address: addr.to_owned(),
        source,
    };
    tokio::net::lookup_host(addr)
        .await
        .map_err(open)?
        .next()
        .ok_or_else(|| {
            open(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no address",
            ))
        })
}

async fn open_transport(a: &LinkAddress) -> Result<(Transport, Option<SocketAddr>), LinkError> {
    let open = |source| LinkError::Open {
        address: a.to_string(),
        source,
    };
    Ok(match a {
        LinkAddress::UdpIn(hp) => {
            let sock = UdpSocket::bind(resolve(hp).await?).await.map_err(open)?;
            let local = sock.local_addr().ok();
            (
                Transport::Udp {
                    sock: Arc::new(sock),
                    fixed_peer: None,
                },
                local,
            )
        }
        LinkAddress::UdpOut(hp) => {
            let peer = resolve(hp).await?;
            let bind: SocketAddr = if peer.is_ipv4() {
                "0.0.0.0:0".parse().expect("literal")
            } else {
                "[::]:0".parse().expect("literal")
            };
            let sock = UdpSocket::bind(bind).await.map_err(open)?;
            let local = sock.local_addr().ok();
            (
                Transport::Udp {
                    sock: Arc::new(sock),
                    fixed_peer: Some(peer),
                },
                local,
            )
        }
        LinkAddress::TcpOut(hp) => {
            let s = TcpStream::connect(resolve(hp).await?).await.map_err(open)?;
            let _ = s.set_nodelay(true);
            let local = s.local_addr().ok();
            let (r, w) = s.into_split();
            (
                Transport::Stream {
                    read: Box::new(r),
                    write: Box::new(w),
                },
                local,
            )
        }
        LinkAddress::TcpIn(hp) => {
            let l = TcpListener::bind(resolve(hp).await?).await.map_err(open)?;
            let local = l.local_addr().ok();
            // Accept lazily so the caller gets the bound port at once.
            let (r, w) = tokio::io::duplex(64 * 1024);
            let (mut dr, mut dw) = tokio::io::split(r);
            tokio::spawn(async move {
                if let Ok((s, _)) = l.accept().await {
                    let _ = s.set_nodelay(true);
                    let (mut sr, mut sw) = s.into_split();
                    tokio::select! {
                        _ = tokio::io::copy(&mut sr, &mut dw) => {}
                        _ = tokio::io::copy(&mut dr, &mut sw) => {}
                    }
                }
            });
            let (rr, ww) = tokio::io::split(w);
            (
                Transport::Stream {
                    read: Box::new(rr),
                    write: Box::new(ww),
                },
                local,
            )
        }
        LinkAddress::Serial { device, baud } => {
            use tokio_serial::SerialPortBuilderExt;
            let port = tokio_serial::new(device, *baud)
                .open_native_async()
                .map_err(|e| LinkError::Serial {
                    device: device.clone(),
                    reason: e.to_string(),
                })?;
            let (r, w) = tokio::io::split(port);
            (
                Transport::Stream {
                    read: Box::new(r),
                    write: Box::new(w),
                },
                None,
            )
        }
    })
}

impl Link {
    /// Open the transport and start the reader and writer tasks. Must run inside a tokio runtime.
    pub async fn open(cfg: LinkConfig) -> Result<Self, LinkError> {
        let (transport, local_addr) = open_transport(&cfg.address).await?;
        let tlog = cfg.tlog.as_deref().map(TlogSink::create).transpose()?;
        let (tx, out_rx) = mpsc::channel::<Outgoing>(256);
        let (frames, _) = broadcast::channel(1024);
        let (stats_tx, rx_stats) = watch::channel(DecodeStats::default());
        let counters = Arc::new(Counters::default());
        let system_id = Arc::new(AtomicU8::new(cfg.system_id));
        let component_id = Arc::new(AtomicU8::new(cfg.component_id));
        let mut decoder = Decoder::default();
        let mut signer = None;
        if let Signing::Required(key) = &cfg.signing {
            decoder = decoder.with_verifier(Verifier::new(key.clone()));
            signer = Some(Signer::new(key.clone(), cfg.link_id));
        }
        let (peer_tx, peer_rx) = watch::channel::<Option<SocketAddr>>(None);
        let imp = cfg.impairment;
        let (mut read_half, write_half): (ReadSide, WriteSide) = match transport {
            Transport::Udp { sock, fixed_peer } => {
                let _ = peer_tx.send(fixed_peer);
                (
                    ReadSide::Udp(sock.clone(), fixed_peer.is_none().then_some(cfg.udp_peer)),
                    WriteSide::Udp(sock, peer_rx),
                )
            }
            Transport::Stream { read, write } => (ReadSide::Stream(read), WriteSide::Stream(write)),
        };
        let reader = {
            let frames = frames.clone();
            let counters = counters.clone();
            let tlog = tlog.clone();
            tokio::spawn(async move {
                let mut delay: VecDeque<(Instant, Arc<Received>)> = VecDeque::new();
                let mut loss = LossPattern::new(&imp, Direction::Incoming);
                let mut buf = vec![0u8; 65536];
                loop {
                    let next_due = delay.front().map(|(t, _)| *t);
                    // biased: a fixed branch order, so that a seeded lockstep run is repeatable
                    let got = tokio::select! {
                        biased;
                        r = read_half.read(&mut buf, &peer_tx) => r,
                        _ = sleep_until_opt(next_due) => {
                            while let Some((t, _)) = delay.front() {
                                if *t > Instant::now() { break; }
                                let (_, f) = delay.pop_front().expect("front");
                                let _ = frames.send(f);
                            }
                            continue;
                        }
                    };
                    let Some((n, datagram)) = got else { return };
                    let decoded = decoder.push(&buf[..n]);
                    if datagram {
                        decoder.end_datagram();
                    }
                    let _ = stats_tx.send(decoder.stats());
                    for frame in decoded {
                        // Impairment acts "on the wire": a lost frame never reaches the log.
                        if loss.lose(raw_msg_id(&frame.raw)) {
                            counters.impaired_dropped.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        if let Some(t) = &tlog {
                            t.record(&frame.raw);
                        }
                        let r = Arc::new(Received {
                            frame,
                            at: Instant::now(),
                        });
                        if imp.latency.is_zero() {
                            let _ = frames.send(r);
                        } else {
                            delay.push_back((Instant::now() + imp.latency, r));
                        }
                    }
                }
            })
        };
        let writer = {
            let counters = counters.clone();
            let system_id = system_id.clone();
            let component_id = component_id.clone();
            tokio::spawn(writer_task(
                out_rx,
                write_half,
                signer,
                tlog,
                counters,
                system_id,
                component_id,
                imp,
            ))
        };
        Ok(Self {
            inner: Arc::new(Inner {
                tx,
                frames,
                rx_stats,
                counters,
                system_id,
                component_id,
                local_addr,
                tasks: vec![reader, writer],
            }),
        })
    }

    /// Queue a message for sending (MAVLink 2, our ids, next sequence number, signed if required).
    pub async fn send(&self, msg: MavMessage) -> Result<(), LinkError> {
        self.inner
            .tx
            .send(Outgoing::Msg(Box::new(msg)))
            .await
            .map_err(|_| LinkError::Closed)
    }

    /// Send raw bytes as they are (fault injection: garbage, hand-made frames).
    pub async fn send_raw(&self, bytes: Vec<u8>) -> Result<(), LinkError> {
        self.inner
            .tx
            .send(Outgoing::Raw(bytes))
            .await
            .map_err(|_| LinkError::Closed)
    }

    /// A new receiver of every frame decoded from now on.
    pub fn subscribe(&self) -> Subscription {
        Subscription {
            rx: self.inner.frames.subscribe(),
            counters: self.inner.counters.clone(),
        }
    }

    /// Set the system and component id of outgoing frames.
    pub fn set_identity(&self, system_id: u8, component_id: u8) {
        self.inner.system_id.store(system_id, Ordering::Relaxed);
        self.inner
            .component_id
            .store(component_id, Ordering::Relaxed);
    }

    /// Our (system id, component id).
    pub fn identity(&self) -> (u8, u8) {
        (
            self.inner.system_id.load(Ordering::Relaxed),
            self.inner.component_id.load(Ordering::Relaxed),
        )
    }

    /// The local socket address (UDP and TCP links), e.g. to learn an ephemeral port.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.inner.local_addr
    }

    /// Counters so far.
    pub fn stats(&self) -> LinkStats {
        let c = &self.inner.counters;
        LinkStats {
            rx: *self.inner.rx_stats.borrow(),
            frames_out: c.frames_out.load(Ordering::Relaxed),
            impaired_dropped: c.impaired_dropped.load(Ordering::Relaxed),
            dropped_no_peer: c.dropped_no_peer.load(Ordering::Relaxed),
            subscriber_lagged: c.subscriber_lagged.load(Ordering::Relaxed),
        }
    }
}

async fn sleep_until_opt(t: Option<Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

enum ReadSide {
    /// Socket, and how the peer follows senders (udpin); `None` for a fixed peer (udpout).
    Udp(Arc<UdpSocket>, Option<UdpPeer>),
    Stream(Box<dyn AsyncRead + Unpin + Send>),
}

impl ReadSide {
    /// Read some bytes; `None` when the transport is closed. The bool says "a whole datagram".
    async fn read(
        &mut self,
        buf: &mut [u8],
        peer: &watch::Sender<Option<SocketAddr>>,
    ) -> Option<(usize, bool)> {
        match self {
            ReadSide::Udp(sock, follow) => loop {
                match sock.recv_from(buf).await {
                    Ok((n, from)) => {
                        let current = *peer.borrow();
                        let take = match follow {
                            Some(UdpPeer::Last) => current != Some(from),
                            Some(UdpPeer::First) => current.is_none(),
                            None => false,
                        };
                        if take {
                            let _ = peer.send(Some(from));
                        }
                        return Some((n, true));
                    }
                    // ICMP port-unreachable from an earlier send shows up here on Linux: not fatal.
                    Err(_) => tokio::time::sleep(Duration::from_millis(5)).await,
                }
            },
            ReadSide::Stream(r) => match r.read(buf).await {
                Ok(0) | Err(_) => None,
                Ok(n) => Some((n, false)),
            },
        }
    }
}

enum WriteSide {
    Udp(Arc<UdpSocket>, watch::Receiver<Option<SocketAddr>>),
    Stream(Box<dyn AsyncWrite + Unpin + Send>),
}

impl WriteSide {
    async fn write(&mut self, bytes: &[u8], counters: &Counters) -> bool {
        match self {
            WriteSide::Udp(sock, peer) => {
                let to = *peer.borrow();
                match to {
                    Some(to) => {
                        if sock.send_to(bytes, to).await.is_ok() {
                            counters.frames_out.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    None => {
                        counters.dropped_no_peer.fetch_add(1, Ordering::Relaxed);
                    }
                }
                true
            }
            WriteSide::Stream(w) => {
                let ok = w.write_all(bytes).await.is_ok() && w.flush().await.is_ok();
                if ok {
                    counters.frames_out.fetch_add(1, Ordering::Relaxed);
                }
                ok
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
async fn writer_task(
    mut rx: mpsc::Receiver<Outgoing>,
    mut out: WriteSide,
    mut signer: Option<Signer>,
    tlog: Option<TlogSink>,
    counters: Arc<Counters>,
    system_id: Arc<AtomicU8>,
    component_id: Arc<AtomicU8>,
    imp: Impairment,
) {
    let mut seq: u8 = 0;
    let mut delay: VecDeque<(Instant, Vec<u8>)> = VecDeque::new();
    let mut loss = LossPattern::new(&imp, Direction::Outgoing);
    loop {
        let next_due = delay.front().map(|(t, _)| *t);
        let item = tokio::select! {
            biased; // fixed order: a lockstep run is repeatable
            m = rx.recv() => match m { Some(m) => m, None => return },
            _ = sleep_until_opt(next_due) => {
                while let Some((t, _)) = delay.front() {
                    if *t > Instant::now() { break; }
                    let (_, b) = delay.pop_front().expect("front");
                    if !out.write(&b, &counters).await { return; }
                }
                continue;
            }
        };
        let bytes = match item {
            Outgoing::Msg(msg) => {
                let header = MavHeader {
                    system_id: system_id.load(Ordering::Relaxed) as u32,
                    component_id: component_id.load(Ordering::Relaxed),
                    sequence: seq,
                };
                seq = seq.wrapping_add(1);
                encode_v2(header, &msg, signer.as_mut())
            }
            Outgoing::Raw(b) => b,
        };
        if loss.lose(raw_msg_id(&bytes)) {
            counters.impaired_dropped.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        if let Some(t) = &tlog {
            t.record(&bytes);
        }
        if imp.latency.is_zero() {
            if !out.write(&bytes, &counters).await {
                return;
            }
        } else {
            delay.push_back((Instant::now() + imp.latency, bytes));
        }
    }
}

/// One subscriber's view of the incoming frames.
#[derive(Debug)]
pub struct Subscription {
    rx: broadcast::Receiver<Arc<Received>>,
    counters: Arc<Counters>,
}

impl Subscription {
    /// The next frame, or [`LinkError::Timeout`]. Frames missed by lagging are counted, not fatal.
    pub async fn recv(&mut self, timeout: Duration) -> Result<Arc<Received>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            match tokio::time::timeout_at(deadline, self.rx.recv()).await {
                Err(_) => return Err(LinkError::Timeout(timeout)),
                Ok(Ok(r)) => return Ok(r),
                Ok(Err(broadcast::error::RecvError::Lagged(n))) => {
                    self.counters
                        .subscriber_lagged
                        .fetch_add(n, Ordering::Relaxed);
                }
                Ok(Err(broadcast::error::RecvError::Closed)) => return Err(LinkError::Closed),
            }
        }
    }

    /// The first frame for which `f` returns `Some`, within `timeout` in total.
    pub async fn recv_map<T>(
        &mut self,
        timeout: Duration,
        mut f: impl FnMut(&Received) -> Option<T>,
    ) -> Result<T, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let r = self.recv(left).await.map_err(|e| match e {
                LinkError::Timeout(_) => LinkError::Timeout(timeout),
                e => e,
            })?;
            if let Some(t) = f(&r) {
                return Ok(t);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_usual_forms() {
        let p = |s: &str| s.parse::<LinkAddress>().unwrap();
        assert_eq!(
            p("udpin:0.0.0.0:14540"),
            LinkAddress::UdpIn("0.0.0.0:14540".into())
        );
        assert_eq!(
            p("udp:127.0.0.1:14550"),
            LinkAddress::UdpIn("127.0.0.1:14550".into())
        );
        assert_eq!(
            p("udpin://:14540"),
            LinkAddress::UdpIn("0.0.0.0:14540".into())
        );
        assert_eq!(
            p("udpout:10.0.0.2:14580"),
            LinkAddress::UdpOut("10.0.0.2:14580".into())
        );
        assert_eq!(
            p("tcpout:localhost:5760"),
            LinkAddress::TcpOut("localhost:5760".into())
        );
        assert_eq!(
            p("tcp:127.0.0.1:5760"),
            LinkAddress::TcpOut("127.0.0.1:5760".into())
        );
        assert_eq!(
            p("serial:/dev/ttyACM0:57600"),
            LinkAddress::Serial {
                device: "/dev/ttyACM0".into(),
                baud: 57600
            }
        );
        assert_eq!(
            p("serial:///dev/ttyUSB0:921600"),
            LinkAddress::Serial {
                device: "/dev/ttyUSB0".into(),
                baud: 921600
            }
        );
        for bad in [
            "",
            "udpin",
            "udpin:host",
            "udpin:h:99999",
            "foo:a:1",
            "serial:/dev/x:fast",
            "serial::9600",
        ] {
            assert!(bad.parse::<LinkAddress>().is_err(), "{bad}");
        }
        assert_eq!(p("udpout:1.2.3.4:5").to_string(), "udpout:1.2.3.4:5");
    }
}

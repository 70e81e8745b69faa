//! Where packets come from: a packet capture (classic pcap, as VeloView and tcpdump
//! write it) or a UDP socket bound to the sensor's data port.
//!
//! Both hand out the UDP payloads addressed to one port with the time each arrived
//! (the capture's stamp, or this machine's clock); neither decodes them.

use std::fs::File;
use std::io::BufReader;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Why packets could not be read. Each names the file or address.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The capture could not be opened or read.
    #[error("{path}: {reason}")]
    Capture {
        /// The capture file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The socket could not be bound.
    #[error("cannot listen on UDP {addr}: {reason}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why, in words.
        reason: String,
    },
    /// Receiving failed.
    #[error("receiving on UDP {addr}: {source}")]
    Receive {
        /// The address.
        addr: SocketAddr,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

/// The UDP payloads to one port in a classic pcap file, in capture order, with their
/// capture times in seconds. Frames that are not UDP over IPv4 to that port (position
/// packets, ARP, anything else) are passed over.
pub struct Capture {
    path: PathBuf,
    reader: pcap_file::pcap::PcapReader<BufReader<File>>,
    link: Link,
    port: u16,
}

/// What a capture's frames start with.
#[derive(Clone, Copy, Debug)]
enum Link {
    /// 14-byte Ethernet header (an 802.1Q tag adds 4).
    Ethernet,
    /// Linux "cooked" capture: a 16-byte header.
    LinuxSll,
    /// The IP header itself.
    Raw,
}

impl Capture {
    /// Opens `path`, keeping the payloads sent to UDP port `port`.
    pub fn open(path: &Path, port: u16) -> Result<Capture, SourceError> {
        let bad = |reason: String| SourceError::Capture {
            path: path.into(),
            reason,
        };
        let file = File::open(path).map_err(|e| bad(e.to_string()))?;
        // A bounded read buffer: memory does not follow the file.
        let reader = pcap_file::pcap::PcapReader::with_capacity(BufReader::new(file), 1 << 20)
            .map_err(|e| {
                bad(format!(
                    "not a pcap capture ({e}); pcapng is not read, save as pcap"
                ))
            })?;
        use pcap_file::DataLink;
        let link = match reader.header().datalink {
            DataLink::ETHERNET => Link::Ethernet,
            DataLink::LINUX_SLL => Link::LinuxSll,
            DataLink::RAW | DataLink::IPV4 => Link::Raw,
            other => {
                return Err(bad(format!(
                    "its frames are {other:?}; only Ethernet, Linux cooked and raw IP captures are read"
                )));
            }
        };
        Ok(Capture {
            path: path.into(),
            reader,
            link,
            port,
        })
    }

    /// The next payload to the port and its capture time (seconds), or `None` at the end.
    pub fn next_payload(&mut self) -> Result<Option<(f64, Vec<u8>)>, SourceError> {
        loop {
            let Some(frame) = self.reader.next_packet() else {
                return Ok(None);
            };
            let frame = frame.map_err(|e| SourceError::Capture {
                path: self.path.clone(),
                reason: format!("a damaged or truncated record ({e})"),
            })?;
            if let Some(payload) = udp_payload(frame.data(), self.link, self.port) {
                return Ok(Some((frame.timestamp().as_secs_f64(), payload.to_vec())));
            }
        }
    }
}

/// The UDP payload of `frame` if it is UDP over IPv4 to `port`.
fn udp_payload(frame: &[u8], link: Link, port: u16) -> Option<&[u8]> {
    let ip = match link {
        Link::Ethernet => {
            let mut at = 12;
            let mut ethertype = u16::from_be_bytes([*frame.get(at)?, *frame.get(at + 1)?]);
            if ethertype == 0x8100 {
                at += 4;
                ethertype = u16::from_be_bytes([*frame.get(at)?, *frame.get(at + 1)?]);
            }
            (ethertype == 0x0800).then_some(())?;
            frame.get(at + 2..)?
        }
        Link::LinuxSll => {
            (u16::from_be_bytes([*frame.get(14)?, *frame.get(15)?]) == 0x0800).then_some(())?;
            frame.get(16..)?
        }
        Link::Raw => frame,
    };
    let version_ihl = *ip.first()?;
    (version_ihl >> 4 == 4 && *ip.get(9)? == 17).then_some(())?;
    // A fragment carries no whole datagram: sensors never fragment theirs.
    let flags_offset = u16::from_be_bytes([*ip.get(6)?, *ip.get(7)?]);
    (flags_offset & 0x3FFF == 0).then_some(())?;
    let udp = ip.get(usize::from(version_ihl & 0x0F) * 4..)?;
    (u16::from_be_bytes([*udp.get(2)?, *udp.get(3)?]) == port).then_some(())?;
    let len = usize::from(u16::from_be_bytes([*udp.get(4)?, *udp.get(5)?]));
    // A frame cut short by the capture's snap length gives what it holds.
    udp.get(8..len.max(8).min(udp.len()))
}

/// A UDP socket bound to the sensor's data port, handing out each datagram with the time
/// it arrived: Unix time in seconds, read from the system clock once at the bind and
/// carried on by the monotonic clock (so a clock step does not look like a gap).
pub struct Live {
    socket: UdpSocket,
    addr: SocketAddr,
    start: Instant,
    start_unix: f64,
    buf: Vec<u8>,
}

/// What [`Live::next_payload`] got.
pub enum Received<'a> {
    /// A datagram and when it arrived.
    Packet(f64, &'a [u8]),
    /// Nothing within the poll interval; the time now.
    Idle(f64),
}

impl Live {
    /// Binds `addr` (for a sensor on the robot's network, `0.0.0.0:2368`), waiting at
    /// most `poll` for each datagram so that the caller can notice silence and stop.
    pub fn bind(addr: SocketAddr, poll: Duration) -> Result<Live, SourceError> {
        let socket = UdpSocket::bind(addr).map_err(|e| SourceError::Bind {
            addr,
            reason: match e.kind() {
                std::io::ErrorKind::AddrInUse => {
                    "the port is in use (is another driver or flashmix listening?)".into()
                }
                std::io::ErrorKind::AddrNotAvailable => {
                    "no interface of this machine has that address".into()
                }
                std::io::ErrorKind::PermissionDenied => "permission denied".into(),
                _ => e.to_string(),
            },
        })?;
        socket
            .set_read_timeout(Some(poll.max(Duration::from_millis(1))))
            .map_err(|source| SourceError::Receive { addr, source })?;
        let addr = socket.local_addr().unwrap_or(addr);
        let start_unix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        Ok(Live {
            socket,
            addr,
            start: Instant::now(),
            start_unix,
            // Larger than any datagram a sensor sends, so a longer one shows as such.
            buf: vec![0; 2048],
        })
    }

    /// The address bound (with the port the system chose, where 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Unix time now, in seconds.
    fn now(&self) -> f64 {
        self.start_unix + self.start.elapsed().as_secs_f64()
    }

    /// The next datagram, or `Idle` when none came within the poll interval.
    pub fn next_payload(&mut self) -> Result<Received<'_>, SourceError> {
        match self.socket.recv_from(&mut self.buf) {
            Ok((n, _)) => Ok(Received::Packet(self.now(), &self.buf[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(Received::Idle(self.now()))
            }
            Err(source) => Err(SourceError::Receive {
                addr: self.addr,
                source,
            }),
        }
    }
}

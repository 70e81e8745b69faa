//! A spinning LiDAR's packets localised as they arrive: from a UDP socket (the sensor
//! itself) or a packet capture, cut into one scan per revolution
//! ([`crate::io::velodyne::Revolutions`]), each complete revolution through the
//! [`ScanLocalizer`] and written as one line the moment it is done.
//!
//! A line is a TUM pose (`t x y z qx qy qz qw`, t when the revolution's first packet
//! arrived: Unix time in seconds, or the capture's stamp) followed by two columns, the
//! pose's confidence (0-1) and its position uncertainty in metres
//! ([`super::Confidence`]; `nan` where unknown). Lines are flushed one by one.
//!
//! Bad packets (truncated, of another model, damaged) are skipped and counted, with the
//! first few named on the log; an incomplete revolution (the first, or one a silence in
//! the packets cut short) is not localised and is counted.

use super::{Estimate, PoseFormat, ScanLocalizer};
use crate::io::scan::{PosedScan, Scan};
use crate::io::velodyne::source::{Capture, Live, Received, SourceError};
use crate::io::velodyne::{Decoder, Model, Revolution, Revolutions};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Where packets come from.
#[derive(Clone, Debug)]
pub enum Input {
    /// A UDP socket bound to this address.
    Udp(SocketAddr),
    /// A packet capture, read as fast as it decodes; payloads to this port.
    Capture(PathBuf, u16),
}

/// Bad packets named on the log before the rest are only counted.
pub const NAMED_BAD_PACKETS: usize = 5;

/// What a live run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Packets received.
    pub packets: usize,
    /// Of them, skipped because they did not decode.
    pub bad_packets: usize,
    /// Revolutions localised (one line each).
    pub localized: usize,
    /// Revolutions not localised because they were incomplete.
    pub incomplete: usize,
    /// Revolutions the localiser refused (no points left, ...).
    pub failed: usize,
    /// Seconds from start to stop.
    pub seconds: f64,
    /// Sum of the localised revolutions' stage times.
    pub busy: super::StageTimes,
    /// Seconds spent decoding packets and cutting them into revolutions.
    pub decode_s: f64,
    /// The longest time one revolution took to localise.
    pub max_scan_s: f64,
}

impl Summary {
    /// Pushes packet `bytes` from `from`, which arrived at `t`, into `revs`, timing it;
    /// one that does not decode is counted and the first few are named on `log`.
    fn push(
        &mut self,
        revs: &mut Revolutions,
        bytes: &[u8],
        t: f64,
        log: &mut dyn Write,
        from: &str,
    ) -> std::io::Result<()> {
        self.packets += 1;
        let clock = Instant::now();
        let pushed = revs.push(bytes, t);
        self.decode_s += clock.elapsed().as_secs_f64();
        if let Err(e) = pushed {
            self.bad_packets += 1;
            if self.bad_packets <= NAMED_BAD_PACKETS {
                writeln!(log, "{from}: packet {} skipped: {e}", self.packets)?;
            } else if self.bad_packets == NAMED_BAD_PACKETS + 1 {
                writeln!(log, "{from}: further bad packets are only counted")?;
            }
        }
        Ok(())
    }

    /// The closing line: counts, the microseconds of decoding a packet (and cutting it
    /// into revolutions), then per localised revolution the mean milliseconds of each
    /// stage and of all, and the longest.
    pub fn line(&self) -> String {
        format!(
            "live revolutions={} incomplete={} failed={} packets={} bad_packets={} seconds={:.2} decode_us_per_packet={:.2} ms_per_scan={:.2} {} max_scan_ms={:.2}",
            self.localized,
            self.incomplete,
            self.failed,
            self.packets,
            self.bad_packets,
            self.seconds,
            1e6 * self.decode_s / self.packets.max(1) as f64,
            1e3 * self.busy.total() / self.localized.max(1) as f64,
            self.busy.per_scan_ms(self.localized),
            1e3 * self.max_scan_s
        )
    }
}

/// Why a live run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The packets could not be read.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A line could not be written.
    #[error("writing the poses: {0}")]
    Write(#[from] std::io::Error),
}

/// The line of one localised revolution.
pub fn line(rev: &Revolution, e: &Estimate) -> String {
    format!(
        "{} {}",
        PoseFormat::Tum.line(rev.time, &e.pose),
        e.confidence().columns()
    )
}

/// Writes a line for each revolution ready.
struct Emitter<'a, 'l, 'm, 'b> {
    loc: &'l ScanLocalizer<'m, 'b>,
    scratch: Vec<f32>,
    index: u64,
    out: &'a mut dyn Write,
}

impl Emitter<'_, '_, '_, '_> {
    fn emit(
        &mut self,
        revs: &mut Revolutions,
        summary: &mut Summary,
        log: &mut dyn Write,
    ) -> Result<(), LiveError> {
        while let Some(rev) = revs.pop() {
            if !rev.complete {
                summary.incomplete += 1;
                writeln!(
                    log,
                    "revolution at {:.3} s incomplete ({} packets, {} points): not localised",
                    rev.time,
                    rev.packets,
                    rev.points.len()
                )?;
                continue;
            }
            let scan = PosedScan {
                scan: Scan {
                    timestamp: rev.time,
                    ..Scan::from_points(rev.xyz(), Some(rev.intensity()))
                },
                pose: nalgebra::Isometry3::identity(),
                source: format!("revolution at {:.3} s", rev.time),
            };
            match self.loc.localize(&scan, self.index, &mut self.scratch) {
                Ok(e) => {
                    writeln!(self.out, "{}", line(&rev, &e))?;
                    self.out.flush()?;
                    summary.localized += 1;
                    summary.busy.add(&e.times);
                    summary.max_scan_s = summary.max_scan_s.max(e.times.total());
                }
                Err(err) => {
                    summary.failed += 1;
                    writeln!(log, "{err}")?;
                }
            }
            self.index += 1;
        }
        Ok(())
    }
}

/// Localises the revolutions of `sensor`'s packets from `input` until `stop` is set (or
/// the capture ends), writing one line per revolution to `out` and notes to `log`.
/// `on_ready` is called once the socket is bound (with its address), before the first
/// packet is awaited.
pub fn run(
    loc: &ScanLocalizer<'_, '_>,
    sensor: Model,
    input: &Input,
    stop: &AtomicBool,
    out: &mut dyn Write,
    log: &mut dyn Write,
    on_ready: &mut dyn FnMut(Option<SocketAddr>),
) -> Result<Summary, LiveError> {
    let started = Instant::now();
    let mut revs = Revolutions::new(Decoder::new(sensor));
    let mut emitter = Emitter {
        loc,
        scratch: loc.localizer().scratch(),
        index: 0,
        out,
    };
    let mut summary = Summary::default();
    match input {
        Input::Udp(addr) => {
            let mut live = Live::bind(*addr, Duration::from_millis(20))?;
            let from = format!("UDP {}", live.local_addr());
            on_ready(Some(live.local_addr()));
            while !stop.load(Ordering::Relaxed) {
                match live.next_payload()? {
                    Received::Packet(t, bytes) => summary.push(&mut revs, bytes, t, log, &from)?,
                    Received::Idle(t) => revs.idle(t),
                }
                emitter.emit(&mut revs, &mut summary, log)?;
            }
        }
        Input::Capture(path, port) => {
            let mut cap = Capture::open(path, *port)?;
            let from = path.display().to_string();
            on_ready(None);
            while !stop.load(Ordering::Relaxed) {
                let Some((t, bytes)) = cap.next_payload()? else {
                    break;
                };
                summary.push(&mut revs, &bytes, t, log, &from)?;
                emitter.emit(&mut revs, &mut summary, log)?;
            }
        }
    }
    revs.finish();
    emitter.emit(&mut revs, &mut summary, log)?;
    summary.seconds = started.elapsed().as_secs_f64();
    Ok(summary)
}

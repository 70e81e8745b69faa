//! Packets to revolutions: one scan per turn of the sensor, cut where the azimuth wraps
//! from 359.99 to 0 degrees (or at another angle, [`Revolutions::phase`]).
//!
//! The cut is made point by point on the corrected azimuth: a return fired just before
//! the wrap whose corrected azimuth is already past it (the VLP-32C's lasers lead or lag
//! the block by up to 4.2 degrees) opens the next scan, and one fired just after that
//! still lags behind closes this one. So a scan is held until a block is [`SETTLE`] past
//! the wrap (a few hundred microseconds), or beyond a blind part of the turn, before it
//! is handed out.
//!
//! A scan is `complete` when it began at a wrap and reached the next. The first scan of
//! a stream begins wherever the stream does, and a silence longer than
//! [`Revolutions::gap_s`] (a sensor that stopped, a cable pulled) ends the scan it
//! interrupts: both are incomplete. A jump of the azimuth by more than [`MAX_STEP`] from
//! one block to the next is counted as a hole in the scan ([`Revolution::holes`]) but
//! does not end it: lost packets leave one, and so does a sensor set to a field of view
//! narrower than the full turn (the shipped VLP-32C capture sends 270 to 90 degrees, then
//! nothing for 50 ms). Nothing about a scan waits for the scans after it.

use super::packet::block_azimuth;
use super::{Decoder, PacketError, Point};
use std::collections::VecDeque;

/// How far past the wrap (hundredths of a degree) a block must be before the scan that
/// ended there is handed out: more than any laser's azimuth offset.
pub const SETTLE: u16 = 500;

/// The largest azimuth step (hundredths of a degree) from one block to the next that
/// is not a hole: a block turns at most 0.8 degrees (a VLP-16 at 20 Hz), and a lost
/// packet makes a step of 2.4 degrees at the least (a VLP-32C at 5 Hz), so a lost
/// packet is seen from 10 Hz up.
pub const MAX_STEP: u16 = 500;

/// Packets without a wrap after which a scan is ended anyway: more than a turn of any
/// supported model at its slowest rate (300 rpm) in dual-return mode.
pub const MAX_PACKETS: usize = 4_000;

/// One turn's returns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Revolution {
    /// The returns, in the order they were fired.
    pub points: Vec<Point>,
    /// When its first packet arrived (seconds; the packet source's clock).
    pub time: f64,
    /// When its last packet arrived.
    pub end_time: f64,
    /// Packets that contributed.
    pub packets: usize,
    /// Whether it covers a whole turn (began at a wrap and ended at the next).
    pub complete: bool,
    /// Azimuth jumps larger than [`MAX_STEP`] within it: lost packets, or the edges of
    /// the sensor's field of view.
    pub holes: usize,
    /// The sequence number of the last packet counted in `packets`.
    last_packet: u64,
}

impl Revolution {
    /// Takes return `p` of packet `seq`, which arrived at `time`.
    fn take(&mut self, p: &Point, seq: u64, time: f64) {
        if self.packets == 0 {
            self.time = time;
        }
        if self.packets == 0 || self.last_packet != seq {
            self.packets += 1;
            self.last_packet = seq;
        }
        self.end_time = time;
        self.points.push(*p);
    }

    /// The returns' coordinates.
    pub fn xyz(&self) -> Vec<[f32; 3]> {
        self.points.iter().map(|p| p.xyz).collect()
    }

    /// The returns' reflectivities as floats.
    pub fn intensity(&self) -> Vec<f32> {
        self.points.iter().map(|p| f32::from(p.intensity)).collect()
    }
}

/// Turns a stream of packets into revolutions: [`Revolutions::push`] each packet, then
/// [`Revolutions::pop`] what is ready.
#[derive(Clone, Debug)]
pub struct Revolutions {
    decoder: Decoder,
    /// A silence longer than this (seconds) ends the current scan, incomplete.
    pub gap_s: f64,
    /// Where a turn is cut, in hundredths of a degree (0: at the wrap). A sensor set to
    /// a field of view short of the full turn is best cut inside the part it does not
    /// send (180 degrees for one that looks forward from 270 to 90).
    pub phase: u16,
    current: Revolution,
    next: Revolution,
    /// The current scan's blocks have wrapped; it waits for its lagging returns.
    wrapped: bool,
    prev_azimuth: Option<u16>,
    last_time: Option<f64>,
    /// Packets pushed so far.
    seq: u64,
    scratch: Vec<Point>,
    ready: VecDeque<Revolution>,
}

impl Revolutions {
    /// Revolutions of the packets `decoder` decodes; a silence of 0.2 s ends a scan.
    pub fn new(decoder: Decoder) -> Revolutions {
        Revolutions {
            decoder,
            gap_s: 0.2,
            phase: 0,
            current: Revolution::default(),
            next: Revolution::default(),
            wrapped: false,
            prev_azimuth: None,
            last_time: None,
            seq: 0,
            scratch: Vec::new(),
            ready: VecDeque::new(),
        }
    }

    /// The decoder.
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// Takes one packet that arrived at `time` (seconds). A packet that does not decode
    /// changes nothing and says why; the caller decides whether to go on.
    pub fn push(&mut self, packet: &[u8], time: f64) -> Result<(), PacketError> {
        self.scratch.clear();
        self.decoder.decode(packet, &mut self.scratch)?;
        self.idle(time);
        self.last_time = Some(time);
        self.seq += 1;
        let mut points = std::mem::take(&mut self.scratch);
        let mut rest = &points[..];
        for block in 0..12u8 {
            let n = rest.iter().take_while(|p| p.block == block).count();
            self.block(block_azimuth(packet, usize::from(block)), &rest[..n], time);
            rest = &rest[n..];
        }
        points.clear();
        self.scratch = points;
        if self.current.packets >= MAX_PACKETS {
            self.end_incomplete();
        }
        Ok(())
    }

    /// Says that no packet has arrived up to `now` (seconds): after a silence longer
    /// than [`Revolutions::gap_s`] the current scan ends, incomplete.
    pub fn idle(&mut self, now: f64) {
        if self.last_time.is_some_and(|t| now - t > self.gap_s) {
            self.end_incomplete();
            self.last_time = None;
        }
    }

    /// The next revolution ready, oldest first.
    pub fn pop(&mut self) -> Option<Revolution> {
        self.ready.pop_front()
    }

    /// Ends the stream: a scan that has reached its wrap is handed out complete, the one
    /// under way incomplete.
    pub fn finish(&mut self) {
        self.end_incomplete();
    }

    /// One block's returns, fired from block azimuth `azimuth` in a packet that arrived at
    /// `time`.
    fn block(&mut self, azimuth: u16, returns: &[Point], time: f64) {
        let azimuth = self.phased(azimuth);
        let wrap = self.prev_azimuth.is_some_and(|prev| prev > azimuth);
        let hole = !wrap
            && self
                .prev_azimuth
                .is_some_and(|prev| azimuth - prev > MAX_STEP);
        if wrap {
            if self.wrapped {
                // Two wraps within SETTLE: the sensor turned a whole revolution in a
                // packet's time, which it cannot; hand the first out now.
                self.hand_out();
            }
            self.wrapped = true;
        } else if self.wrapped && azimuth >= SETTLE {
            // Past the lagging lasers (or past a blind part of the turn): the scan that
            // ended at the wrap has all its returns.
            self.hand_out();
        }
        if hole {
            self.current.holes += 1;
        }
        self.prev_azimuth = Some(azimuth);
        for p in returns {
            let a = self.phased(p.azimuth);
            let early = !self.wrapped && azimuth > 27_000 && a < 9_000;
            let late = self.wrapped && a > 27_000;
            if early || (self.wrapped && !late) {
                self.next.take(p, self.seq, time);
            } else {
                self.current.take(p, self.seq, time);
            }
        }
    }

    /// An azimuth measured from the cut.
    fn phased(&self, azimuth: u16) -> u16 {
        ((u32::from(azimuth) + 36_000 - u32::from(self.phase % 36_000)) % 36_000) as u16
    }

    /// The current scan, which ended at a wrap, is ready; the next becomes current.
    fn hand_out(&mut self) {
        let mut next = std::mem::take(&mut self.next);
        next.complete = true;
        let done = std::mem::replace(&mut self.current, next);
        self.wrapped = false;
        if !done.points.is_empty() {
            self.ready.push_back(done);
        }
    }

    /// The scan under way ends here, incomplete (one that has reached its wrap is
    /// handed out complete first); the next one starts from nothing.
    fn end_incomplete(&mut self) {
        if self.wrapped {
            self.hand_out();
        }
        let mut done = std::mem::take(&mut self.current);
        let next = std::mem::take(&mut self.next);
        done.points.extend(next.points);
        done.complete = false;
        done.end_time = done.end_time.max(next.end_time);
        self.wrapped = false;
        self.prev_azimuth = None;
        if !done.points.is_empty() {
            self.ready.push_back(done);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::velodyne::packet::tests::packet;
    use crate::io::velodyne::{Decoder, Model};

    /// `n` VLP-16 packets (strongest return) from azimuth `start`, 20 hundredths of a
    /// degree a block, one every 1.33 ms from `t0`, pushed into `revs`.
    fn feed(revs: &mut Revolutions, start: u32, n: u32, t0: f64) -> u32 {
        for k in 0..n {
            let az: [u16; 12] =
                std::array::from_fn(|b| ((start + (k * 12 + b as u32) * 20) % 36_000) as u16);
            revs.push(
                &packet(Model::Vlp16, az, 5_000, 0x37),
                t0 + f64::from(k) * 0.00133,
            )
            .unwrap();
        }
        start + n * 12 * 20
    }

    #[test]
    fn one_scan_per_turn_cut_at_the_wrap() {
        let mut revs = Revolutions::new(Decoder::new(Model::Vlp16));
        // 2.5 turns from 90 degrees: 150 packets a turn.
        feed(&mut revs, 9_000, 375, 0.0);
        let done: Vec<Revolution> = std::iter::from_fn(|| revs.pop()).collect();
        assert_eq!(done.len(), 2);
        assert!(!done[0].complete, "the first begins mid-turn");
        assert!(done[1].complete);
        // A whole turn: 150 packets of 384 returns, every azimuth once.
        assert_eq!(done[1].points.len(), 150 * 384);
        assert!(
            done[1]
                .points
                .windows(2)
                .all(|w| w[0].azimuth <= w[1].azimuth)
        );
        assert_eq!(done[1].points[0].azimuth, 0);
        assert!(done[1].time > done[0].time);
        revs.finish();
        let last = revs.pop().unwrap();
        assert!(!last.complete && revs.pop().is_none());
    }

    /// A sensor set to send 270 to 3 degrees: the turn that wraps at 0 is handed out at
    /// the jump back to 270 (no block reaches SETTLE), with the next turn's returns kept
    /// out of it.
    #[test]
    fn a_field_of_view_that_ends_before_settle_hands_out_at_its_blind_part() {
        let mut revs = Revolutions::new(Decoder::new(Model::Vlp16));
        // 9300 hundredths a turn in steps of 20 per block: 465 blocks, ~39 packets.
        for turn in 0..3u32 {
            let mut az = 27_000;
            while az < 27_000 + 9_300 {
                feed(
                    &mut revs,
                    az,
                    1,
                    f64::from(turn) * 0.1 + f64::from(az) * 1e-6,
                );
                az += 240;
            }
        }
        let done: Vec<Revolution> = std::iter::from_fn(|| revs.pop()).collect();
        assert_eq!(
            done.len(),
            2,
            "{:?}",
            done.iter().map(|r| r.points.len()).collect::<Vec<_>>()
        );
        assert!(!done[0].complete && done[1].complete);
        // A whole field of view: 270 to 3 degrees, wrapped once, one hole.
        let r = &done[1];
        assert_eq!(r.holes, 1);
        assert_eq!(r.points.len(), 39 * 384);
        assert!(
            r.points
                .iter()
                .all(|p| p.azimuth < 400 || p.azimuth >= 27_000)
        );
        // The turn starts at the wrap: 0-3 degrees first, then 270-360.
        assert!(r.points[0].azimuth < 400 && r.points.last().unwrap().azimuth > 35_000);
    }

    #[test]
    fn a_silence_ends_the_scan_and_a_jump_is_a_hole() {
        let mut revs = Revolutions::new(Decoder::new(Model::Vlp16));
        let az = feed(&mut revs, 0, 200, 0.0);
        revs.idle(0.2);
        assert!(
            revs.pop().is_some(),
            "the first turn, completed at its wrap"
        );
        assert!(revs.pop().is_none(), "0.2 s is not yet a silence");
        revs.idle(0.6);
        let cut = revs.pop().unwrap();
        assert!(!cut.complete, "a silence ends the scan, incomplete");
        // Packets again after the silence, with 30 degrees missing: a hole.
        let az = feed(&mut revs, az % 36_000, 10, 1.0);
        feed(&mut revs, az + 3_000, 300, 1.02);
        let r = std::iter::from_fn(|| revs.pop()).next().unwrap();
        assert_eq!(r.holes, 1);
    }
}

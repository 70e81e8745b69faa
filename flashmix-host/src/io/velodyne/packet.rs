//! One data packet to points.
//!
//! Each block's azimuth is the azimuth of its first firing; a laser that fires later in
//! the block is turned by its share of the rotation to the next firing (the next block,
//! or in dual-return mode the next block pair), and the packet's last firing, which has
//! no next block, by the same share of the rotation from the firing before it (the
//! manual's "assume the rotation speed is constant"). On the VLP-32C each laser's
//! azimuth offset is added. Azimuths are rounded to the sensor's 0.01 degree.

use super::{Model, PACKET_LEN, PacketError, ReturnMode, product_name};

/// One return.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Metres: x forward (azimuth 0), y left, z up.
    pub xyz: [f32; 3],
    /// Distance in metres.
    pub distance: f32,
    /// The return's reflectivity, 0-255.
    pub intensity: u8,
    /// The laser, in firing order (0-15 or 0-31).
    pub laser: u8,
    /// The laser's ring: its rank by vertical angle, 0 the lowest.
    pub ring: u8,
    /// Corrected azimuth in hundredths of a degree, 0-35999, clockwise seen from above.
    pub azimuth: u16,
    /// The azimuth the sensor reported for the return's block (hundredths of a degree).
    pub block_azimuth: u16,
    /// Which block of the packet (0-11) the return came from.
    pub block: u8,
}

/// Decodes data packets of one sensor model.
#[derive(Clone, Debug)]
pub struct Decoder {
    model: Model,
    /// Returns this near or nearer (metres) are dropped.
    pub min_range: f32,
    /// Returns this far or farther (metres) are dropped.
    pub max_range: f32,
    cos_vert: Vec<f32>,
    sin_vert: Vec<f32>,
    /// Each laser's azimuth offset in hundredths of a degree.
    offset: Vec<f32>,
    rings: Vec<u8>,
    /// cos and sin of every azimuth in hundredths of a degree.
    cos_az: Vec<f32>,
    sin_az: Vec<f32>,
}

/// What [`Decoder::decode`] found besides the points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PacketInfo {
    /// Block 0's azimuth (hundredths of a degree).
    pub first_azimuth: u16,
    /// The return mode.
    pub mode: ReturnMode,
    /// The sensor's timestamp: microseconds past the hour.
    pub sensor_time_us: u32,
}

impl Decoder {
    /// A decoder for `model` that keeps returns from 0.3 m to 300 m.
    pub fn new(model: Model) -> Decoder {
        let vert = model.vertical_deg();
        let rad = |d: f32| f64::from(d).to_radians();
        let table = |f: fn(f64) -> f64| -> Vec<f32> {
            (0..36_000)
                .map(|a| f(f64::from(a) * 0.01f64.to_radians()) as f32)
                .collect()
        };
        Decoder {
            model,
            min_range: 0.3,
            max_range: 300.0,
            cos_vert: vert.iter().map(|v| rad(*v).cos() as f32).collect(),
            sin_vert: vert.iter().map(|v| rad(*v).sin() as f32).collect(),
            offset: (0..model.lasers())
                .map(|k| model.azimuth_offset_deg(k) * 100.0)
                .collect(),
            rings: model.rings(),
            cos_az: table(f64::cos),
            sin_az: table(f64::sin),
        }
    }

    /// The model it decodes.
    pub fn model(&self) -> Model {
        self.model
    }

    /// Checks `packet`'s length, block flags, azimuths and trailer without decoding it.
    pub fn check(&self, packet: &[u8]) -> Result<PacketInfo, PacketError> {
        if packet.len() != PACKET_LEN {
            return Err(PacketError::Length { len: packet.len() });
        }
        for block in 0..12 {
            let flag = u16_at(packet, block * 100);
            if flag != 0xEEFF {
                return Err(PacketError::BlockFlag { block, flag });
            }
            let azimuth = block_azimuth(packet, block);
            if azimuth >= 36_000 {
                return Err(PacketError::Azimuth { block, azimuth });
            }
        }
        let id = packet[1205];
        // Product ID 0 is what older firmware sends: the configured model is trusted.
        if id != 0 && Model::from_product_id(id) != Some(self.model) {
            return Err(PacketError::OtherModel {
                found: product_name(id),
                id,
                expected: self.model,
            });
        }
        let mode =
            ReturnMode::from_byte(packet[1204]).ok_or(PacketError::ReturnMode(packet[1204]))?;
        Ok(PacketInfo {
            first_azimuth: block_azimuth(packet, 0),
            mode,
            sensor_time_us: u32::from_le_bytes([
                packet[1200],
                packet[1201],
                packet[1202],
                packet[1203],
            ]),
        })
    }

    /// Appends `packet`'s returns to `out`, in block and firing order, and says what the
    /// packet holds. A packet that fails [`Decoder::check`] appends nothing. In dual
    /// mode a second return equal to the first (the same distance) is not repeated.
    pub fn decode(&self, packet: &[u8], out: &mut Vec<Point>) -> Result<PacketInfo, PacketError> {
        let info = self.check(packet)?;
        let dual = info.mode == ReturnMode::Dual;
        // Blocks that share a firing: pairs in dual mode.
        let step = if dual { 2 } else { 1 };
        let lasers = self.model.lasers();
        let azimuth = |b: usize| f32::from(block_azimuth(packet, b));
        // The rotation from block b's firing to the next firing's.
        let rotation_after = |b: usize| -> f32 {
            let next = b - b % step + step;
            if next < 12 {
                (azimuth(next) - azimuth(b)).rem_euclid(36_000.0)
            } else if b >= step {
                (azimuth(b) - azimuth(b - step)).rem_euclid(36_000.0)
            } else {
                0.0
            }
        };
        for block in 0..12 {
            let base = block * 100 + 4;
            let az = azimuth(block);
            let turn = rotation_after(block);
            for k in 0..32 {
                let at = base + k * 3;
                let raw = u16_at(packet, at);
                if raw == 0 {
                    continue;
                }
                if dual && block % 2 == 1 && raw == u16_at(packet, at - 100) {
                    continue;
                }
                let distance = f32::from(raw) * self.model.distance_unit();
                if distance <= self.min_range || distance >= self.max_range {
                    continue;
                }
                let laser = k % lasers;
                let corrected = az + turn * self.model.firing_fraction(k) + self.offset[laser];
                let a = (corrected.round() as i32).rem_euclid(36_000) as usize;
                let xy = distance * self.cos_vert[laser];
                out.push(Point {
                    xyz: [
                        xy * self.cos_az[a],
                        -(xy * self.sin_az[a]),
                        distance * self.sin_vert[laser],
                    ],
                    distance,
                    intensity: packet[at + 2],
                    laser: laser as u8,
                    ring: self.rings[laser],
                    azimuth: a as u16,
                    block_azimuth: block_azimuth(packet, block),
                    block: block as u8,
                });
            }
        }
        Ok(info)
    }
}

/// Block `block`'s azimuth field (hundredths of a degree) in a packet of
/// [`PACKET_LEN`] bytes.
pub(crate) fn block_azimuth(packet: &[u8], block: usize) -> u16 {
    u16_at(packet, block * 100 + 2)
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A packet of `model` whose blocks start at `azimuths`, every return at `raw`
    /// distance units with reflectivity 7, in `mode`.
    pub(crate) fn packet(model: Model, azimuths: [u16; 12], raw: u16, mode: u8) -> Vec<u8> {
        let mut p = vec![0u8; PACKET_LEN];
        for (b, az) in azimuths.iter().enumerate() {
            p[b * 100..b * 100 + 2].copy_from_slice(&0xEEFFu16.to_le_bytes());
            p[b * 100 + 2..b * 100 + 4].copy_from_slice(&az.to_le_bytes());
            for k in 0..32 {
                let at = b * 100 + 4 + k * 3;
                p[at..at + 2].copy_from_slice(&raw.to_le_bytes());
                p[at + 2] = 7;
            }
        }
        p[1204] = mode;
        p[1205] = match model {
            Model::Vlp16 => 0x22,
            Model::Vlp32c => 0x28,
            Model::Hdl32e => 0x21,
        };
        p
    }

    fn steps(start: u16, step: u16) -> [u16; 12] {
        std::array::from_fn(|b| (start + step * b as u16) % 36_000)
    }

    #[test]
    fn every_model_puts_a_return_where_its_angles_say() {
        for model in [Model::Vlp16, Model::Vlp32c, Model::Hdl32e] {
            let d = Decoder::new(model);
            let p = packet(model, steps(9_000, 20), 5_000, 0x37);
            let mut pts = Vec::new();
            d.decode(&p, &mut pts).unwrap();
            assert_eq!(pts.len(), 12 * 32, "{model}");
            let r = 5_000.0 * model.distance_unit();
            for q in &pts {
                let n = q.xyz.iter().map(|v| v * v).sum::<f32>().sqrt();
                assert!((n - r).abs() < 1e-4 * r, "{model}: |p| {n} vs {r}");
                let vert = model.vertical_deg()[q.laser as usize];
                assert!(
                    (q.xyz[2] - r * vert.to_radians().sin()).abs() < 1e-4,
                    "{model}"
                );
                // Azimuth 90 degrees (clockwise from forward) is to the right: -y.
                let az = f32::from(q.azimuth) / 100.0;
                assert!((85.0..100.0).contains(&az), "{model}: {az}");
                assert!(
                    q.xyz[1] < 0.0 && q.xyz[0].abs() < 0.2 * r,
                    "{model}: {:?}",
                    q.xyz
                );
            }
            // The VLP-16's second firing of each block is turned half way to the next.
            if model == Model::Vlp16 {
                assert_eq!(pts[0].azimuth, 9_000);
                assert_eq!(pts[16].azimuth, 9_010);
                // The last block continues at the same speed.
                assert_eq!(pts[11 * 32 + 16].azimuth, 9_000 + 11 * 20 + 10);
            }
            if model == Model::Vlp32c {
                assert_eq!(
                    pts[0].azimuth,
                    9_000 + 140,
                    "laser 0 is offset by 1.4 degrees"
                );
                assert_eq!(pts[1].azimuth, 9_000 - 420, "laser 1 by -4.2");
            }
        }
    }

    #[test]
    fn dual_mode_pairs_blocks_and_drops_a_repeated_return() {
        let d = Decoder::new(Model::Vlp16);
        let az: [u16; 12] = std::array::from_fn(|b| 100 + 40 * (b as u16 / 2));
        let mut p = packet(Model::Vlp16, az, 1_000, 0x39);
        // Block 1 repeats block 0 except its first return.
        p[104..106].copy_from_slice(&2_000u16.to_le_bytes());
        let mut pts = Vec::new();
        let info = d.decode(&p, &mut pts).unwrap();
        assert_eq!(info.mode, ReturnMode::Dual);
        let block1: Vec<_> = pts.iter().filter(|q| q.block == 1).collect();
        assert_eq!(block1.len(), 1);
        assert_eq!(block1[0].distance, 4.0);
        // A pair's second firing is turned half way to the next pair.
        let second = pts
            .iter()
            .find(|q| q.block == 0 && q.laser == 0 && q.azimuth != 100)
            .unwrap();
        assert_eq!(second.azimuth, 120);
    }

    #[test]
    fn the_range_and_the_wrap() {
        let mut d = Decoder::new(Model::Hdl32e);
        d.min_range = 4.0;
        let mut pts = Vec::new();
        d.decode(
            &packet(Model::Hdl32e, steps(35_990, 17), 2_000, 0x37),
            &mut pts,
        )
        .unwrap();
        assert!(pts.is_empty(), "4 m is not beyond the minimum");
        d.min_range = 3.9;
        d.decode(
            &packet(Model::Hdl32e, steps(35_990, 17), 2_000, 0x37),
            &mut pts,
        )
        .unwrap();
        assert!(pts.iter().all(|q| q.azimuth < 36_000));
        assert!(pts.iter().any(|q| q.azimuth < 200) && pts.iter().any(|q| q.azimuth > 35_900));
    }

    #[test]
    fn bad_packets_are_named() {
        let d = Decoder::new(Model::Vlp16);
        let good = packet(Model::Vlp16, steps(0, 20), 100, 0x37);
        let mut out = Vec::new();
        let e = d.decode(&good[..1000], &mut out).unwrap_err();
        assert_eq!(e, PacketError::Length { len: 1000 });
        assert!(e.to_string().contains("1000-byte packet"), "{e}");
        let mut p = good.clone();
        p[300] = 0;
        assert!(matches!(
            d.decode(&p, &mut out),
            Err(PacketError::BlockFlag { block: 3, .. })
        ));
        let mut p = good.clone();
        p[1205] = 0x28;
        let e = d.decode(&p, &mut out).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the packet is from a VLP-32C (product ID 0x28), not the VLP-16 this decoder was set up for"
        );
        let mut p = good.clone();
        p[1204] = 0x10;
        assert_eq!(d.decode(&p, &mut out), Err(PacketError::ReturnMode(0x10)));
        let mut p = good.clone();
        p[2..4].copy_from_slice(&36_000u16.to_le_bytes());
        assert!(matches!(
            d.decode(&p, &mut out),
            Err(PacketError::Azimuth { block: 0, .. })
        ));
        assert!(out.is_empty(), "a refused packet appends nothing");
        // Product ID 0 (older firmware): the configured model is trusted.
        let mut p = good;
        p[1205] = 0;
        assert!(d.decode(&p, &mut out).is_ok());
    }

    #[test]
    fn rings_rank_the_vertical_angles() {
        assert_eq!(Model::Vlp16.rings()[..4], [0, 8, 1, 9]);
        for m in [Model::Vlp16, Model::Vlp32c, Model::Hdl32e] {
            let mut r = m.rings();
            r.sort();
            assert_eq!(r, (0..m.lasers() as u8).collect::<Vec<_>>(), "{m}");
        }
    }
}

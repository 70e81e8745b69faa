//! The Velodyne decoder against another driver: real VLP-16 and VLP-32C packets
//! (`data/velodyne`, from the nebula driver's test resources) decoded and compared
//! point for point with the points nebula decoded from the same packets.

use flashmix_host::io::velodyne::source::Capture;
use flashmix_host::io::velodyne::{DATA_PORT, Decoder, Model, Point, Revolution, Revolutions};
use flashmix_tests::data;
use std::path::Path;

/// A nebula point: the fields of its PCD that the decoder also gives.
#[derive(Clone, Copy, Debug)]
struct Theirs {
    xyz: [f32; 3],
    intensity: u8,
    channel: u16,
    azimuth_rad: f32,
    distance: f32,
}

/// The points of a binary PCD with fields `x y z [intensity return_type channel azimuth
/// elevation distance time_stamp]` (sizes 4 4 4 [1 1 2 4 4 4 4]).
fn read_nebula_pcd(path: &Path) -> Vec<Theirs> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes
        .windows(12)
        .position(|w| w == b"DATA binary\n")
        .unwrap()
        + 12;
    let header = String::from_utf8_lossy(&bytes[..end]);
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("POINTS "))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let full = header.contains("FIELDS x y z intensity return_type channel azimuth");
    let size = if full { 32 } else { 12 };
    let body = &bytes[end..];
    assert_eq!(body.len(), n * size, "{}", path.display());
    let f = |r: &[u8], at: usize| f32::from_le_bytes(r[at..at + 4].try_into().unwrap());
    body.chunks(size)
        .map(|r| Theirs {
            xyz: [f(r, 0), f(r, 4), f(r, 8)],
            intensity: if full { r[12] } else { 0 },
            channel: if full {
                u16::from_le_bytes([r[14], r[15]])
            } else {
                0
            },
            azimuth_rad: if full { f(r, 16) } else { 0.0 },
            distance: if full { f(r, 24) } else { 0.0 },
        })
        .collect()
}

/// Every revolution of the capture, `model`'s returns kept between `range` metres and
/// each turn cut at `phase` (hundredths of a degree).
fn decode(model: Model, pcap: &Path, range: (f32, f32), phase: u16) -> Vec<Revolution> {
    let mut cap = Capture::open(pcap, DATA_PORT).unwrap();
    let mut decoder = Decoder::new(model);
    (decoder.min_range, decoder.max_range) = range;
    let mut revs = Revolutions::new(decoder);
    revs.phase = phase;
    let mut out = Vec::new();
    while let Some((t, p)) = cap.next_payload().unwrap() {
        revs.push(&p, t).unwrap();
        out.extend(std::iter::from_fn(|| revs.pop()));
    }
    revs.finish();
    out.extend(std::iter::from_fn(|| revs.pop()));
    out
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt()
}

/// The VLP-16 in dual-return mode: the revolution nebula cut, point for point (within the
/// 0-359 degrees nebula was set to keep): the same returns in the same order with the
/// same laser ring, reflectivity and distance, and for a block pair's first returns the
/// same azimuth and position. nebula's firings differ from ours in two ways, both where
/// the manual is plain: it gives a pair's second returns the next pair's azimuth,
/// unturned (the manual: both returns of a firing share its azimuth), and does not turn
/// the packet's last pair (the manual: carry on at the same speed). There the azimuths
/// differ by less than one pair's rotation.
#[test]
fn vlp16_dual_return_revolution_equals_nebulas() {
    let dir = data::shipped("velodyne/vlp16");
    let theirs = read_nebula_pcd(&dir.join("1673400472138016708.pcd"));
    assert_eq!(theirs.len(), 14_831);
    let revs = decode(Model::Vlp16, &dir.join("packets.pcap"), (0.3, 300.0), 0);
    // The capture (three messages of the bag) starts just after a wrap and ends in the
    // packet of the third wrap: a partial turn, the turn of the second message, and
    // nebula's, which the capture's last packet completes. (A packet that straddles a
    // wrap counts for both revolutions.)
    let shape: Vec<_> = revs.iter().map(|r| (r.packets, r.complete)).collect();
    assert_eq!(shape, [(151, false), (151, true), (152, true), (1, false)]);
    assert!(revs.iter().all(|r| r.holes == 0));
    // nebula was run keeping azimuths 0 to 359 degrees (`cloud_max_angle` 359): our
    // returns past 359 are not in its cloud. Ours begins with the previous packet's last
    // block pair turned past the wrap, which nebula does not turn and so keeps in the turn
    // before (then drops, past 359).
    let lead = revs[2].points.iter().take_while(|p| p.block >= 10).count();
    assert!(lead <= 64, "{lead} returns of the last block pair lead");
    let ours: Vec<&Point> = revs[2].points[lead..]
        .iter()
        .filter(|p| p.azimuth <= 35_900)
        .collect();
    assert_eq!(ours.len(), theirs.len());
    let (mut same, mut other) = (0, 0);
    for (i, (o, t)) in ours.iter().zip(&theirs).enumerate() {
        assert_eq!(u16::from(o.ring), t.channel, "point {i}");
        assert_eq!(o.intensity, t.intensity, "point {i}");
        assert_eq!(o.distance, t.distance, "point {i}");
        let their_az = (t.azimuth_rad.to_degrees() * 100.0).round() as i32 % 36_000;
        let d_az = (i32::from(o.azimuth) - their_az).rem_euclid(36_000);
        let d_az = d_az.min(36_000 - d_az);
        if o.block < 10 && o.block % 2 == 0 {
            assert_eq!(d_az, 0, "point {i}: azimuth {} vs {their_az}", o.azimuth);
            let d = dist(o.xyz, t.xyz);
            assert!(
                d < 1e-5 * (1.0 + o.distance),
                "point {i}: {:?} vs {:?}",
                o.xyz,
                t.xyz
            );
            same += 1;
        } else {
            // Less than one block pair's rotation (about 0.4 degrees at 10 Hz).
            assert!(d_az <= 45, "point {i}: azimuth {} vs {their_az}", o.azimuth);
            assert!(dist(o.xyz, t.xyz) < 0.01 * o.distance, "point {i}");
            other += 1;
        }
    }
    eprintln!("{same} returns equal; {other} second or last-pair returns within 0.45 deg");
    assert!(same > theirs.len() / 3, "{same}");
}

/// The VLP-32C (strongest return, a sensor set to send 270 to 90 degrees only) cut at
/// 180 degrees, in its blind part, as nebula was (`scan_phase` 180, 0.4-50 m): nebula's
/// first cloud is our first revolution, point for point (within the 270-90 degrees
/// nebula keeps, and but for the next turn's first returns that its cut leaves at the
/// cloud's end): the same returns in the same
/// order, at the same distance and height. nebula turns laser k by k x 2.304 us of
/// rotation; the manual fires the lasers in pairs, k / 2 x 2.304 us, as we do: so the
/// horizontal directions differ by up to 15 x 2.304 / 55.296 of a block's rotation
/// (0.13 degrees at 10 Hz), and by nothing for the first pair.
#[test]
fn vlp32c_revolution_equals_nebulas_but_for_the_firing_delay() {
    let dir = data::shipped("velodyne/vlp32");
    let theirs = read_nebula_pcd(&dir.join("1713492677464078412.pcd"));
    assert_eq!(theirs.len(), 26_216);
    let revs = decode(
        Model::Vlp32c,
        &dir.join("packets.pcap"),
        (0.4, 50.0),
        18_000,
    );
    // Two messages of the bag, one turn's 180 degrees each; the capture starts at 270
    // degrees, mid-turn.
    let shape: Vec<_> = revs
        .iter()
        .map(|r| (r.packets, r.complete, r.holes))
        .collect();
    assert_eq!(shape, [(76, false, 0), (77, true, 0), (1, false, 0)]);
    // nebula keeps the blocks from 270 to 90 degrees (`cloud_min_angle`,
    // `cloud_max_angle`): the sensor's last blocks before its blind part are not in its
    // cloud. Its cut
    // keeps the first returns of the next turn (at 270 degrees, the left: y > 0) at the
    // cloud's end, where ours starts the next revolution with them.
    let ours: Vec<&Point> = revs[0]
        .points
        .iter()
        .filter(|p| p.block_azimuth >= 27_000 || p.block_azimuth <= 9_000)
        .collect();
    let next_turn = theirs.iter().rev().take_while(|t| t.xyz[1] > 0.0).count();
    assert!(next_turn < 400, "{next_turn} returns of the next turn");
    let theirs = &theirs[..theirs.len() - next_turn];
    assert_eq!(ours.len(), theirs.len());
    let next: Vec<[f32; 3]> = revs[1].points[..next_turn].iter().map(|p| p.xyz).collect();
    assert!(next.iter().all(|p| p[1] > 0.0));
    let mut worst_deg = 0f32;
    for (i, (o, t)) in ours.iter().zip(theirs).enumerate() {
        let r_o = o.xyz.iter().map(|v| v * v).sum::<f32>().sqrt();
        let r_t = t.xyz.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!(
            (r_o - r_t).abs() < 1e-5 * (1.0 + r_o),
            "point {i}: range {r_o} vs {r_t}"
        );
        assert!(
            (o.xyz[2] - t.xyz[2]).abs() < 1e-5 * (1.0 + r_o),
            "point {i}: z"
        );
        let h = |p: [f32; 3]| p[1].atan2(p[0]).to_degrees();
        let mut d = (h(o.xyz) - h(t.xyz)).abs();
        d = d.min(360.0 - d);
        worst_deg = worst_deg.max(d);
        let bound = if o.laser < 2 { 0.011 } else { 0.15 };
        assert!(d < bound, "point {i} (laser {}): {d} deg apart", o.laser);
    }
    eprintln!("worst horizontal difference {worst_deg} deg");
}

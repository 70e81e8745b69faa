//! Velodyne spinning LiDARs on the wire: the 1206-byte UDP data packets of the VLP-16,
//! VLP-32C and HDL-32E, decoded to points ([`packet`]), gathered into one scan per
//! revolution ([`revolution`]), and read from a packet capture or a live socket
//! ([`source`]).
//!
//! Written from the manufacturer's packet specification (the sensors' user manuals):
//! twelve 100-byte data blocks (flag `0xFFEE`, azimuth in hundredths of a degree, 32
//! returns of a 2-byte distance and a 1-byte reflectivity), then a 4-byte timestamp, the
//! return mode and the product ID. Points are in the frame ROS drivers use: x forward
//! (azimuth 0), y left, z up, metres; the laser's vertical angle and, on the VLP-32C,
//! its azimuth offset are the manual's.
//!
//! The `velodyne-lidar` crate was considered: it has no HDL-32E, panics (`todo!`) on
//! some product IDs and brings eight dependencies, so the decoder is ours.

pub mod packet;
pub mod revolution;
pub mod source;

pub use packet::{Decoder, Point};
pub use revolution::{Revolution, Revolutions};

use std::fmt;

/// Bytes of a data packet's UDP payload.
pub const PACKET_LEN: usize = 1206;
/// The sensors' default UDP port for data packets.
pub const DATA_PORT: u16 = 2368;

/// The sensor models the decoder knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Model {
    /// VLP-16 (Puck): 16 lasers, two firings per block.
    Vlp16,
    /// VLP-32C (Ultra Puck): 32 lasers fired in pairs, each with an azimuth offset.
    Vlp32c,
    /// HDL-32E: 32 lasers fired one after another.
    Hdl32e,
}

impl Model {
    /// The model's name as the manufacturer writes it.
    pub fn name(self) -> &'static str {
        match self {
            Model::Vlp16 => "VLP-16",
            Model::Vlp32c => "VLP-32C",
            Model::Hdl32e => "HDL-32E",
        }
    }

    /// The model a packet's product ID byte (offset 1205) names, if one of ours.
    pub fn from_product_id(id: u8) -> Option<Model> {
        match id {
            0x22 => Some(Model::Vlp16),
            0x28 => Some(Model::Vlp32c),
            0x21 => Some(Model::Hdl32e),
            _ => None,
        }
    }

    /// Metres per unit of a return's distance.
    pub fn distance_unit(self) -> f32 {
        match self {
            Model::Vlp32c => 0.004,
            Model::Vlp16 | Model::Hdl32e => 0.002,
        }
    }

    /// Lasers of one firing sequence.
    pub fn lasers(self) -> usize {
        match self {
            Model::Vlp16 => 16,
            Model::Vlp32c | Model::Hdl32e => 32,
        }
    }

    /// Vertical angle of each laser in degrees, in the order of a firing sequence.
    pub fn vertical_deg(self) -> &'static [f32] {
        match self {
            Model::Vlp16 => &VLP16_VERTICAL,
            Model::Vlp32c => &VLP32C_VERTICAL,
            Model::Hdl32e => &HDL32E_VERTICAL,
        }
    }

    /// Azimuth offset of each laser in degrees (added to the firing's azimuth).
    pub fn azimuth_offset_deg(self, laser: usize) -> f32 {
        match self {
            Model::Vlp32c => VLP32C_AZIMUTH_OFFSET[laser],
            Model::Vlp16 | Model::Hdl32e => 0.0,
        }
    }

    /// When laser `k` of block `block`'s firing fires, as a fraction of the rotation
    /// between this block's azimuth and the next firing's (the manual's timing tables:
    /// the VLP-16 fires each laser 2.304 us apart and two sequences per block, the
    /// VLP-32C two lasers at a time 2.304 us apart, the HDL-32E one laser every
    /// 1.152 us).
    pub fn firing_fraction(self, k: usize) -> f32 {
        match self {
            Model::Vlp16 => {
                let (sequence, laser) = (k / 16, k % 16);
                (sequence as f32 * 55.296 + laser as f32 * 2.304) / 110.592
            }
            Model::Vlp32c => (k / 2) as f32 * 2.304 / 55.296,
            Model::Hdl32e => k as f32 * 1.152 / 46.08,
        }
    }

    /// Each laser's ring: its rank by vertical angle, 0 the lowest.
    pub fn rings(self) -> Vec<u8> {
        let v = self.vertical_deg();
        (0..v.len())
            .map(|i| v.iter().filter(|w| **w < v[i]).count() as u8)
            .collect()
    }
}

impl fmt::Display for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What each block pair of a packet holds (byte 1204).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReturnMode {
    /// The strongest return of each firing (0x37).
    Strongest,
    /// The last return (0x38).
    Last,
    /// Both, in pairs of blocks: the last, then the strongest (or the second strongest
    /// where the strongest is the last) (0x39).
    Dual,
}

impl ReturnMode {
    /// The mode a packet's return mode byte names.
    pub fn from_byte(b: u8) -> Option<ReturnMode> {
        match b {
            0x37 => Some(ReturnMode::Strongest),
            0x38 => Some(ReturnMode::Last),
            0x39 => Some(ReturnMode::Dual),
            _ => None,
        }
    }
}

/// Why a packet could not be decoded. Each names the packet's problem in a sentence; the
/// caller adds where the packet came from.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// Not 1206 bytes: truncated, or not a data packet (a position packet is 512).
    #[error("a {len}-byte packet is not a Velodyne data packet ({PACKET_LEN} bytes)")]
    Length {
        /// Its length.
        len: usize,
    },
    /// A data block does not start with the flag 0xFFEE.
    #[error("data block {block} starts with {flag:#06x}, not the block flag 0xffee")]
    BlockFlag {
        /// The block, 0-11.
        block: usize,
        /// What it starts with (little-endian).
        flag: u16,
    },
    /// A block's azimuth is not below 360 degrees.
    #[error(
        "data block {block} has azimuth {azimuth} (hundredths of a degree, must be below 36000)"
    )]
    Azimuth {
        /// The block, 0-11.
        block: usize,
        /// Its azimuth.
        azimuth: u16,
    },
    /// The product ID names another sensor than the one configured.
    #[error(
        "the packet is from a {found} (product ID {id:#04x}), not the {expected} this decoder was set up for"
    )]
    OtherModel {
        /// The model the packet names.
        found: String,
        /// Its product ID byte.
        id: u8,
        /// The configured model.
        expected: Model,
    },
    /// The return mode byte is none of 0x37, 0x38, 0x39.
    #[error("return mode byte {0:#04x} is none of strongest (0x37), last (0x38) or dual (0x39)")]
    ReturnMode(u8),
}

/// A product ID's model name, for a message (ours, or a few others of the family).
pub fn product_name(id: u8) -> String {
    match Model::from_product_id(id) {
        Some(m) => m.name().into(),
        None => match id {
            0x23 => "Puck LITE".into(),
            0x24 => "Puck Hi-Res".into(),
            0x31 => "Velarray".into(),
            0xa1 => "VLS-128".into(),
            _ => format!("sensor of unknown product ID {id:#04x}"),
        },
    }
}

/// The VLP-16's vertical angles, lasers 0-15 (user manual, table "VLP-16 vertical
/// angles").
const VLP16_VERTICAL: [f32; 16] = [
    -15.0, 1.0, -13.0, 3.0, -11.0, 5.0, -9.0, 7.0, -7.0, 9.0, -5.0, 11.0, -3.0, 13.0, -1.0, 15.0,
];

/// The VLP-32C's vertical angles, lasers 0-31 in firing order (user manual).
const VLP32C_VERTICAL: [f32; 32] = [
    -25.0, -1.0, -1.667, -15.639, -11.31, 0.0, -0.667, -8.843, -7.254, 0.333, -0.333, -6.148,
    -5.333, 1.333, 0.667, -4.0, -4.667, 1.667, 1.0, -3.667, -3.333, 3.333, 2.333, -2.667, -3.0,
    7.0, 4.667, -2.333, -2.0, 15.0, 10.333, -1.333,
];

/// The VLP-32C's azimuth offsets in degrees, lasers 0-31 (user manual).
const VLP32C_AZIMUTH_OFFSET: [f32; 32] = [
    1.4, -4.2, 1.4, -1.4, 1.4, -1.4, 4.2, -1.4, 1.4, -4.2, 1.4, -1.4, 4.2, -1.4, 4.2, -1.4, 1.4,
    -4.2, 1.4, -4.2, 4.2, -1.4, 1.4, -1.4, 1.4, -1.4, 1.4, -4.2, 4.2, -1.4, 1.4, -1.4,
];

/// The HDL-32E's vertical angles, lasers 0-31 (user manual): -30.67 to +10.67 degrees
/// in steps of 4/3, the lower and upper halves interleaved.
const HDL32E_VERTICAL: [f32; 32] = [
    -30.67, -9.33, -29.33, -8.0, -28.0, -6.67, -26.67, -5.33, -25.33, -4.0, -24.0, -2.67, -22.67,
    -1.33, -21.33, 0.0, -20.0, 1.33, -18.67, 2.67, -17.33, 4.0, -16.0, 5.33, -14.67, 6.67, -13.33,
    8.0, -12.0, 9.33, -10.67, 10.67,
];

//! `Display` and `core::error::Error` for the core's error types: every message is one
//! sentence a user can act on (callers add the file it concerns).

use crate::blob::{BlobError, EncodeError};
use crate::fps::FpsError;
use crate::infer::InferError;
use crate::scans::ScanSetError;
use core::fmt::{Display, Formatter, Result};

impl Display for BlobError {
    fn fmt(&self, f: &mut Formatter<'_>) -> Result {
        match self {
            BlobError::Frame(e) => write!(f, "{e}"),
            BlobError::Truncated => f.write_str("a tensor runs past the model blob's payload"),
            BlobError::Malformed => f.write_str("the model blob's header does not decode"),
            BlobError::InvalidConfig(e) => write!(f, "the model's shape is unsupported: {e}"),
            BlobError::PayloadLength { expected, found } => write!(
                f,
                "the model's weights are {found} bytes, its shape needs {expected}"
            ),
            BlobError::NonFinite { tensor, index } => write!(
                f,
                "the model's tensor {tensor} holds a NaN or infinite value at {index}"
            ),
            BlobError::BadStatistic { tensor, index } => write!(
                f,
                "the model's {tensor} value {index} is out of range (a standard deviation must be at least {}, a scale above 0; a channel constant in training is exported with a spread of 1)",
                crate::infer::MIN_INPUT_STD
            ),
            BlobError::Config => f.write_str("the model's shape exceeds this build's limits"),
        }
    }
}

impl core::error::Error for BlobError {}

impl Display for EncodeError {
    fn fmt(&self, f: &mut Formatter<'_>) -> Result {
        match self {
            EncodeError::InvalidConfig(e) => write!(f, "the model's shape is unsupported: {e}"),
            EncodeError::ParamLength { expected, given } => write!(
                f,
                "{given} parameters given, the model's shape has {expected}"
            ),
            EncodeError::ScaleCount { expected, given } => write!(
                f,
                "{given} int8 input scales given, the model has {expected} linear layers"
            ),
            EncodeError::NonFinite { index } => write!(
                f,
                "parameter {index} is NaN or infinite (the training diverged?)"
            ),
            EncodeError::OutputTooSmall { needed, given } => write!(
                f,
                "the output buffer holds {given} bytes, the blob needs {needed}"
            ),
            EncodeError::Header => f.write_str("the blob header could not be written"),
        }
    }
}

impl core::error::Error for EncodeError {}

impl Display for FpsError {
    fn fmt(&self, f: &mut Formatter<'_>) -> Result {
        match self {
            FpsError::Empty => f.write_str("there are no points to sample from"),
            FpsError::StartOutOfRange { start, points } => write!(
                f,
                "the sampling start {start} is not one of the {points} points"
            ),
            FpsError::ScratchTooSmall { needed, given } => write!(
                f,
                "sampling needs {needed} entries of scratch, {given} given"
            ),
            FpsError::CoordinateOutOfRange { index } => write!(
                f,
                "point {index} is not finite or is outside the fixed-point range"
            ),
            FpsError::TooManyPoints => f.write_str("more points than u32 indices can name"),
        }
    }
}

impl core::error::Error for FpsError {}

impl Display for InferError {
    fn fmt(&self, f: &mut Formatter<'_>) -> Result {
        match self {
            InferError::ScratchTooSmall { needed, given } => write!(
                f,
                "the regressor needs {needed} floats of scratch, {given} given"
            ),
            InferError::InputLength { expected, given } => write!(
                f,
                "{given} descriptor values given, the model reads {expected}"
            ),
            InferError::NonFinite { index } => write!(
                f,
                "point or descriptor {index} holds a NaN or infinite value"
            ),
            InferError::Sampling(e) => write!(f, "sampling failed: {e}"),
            InferError::SampleOutOfRange { index, points } => write!(
                f,
                "sampled index {index} is not one of the scan's {points} points"
            ),
        }
    }
}

impl core::error::Error for InferError {}

impl Display for ScanSetError {
    fn fmt(&self, f: &mut Formatter<'_>) -> Result {
        match self {
            ScanSetError::Frame(e) => write!(f, "{e}"),
            ScanSetError::Truncated => f.write_str("the scan set is cut short"),
            ScanSetError::Malformed => f.write_str(
                "the scan set has bytes after its last scan, d = 0, or a reserved field set",
            ),
            ScanSetError::Misaligned => f.write_str(
                "the scan set is not 4-byte aligned in memory (or the target is big-endian)",
            ),
            ScanSetError::DescriptorLength {
                scan,
                expected,
                given,
            } => write!(
                f,
                "scan {scan} has {given} descriptor values, its points need {expected}"
            ),
            ScanSetError::BufferTooSmall { needed, given } => write!(
                f,
                "the output buffer holds {given} bytes, the scan set needs {needed}"
            ),
        }
    }
}

impl core::error::Error for ScanSetError {}

//! Checksums of the host's files and settings: the CRC-64 that names a configuration (a
//! backbone's, a preprocessing's, a buffer build's inputs). The same function as the
//! trainer's, from the crate below.

pub use flashmix_train::checksum::hash64;

//! The CRC-64 (ECMA-182) that names a configuration: a training run's settings here, a
//! backbone's, a preprocessing's and a buffer build's inputs in the host. One function
//! for the workspace, so that two hashes of the same bytes cannot differ.

/// CRC-64 (ECMA-182) of `bytes`.
pub fn hash64(bytes: &[u8]) -> u64 {
    crc::Crc::<u64>::new(&crc::CRC_64_ECMA_182).checksum(bytes)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_check_value_of_ecma_182() {
        // The catalogue's check value: the CRC of the ASCII digits 1 to 9.
        assert_eq!(super::hash64(b"123456789"), 0x6c40_df5f_0b49_7347);
    }
}

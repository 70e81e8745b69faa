//! What the trainer reads: the [`Samples`] of a scene, from a buffer file in the host or
//! from memory in tests. Region labels and the trainer both read them; neither owns them.

/// Training samples: standardised `M x d` descriptors and a pose per scan.
pub trait Samples: Sync {
    /// Number of scans.
    fn len(&self) -> usize;
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Standardised descriptors of scan `i` into `out` (`M x d`).
    fn tokens(&self, i: usize, out: &mut [f32]);
    /// Translation (metres) and rotation (w, x, y, z) of scan `i`.
    fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]);
    /// What tells these samples from others of the same count (a buffer: its footer's
    /// checksum, which covers the statistics of every record); a checkpoint records it,
    /// so a run resumes only on the data it started on. 0: not told apart.
    fn identity(&self) -> u64 {
        0
    }
}

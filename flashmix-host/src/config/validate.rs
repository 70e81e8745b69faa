//! The range check of every key, gathered from the sections: each stage's settings check
//! their own keys ([`Check`]), so a bad value is reported under its own name.

use super::Config;
use flashmix_train::settings::Check;

impl Config {
    /// Every range check, one per key, with the section it belongs to.
    pub(super) fn checks(&self) -> Vec<(&'static str, Check)> {
        let e = &self.eval;
        let eval = vec![
            Check::new(
                "reloc_m",
                e.reloc_m,
                e.reloc_m.is_finite() && e.reloc_m > 0.0,
                "must be a finite number > 0",
            ),
            Check::new(
                "reloc_deg",
                e.reloc_deg,
                e.reloc_deg.is_finite() && e.reloc_deg > 0.0,
                "must be a finite number > 0",
            ),
        ];
        [
            ("preprocess", self.preprocess.checks()),
            ("buffer", self.buffer.checks()),
            ("simulate", self.simulate.checks()),
            ("model", self.model.checks()),
            ("train", self.train.checks()),
            ("eval", eval),
            ("refine", self.refine.checks()),
        ]
        .into_iter()
        .flat_map(|(section, checks)| checks.into_iter().map(move |c| (section, c)))
        .collect()
    }
}

//! One int8 linear layer against f32, within the analytic bound of `quant`'s docs.

use flashmix_core::blob;
use flashmix_core::linear::{Linear, QuantBuf, Weights};
use flashmix_core::model::{ModelConfig, Precision, TensorId, TensorSpec};
use flashmix_core::quant::Codes;
use flashmix_core::{Blob, quant};
use proptest::prelude::*;

/// The first linear layer (token mixing, `th x m`) of a blob of `cfg`.
fn first_linear<'a>(b: &Blob<'a>, rows: usize, cols: usize) -> Linear<'a> {
    let skip = b
        .config
        .stored_offset(TensorId::TokenIn(0), b.precision)
        .unwrap();
    Linear::parse(&b.payload[skip..], rows, cols, b.precision, 0)
        .unwrap()
        .0
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn int8_linear_within_bound(
        rows in 1usize..24, cols in 1usize..64, n in 1usize..6,
        w in prop::collection::vec(-2.0f32..2.0, 24 * 64),
        b in prop::collection::vec(-1.0f32..1.0, 24),
        x in prop::collection::vec(-3.0f32..3.0, 6 * 64),
        headroom in 1.0f32..2.0,
        dynamic in any::<bool>(),
        non_negative in any::<bool>(),
    ) {
        // A one-layer "model": token mixing with M = cols, token_hidden = rows.
        let cfg = ModelConfig { points: cols as u16, channels: n as u16, mixer_layers: 1,
            token_hidden: rows as u16, channel_hidden: 1, descriptor: 1, predictor_depth: 1,
            predictor_width: 1, regions: 0 };
        let mut params = vec![0.0f32; cfg.param_count()];
        for id in [TensorId::InputStd, TensorId::TranslationScale] {
            let at = cfg.param_offset(id).unwrap();
            params[at..at + if id == TensorId::InputStd { n } else { 1 }].fill(1.0);
        }
        let off = cfg.param_offset(TensorId::TokenIn(0)).unwrap();
        // Non-negative inputs (as after a ReLU) take the unsigned codes when scaled
        // dynamically.
        let x: Vec<f32> = x[..n * cols].iter().map(|v| if non_negative { v.abs() } else { *v }).collect();
        let (w, b, x) = (&w[..rows * cols], &b[..rows], &x[..]);
        let codes = if dynamic { Codes::of(x) } else { Codes::Signed };
        prop_assert_eq!(codes == Codes::Unsigned, dynamic && x.iter().all(|v| *v >= 0.0));
        params[off..off + rows * cols].copy_from_slice(w);
        params[off + rows * cols..off + rows * cols + rows].copy_from_slice(b);
        // Static: one calibrated scale with headroom; dynamic (0): each row's own.
        let s_x = if dynamic { 0.0 } else { quant::scale_for(quant::max_abs(x) * headroom) };
        let mut scales = vec![0.0; cfg.linear_count()];
        scales[0] = s_x;
        let mut fb = vec![0u8; blob::encoded_len(&cfg, Precision::F32, &Default::default()).unwrap()];
        let mut qb = vec![0u8; blob::encoded_len(&cfg, Precision::Int8, &Default::default()).unwrap()];
        blob::encode(&cfg, Precision::F32, &Default::default(), &params, &[], &mut fb).unwrap();
        blob::encode(&cfg, Precision::Int8, &Default::default(), &params, &scales, &mut qb).unwrap();
        let (fblob, qblob) = (Blob::new_checked(&fb).unwrap(), Blob::new_checked(&qb).unwrap());
        prop_assert!(matches!(cfg.for_each_tensor::<()>(|_, _| Ok(())), Ok(())));
        prop_assert_eq!(TensorSpec::Linear { rows, cols }.param_len(), rows * cols + rows);
        let (lf, lq) = (first_linear(&fblob, rows, cols), first_linear(&qblob, rows, cols));
        let Weights::Int8 { row_scale, input_scale, .. } = *lq.weights() else { panic!() };
        prop_assert_eq!(input_scale, s_x);
        let mut yf = vec![0.0; n * rows];
        let mut yq = vec![0.0; n * rows];
        let (mut qv, mut qs, mut row) = (vec![0i16; n * cols], vec![0.0f32; n], vec![0i16; cols]);
        lf.forward(x, &mut yf, &mut QuantBuf::default());
        lq.forward(x, &mut yq, &mut QuantBuf { values: &mut qv, scales: &mut qs, row: &mut row, kernel: None });
        for i in 0..n {
            for r in 0..rows {
                let wr = &w[r * cols..(r + 1) * cols];
                let xi = &x[i * cols..(i + 1) * cols];
                let s_r = row_scale.get(r);
                let s_x = if dynamic { codes.scale_for(quant::max_abs(xi)) } else { s_x };
                prop_assert_eq!(qs[i], s_x);
                let sum_w: f32 = wr.iter().map(|v| v.abs()).sum();
                let sum_x: f32 = xi.iter().map(|v| v.abs()).sum();
                let dot_abs: f32 = wr.iter().zip(xi).map(|(a, c)| (a * c).abs()).sum();
                let bound = s_x / 2.0 * sum_w + s_r / 2.0 * sum_x + cols as f32 * s_r * s_x / 4.0
                    + 1e-5 * (dot_abs + 1.0);
                let err = (yq[i * rows + r] - yf[i * rows + r]).abs();
                prop_assert!(err <= bound, "row {} batch {}: err {} > bound {}", r, i, err, bound);
            }
        }
    }
}

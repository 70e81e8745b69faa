// The learned backbone's network (net.rs), one invocation per point. The host prepends
// the sizes K, G, H1, H2, H3 and D as constants.

const IN: u32 = K * 3u + G;
const X: u32 = H2 + G;
// Offsets into `w`: the trained tensors in file order, then geo.mean and geo.scale.
const W1: u32 = 0u;
const B1: u32 = W1 + H1 * 3u;
const W2: u32 = B1 + H1;
const B2: u32 = W2 + H2 * H1;
const W3: u32 = B2 + H2;
const B3: u32 = W3 + H3 * X;
const W4: u32 = B3 + H3;
const B4: u32 = W4 + D * H3;
const MEAN: u32 = B4 + D;
const SCALE: u32 = MEAN + G;

@group(0) @binding(0) var<storage, read> w: array<f32>;
@group(0) @binding(1) var<storage, read> inp: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<uniform> count: vec4<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let i = id.x;
    if (i >= count.x) {
        return;
    }
    let base = i * IN;
    // Set abstraction: two layers on each neighbour's offset, max over neighbours (the
    // max starts at 0: the layers end in ReLU).
    var g: array<f32, H2>;
    for (var j = 0u; j < K; j++) {
        var h1: array<f32, H1>;
        for (var r = 0u; r < H1; r++) {
            var a = w[B1 + r];
            for (var c = 0u; c < 3u; c++) {
                a += w[W1 + r * 3u + c] * inp[base + j * 3u + c];
            }
            h1[r] = max(a, 0.0);
        }
        for (var r = 0u; r < H2; r++) {
            var a = w[B2 + r];
            for (var c = 0u; c < H1; c++) {
                a += w[W2 + r * H1 + c] * h1[c];
            }
            g[r] = max(g[r], a);
        }
    }
    // The head on [g, standardised geometric descriptor].
    var x: array<f32, X>;
    for (var r = 0u; r < H2; r++) {
        x[r] = g[r];
    }
    for (var c = 0u; c < G; c++) {
        x[H2 + c] = (inp[base + K * 3u + c] - w[MEAN + c]) * w[SCALE + c];
    }
    var z: array<f32, H3>;
    for (var r = 0u; r < H3; r++) {
        var a = w[B3 + r];
        for (var c = 0u; c < X; c++) {
            a += w[W3 + r * X + c] * x[c];
        }
        z[r] = max(a, 0.0);
    }
    var e: array<f32, D>;
    var n2 = 0.0;
    for (var r = 0u; r < D; r++) {
        var a = w[B4 + r];
        for (var c = 0u; c < H3; c++) {
            a += w[W4 + r * H3 + c] * z[c];
        }
        e[r] = a;
        n2 += a * a;
    }
    let gain = sqrt(f32(D)) / max(sqrt(n2), 1e-6);
    for (var r = 0u; r < D; r++) {
        out[i * D + r] = e[r] * gain;
    }
}

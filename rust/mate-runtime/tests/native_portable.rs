//! The native backend with its portable (non-SIMD) kernels, forced through
//! `MATE_NATIVE_KERNELS=portable` (its own test binary: the choice is made once per process),
//! against ONNX Runtime on the fixture teams and the committed paper-size team.

use mate_runtime::{ActionSelection, Backend, Bundle, Team};
use std::path::Path;

#[test]
fn portable_kernels_match_onnxruntime() {
    std::env::set_var(mate_runtime::NATIVE_KERNELS_ENV, "portable");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dirs = ["tests/fixtures/tiny_bundle/mix", "tests/fixtures/tiny_bundle/cen", "models/lbf-8x8-2p-2f-mix-mate"];
    for dir in dirs {
        let bundle = Bundle::open(root.join(dir)).unwrap();
        let m = bundle.manifest().clone();
        let (envs, n, d, e) = (2, m.n_agents, m.obs_dim, m.embedding_dim);
        let mut ort = Team::load_with(&bundle, envs, ActionSelection::Greedy, Backend::OnnxRuntime).unwrap();
        let mut native = Team::load_with(&bundle, envs, ActionSelection::Greedy, Backend::Native).unwrap();
        assert_eq!(mate_runtime::native_kernels(), "portable");
        let (mut a, mut b) = (vec![0i64; envs * n], vec![0i64; envs * n]);
        let (mut ea, mut eb) = (vec![0f32; envs * n * e], vec![0f32; envs * n * e]);
        let mut state = 7u64;
        for t in 0..200 {
            let obs: Vec<f32> = (0..envs * n * d)
                .map(|_| {
                    state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                    (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
                })
                .collect();
            ort.act(&obs, &mut a).unwrap();
            native.act(&obs, &mut b).unwrap();
            for env in 0..envs {
                for i in 0..n {
                    for (x, y) in ort.logits(i, env).iter().zip(native.logits(i, env)) {
                        assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "{dir} step {t}: logits {x} vs {y}");
                    }
                }
            }
            let rewards = vec![0.5f32; envs * n];
            let done: Vec<bool> = (0..envs).map(|env| (t + env) % 50 == 49).collect();
            ort.observe(&obs, &a, &rewards, &done).unwrap();
            native.observe(&obs, &a, &rewards, &done).unwrap();
            ort.embeddings(&mut ea).unwrap();
            native.embeddings(&mut eb).unwrap();
            for (x, y) in ea.iter().zip(&eb) {
                assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "{dir} step {t}: embedding {x} vs {y}");
            }
        }
    }
}

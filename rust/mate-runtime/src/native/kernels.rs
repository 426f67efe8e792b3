//! The arithmetic of the native backend: a register-blocked matrix product and vectorisable
//! activation functions, compiled for AVX-512, for AVX2 + FMA and for the baseline target; the
//! best one the CPU runs is chosen once, at run time.
//!
//! Matrix operands are packed at load into panels of 16 columns (one AVX-512 register, two AVX2
//! registers per row), each panel one contiguous stream, the last one zero-padded. The kernels
//! keep 8–16 independent multiply-add chains in registers (rows × panels of one block), enough
//! to fill both FMA ports; at batch 1 the product is then bound by reading the weights from L2.
//! The activations use a polynomial `exp` (Cephes' single-precision coefficients, relative error
//! about 1e-7) that the compiler vectorises; `libm`'s scalar `expf`/`tanhf` would cost as much as
//! the matrix products of a GRU step.

/// Element-wise functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Unary {
    Relu,
    Sigmoid,
    Tanh,
    Exp,
    Neg,
    Abs,
    Sqrt,
}

/// Columns per panel of a packed matrix operand.
pub(crate) const PANEL: usize = 16;

/// Values in the packed form of a `(k, n)` operand.
pub(crate) fn packed_len(k: usize, n: usize) -> usize {
    n.div_ceil(PANEL) * PANEL * k
}

/// The packed layout of a `(k, n)` matrix operand: for each packed position, the row-major index
/// `p·n + j` it holds, or `None` for padding. Panel `s` holds columns `16s..16s+16` as a `(k, 16)`
/// row-major block; the last panel is padded with zeros past column `n`.
pub(crate) fn panel_order(k: usize, n: usize) -> Vec<Option<usize>> {
    let mut order = Vec::with_capacity(packed_len(k, n));
    for s in 0..n.div_ceil(PANEL) {
        for p in 0..k {
            order.extend((s * PANEL..(s + 1) * PANEL).map(|j| (j < n).then_some(p * n + j)));
        }
    }
    order
}

/// Portable `out += a · b` on the packed operand.
fn gemm_portable(m: usize, k: usize, n: usize, a: &[f32], packed: &[f32], out: &mut [f32]) {
    for s in 0..n.div_ceil(PANEL) {
        let (j0, w) = (s * PANEL, PANEL.min(n - s * PANEL));
        let panel = &packed[s * k * PANEL..(s + 1) * k * PANEL];
        for r in 0..m {
            let mut acc = [0.0f32; PANEL];
            acc[..w].copy_from_slice(&out[r * n + j0..r * n + j0 + w]);
            for (p, brow) in panel.chunks_exact(PANEL).enumerate() {
                let av = a[r * k + p];
                for (x, &bv) in acc.iter_mut().zip(brow) {
                    *x += av * bv;
                }
            }
            out[r * n + j0..r * n + j0 + w].copy_from_slice(&acc[..w]);
        }
    }
}

/// `exp(x)` for `x` in about [-87, 88] (callers clamp), by `2^n · p(r)`, `x = n ln 2 + r`.
///
/// `n` is rounded by adding and subtracting 1.5·2^23, which leaves it in the low bits of the
/// sum's representation: `2^n` is then built from those bits. No float-to-int conversion is
/// needed, so the whole function vectorises (Rust's saturating `as i32` does not).
#[inline(always)]
fn exp_poly(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23
                                     // ln 2 split in two so that n·C1 is exact (Cody–Waite)
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    let r = x - n * C1 - n * C2;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // t's bits are 0x4B40_0000 + n for |n| < 2^22; n + 127 is the biased exponent of 2^n
    let scale = f32::from_bits(t.to_bits().wrapping_sub(0x4B40_0000 - 127) << 23);
    y * scale
}

#[inline(always)]
fn unary_generic(kind: Unary, x: &[f32], out: &mut [f32]) {
    match kind {
        Unary::Relu => out.iter_mut().zip(x).for_each(|(o, &v)| *o = v.max(0.0)),
        Unary::Sigmoid => out.iter_mut().zip(x).for_each(|(o, &v)| *o = 1.0 / (1.0 + exp_poly(-v))),
        // tanh x = 1 − 2 / (e^{2x} + 1); |x| ≥ 9 is ±1 in f32
        Unary::Tanh => out.iter_mut().zip(x).for_each(|(o, &v)| *o = 1.0 - 2.0 / (exp_poly(2.0 * v.clamp(-9.0, 9.0)) + 1.0)),
        Unary::Exp => out.iter_mut().zip(x).for_each(|(o, &v)| *o = if v > 88.7 { f32::INFINITY } else { exp_poly(v) }),
        Unary::Neg => out.iter_mut().zip(x).for_each(|(o, &v)| *o = -v),
        Unary::Abs => out.iter_mut().zip(x).for_each(|(o, &v)| *o = v.abs()),
        Unary::Sqrt => out.iter_mut().zip(x).for_each(|(o, &v)| *o = v.sqrt()),
    }
}

// The only `unsafe` of the crate: explicit SIMD kernels, sound exactly when the CPU has the
// features they are compiled for (`isa()` checks once, at run time) and every pointer offset
// stays inside its slice (checked once per call in `gemm`, before any load).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    use super::PANEL;
    use std::arch::x86_64::*;

    /// AVX-512: `out[i + r, panel s + t] += Σ_p a[i + r, p] · panel[p, ..]` for `R` rows and `S`
    /// panels, `R·S` accumulators; the last panel's columns past `n` are masked off.
    #[target_feature(enable = "avx512f")]
    unsafe fn block512<const R: usize, const S: usize>(
        k: usize,
        n: usize,
        a: *const f32,
        panels: *const f32,
        out: *mut f32,
        last: __mmask16,
    ) {
        let mask = |t: usize| if t + 1 == S { last } else { 0xffff };
        let mut acc = [[_mm512_setzero_ps(); S]; R];
        for (r, acc_r) in acc.iter_mut().enumerate() {
            for (t, x) in acc_r.iter_mut().enumerate() {
                *x = _mm512_maskz_loadu_ps(mask(t), out.add(r * n + t * PANEL));
            }
        }
        for p in 0..k {
            let mut bv = [_mm512_setzero_ps(); S];
            for (t, b) in bv.iter_mut().enumerate() {
                *b = _mm512_loadu_ps(panels.add(t * k * PANEL + p * PANEL));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.add(r * k + p));
                for (x, b) in acc_r.iter_mut().zip(&bv) {
                    *x = _mm512_fmadd_ps(av, *b, *x);
                }
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            for (t, x) in acc_r.iter().enumerate() {
                _mm512_mask_storeu_ps(out.add(r * n + t * PANEL), mask(t), *x);
            }
        }
    }

    /// Every row of `S` panels: blocks of 8 rows, then single rows.
    #[target_feature(enable = "avx512f")]
    unsafe fn rows512<const S: usize>(m: usize, k: usize, n: usize, a: *const f32, panels: *const f32, out: *mut f32, last: __mmask16) {
        let mut i = 0;
        while i + 8 <= m {
            block512::<8, S>(k, n, a.add(i * k), panels, out.add(i * n), last);
            i += 8;
        }
        while i < m {
            block512::<1, S>(k, n, a.add(i * k), panels, out.add(i * n), last);
            i += 1;
        }
    }

    /// AVX2: the same with two registers per panel row and full panels only.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block256<const R: usize, const S: usize>(k: usize, n: usize, a: *const f32, panels: *const f32, out: *mut f32) {
        let mut acc = [[[_mm256_setzero_ps(); 2]; S]; R];
        for (r, acc_r) in acc.iter_mut().enumerate() {
            for (t, x) in acc_r.iter_mut().enumerate() {
                x[0] = _mm256_loadu_ps(out.add(r * n + t * PANEL));
                x[1] = _mm256_loadu_ps(out.add(r * n + t * PANEL + 8));
            }
        }
        for p in 0..k {
            let mut bv = [[_mm256_setzero_ps(); 2]; S];
            for (t, b) in bv.iter_mut().enumerate() {
                let at = panels.add(t * k * PANEL + p * PANEL);
                b[0] = _mm256_loadu_ps(at);
                b[1] = _mm256_loadu_ps(at.add(8));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let av = _mm256_set1_ps(*a.add(r * k + p));
                for (x, b) in acc_r.iter_mut().zip(&bv) {
                    x[0] = _mm256_fmadd_ps(av, b[0], x[0]);
                    x[1] = _mm256_fmadd_ps(av, b[1], x[1]);
                }
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            for (t, x) in acc_r.iter().enumerate() {
                _mm256_storeu_ps(out.add(r * n + t * PANEL), x[0]);
                _mm256_storeu_ps(out.add(r * n + t * PANEL + 8), x[1]);
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    fn unary_avx2(kind: super::Unary, x: &[f32], out: &mut [f32]) {
        super::unary_generic(kind, x, out);
    }

    #[target_feature(enable = "avx512f")]
    fn unary_avx512(kind: super::Unary, x: &[f32], out: &mut [f32]) {
        super::unary_generic(kind, x, out);
    }

    /// Whether the CPU runs the kernels of level `isa` (2 = AVX-512F, 1 = AVX2 + FMA).
    pub(super) fn supported(isa: u8) -> bool {
        match isa {
            2 => is_x86_feature_detected!("avx512f"),
            1 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            _ => false,
        }
    }

    /// Panels outermost in groups (a group stays in L1 across the row blocks), then row blocks.
    /// AVX-512: 8 rows × 2 panels, or for fewer rows 1 row × 8/4/2/1 panels. AVX2: 4 rows × 1
    /// panel or 1 row × 4 panels, the padded last panel through a 16-wide scratch row.
    pub(super) fn gemm(isa: u8, m: usize, k: usize, n: usize, a: &[f32], packed: &[f32], out: &mut [f32]) {
        let panels = n.div_ceil(PANEL);
        assert!(supported(isa), "SIMD kernels need a CPU with them");
        assert!(a.len() >= m * k && packed.len() >= panels * PANEL * k && out.len() >= m * n, "gemm operand lengths");
        let (ap, bp, op) = (a.as_ptr(), packed.as_ptr(), out.as_mut_ptr());
        let last = match n % PANEL {
            0 => 0xffff,
            w => (1u16 << w) - 1,
        };
        // SAFETY (every block call): the CPU has the block's features (asserted above). A block
        // on rows i..i+R (≤ m) and panels s..s+S (≤ panels) reads a[(i + r)·k + p] for p < k,
        // packed[(s + t)·16k + 16p + c] for c < 16, and reads and writes out[(i + r)·n + 16(s + t) + c]
        // for c < 16 where 16(s + t) + c < n (the AVX-512 mask; AVX2 blocks get only full panels):
        // all inside the lengths asserted above.
        let (full, s_end) = if isa == 2 { (panels, panels) } else { (n / PANEL, n / PANEL) };
        let mut s = 0;
        while s < s_end {
            let group = if isa == 2 && m < 8 {
                [8, 4, 2, 1].into_iter().find(|&g| s + g <= s_end).unwrap_or(1)
            } else if isa == 2 {
                if s + 2 <= s_end {
                    2
                } else {
                    1
                }
            } else if m < 4 && s + 4 <= s_end {
                4
            } else {
                1
            };
            let lm = if s + group == full && !n.is_multiple_of(PANEL) { last } else { 0xffff };
            let (bs, os) = (unsafe { bp.add(s * k * PANEL) }, unsafe { op.add(s * PANEL) });
            let mut i = 0;
            unsafe {
                match (isa, group) {
                    (2, 2) => rows512::<2>(m, k, n, ap, bs, os, lm),
                    (2, 1) => rows512::<1>(m, k, n, ap, bs, os, lm),
                    (2, g) => {
                        for i in 0..m {
                            let (ai, oi) = (ap.add(i * k), os.add(i * n));
                            match g {
                                8 => block512::<1, 8>(k, n, ai, bs, oi, lm),
                                _ => block512::<1, 4>(k, n, ai, bs, oi, lm),
                            }
                        }
                    }
                    (_, 4) => {
                        for i in 0..m {
                            block256::<1, 4>(k, n, ap.add(i * k), bs, os.add(i * n));
                        }
                    }
                    _ => {
                        while i + 4 <= m {
                            block256::<4, 1>(k, n, ap.add(i * k), bs, os.add(i * n));
                            i += 4;
                        }
                        while i < m {
                            block256::<1, 1>(k, n, ap.add(i * k), bs, os.add(i * n));
                            i += 1;
                        }
                    }
                }
            }
            s += group;
        }
        if isa == 1 && full < panels {
            // AVX2, the padded last panel: through a 16-wide scratch row
            let (j0, w) = (full * PANEL, n - full * PANEL);
            let mut row = [0.0f32; PANEL];
            for i in 0..m {
                row[..w].copy_from_slice(&out[i * n + j0..i * n + n]);
                row[w..].fill(0.0);
                // SAFETY: as above, with `row` as a 1 × 16 output (n = 16).
                unsafe { block256::<1, 1>(k, PANEL, ap.add(i * k), bp.add(full * k * PANEL), row.as_mut_ptr()) };
                out[i * n + j0..i * n + n].copy_from_slice(&row[..w]);
            }
        }
    }

    pub(super) fn unary(isa: u8, kind: super::Unary, x: &[f32], out: &mut [f32]) {
        assert!(supported(isa), "SIMD kernels need a CPU with them");
        // SAFETY: the CPU has the function's features (asserted above).
        unsafe {
            if isa == 2 {
                unary_avx512(kind, x, out)
            } else {
                unary_avx2(kind, x, out)
            }
        }
    }
}

/// Environment variable capping the kernels' instruction set: `portable`, `avx2` or `avx512`
/// (default: the best the CPU runs). The native backend's results are bit-identical across
/// machines that use the same kernels; this pins them.
pub const KERNELS_ENV: &str = "MATE_NATIVE_KERNELS";

/// The SIMD level the kernels use (x86-64: 2 = AVX-512F, 1 = AVX2 + FMA, 0 = portable code):
/// the best the CPU runs, capped by [`KERNELS_ENV`]; decided once per process.
pub(crate) fn isa() -> u8 {
    #[cfg(target_arch = "x86_64")]
    {
        static ISA: std::sync::OnceLock<u8> = std::sync::OnceLock::new();
        *ISA.get_or_init(|| {
            let cap = match std::env::var(KERNELS_ENV).as_deref() {
                Ok("portable") => 0,
                Ok("avx2") => 1,
                _ => 2,
            };
            [2, 1].into_iter().find(|&l| l <= cap && x86::supported(l)).unwrap_or(0)
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        0
    }
}

/// The kernels in use, by name (`portable`, `avx2`, `avx512`).
pub fn kernels_name() -> &'static str {
    ["portable", "avx2", "avx512"][usize::from(isa())]
}

/// `out  # (m, n) += a  # (m, k) · b  # (k, n)`, `a` and `out` row-major, `b` packed in
/// [`panel_order`]. Lengths are the caller's invariant (checked when the plan is built).
pub(crate) fn gemm_acc(m: usize, k: usize, n: usize, a: &[f32], packed: &[f32], out: &mut [f32]) {
    gemm_with(isa(), m, k, n, a, packed, out);
}

fn gemm_with(isa: u8, m: usize, k: usize, n: usize, a: &[f32], packed: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if isa > 0 {
        return x86::gemm(isa, m, k, n, a, packed, out);
    }
    let _ = isa;
    gemm_portable(m, k, n, a, packed, out);
}

/// `out = f(x)` element-wise.
pub(crate) fn unary(kind: Unary, x: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if isa() > 0 {
        return x86::unary(isa(), kind, x, out);
    }
    unary_generic(kind, x, out);
}

/// Pack a row-major `(k, n)` matrix in [`panel_order`].
#[cfg(test)]
fn pack(k: usize, n: usize, b: &[f32]) -> Vec<f32> {
    panel_order(k, n).iter().map(|i| i.map_or(0.0, |i| b[i])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f32], b: &[f32]) -> Vec<f64> {
        let mut out = vec![0.0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|p| f64::from(a[i * k + p]) * f64::from(b[p * n + j])).sum();
            }
        }
        out
    }

    #[test]
    fn gemm_matches_a_naive_product_at_every_blocking() {
        let mut seed = 1u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        for &(m, k, n) in &[
            (1, 1, 1),
            (1, 75, 128),
            (1, 128, 384),
            (2, 7, 70),
            (3, 5, 17),
            (4, 64, 6),
            (5, 9, 65),
            (6, 3, 80),
            (64, 128, 384),
            (1, 64, 48),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| next()).collect();
            let b: Vec<f32> = (0..k * n).map(|_| next()).collect();
            let want = naive(m, k, n, &a, &b);
            let packed = pack(k, n, &b);
            // every kernel set this CPU runs (the AVX2 one too where AVX-512 would be chosen)
            #[cfg(target_arch = "x86_64")]
            let levels: Vec<u8> = (0..=2).filter(|&l| l == 0 || x86::supported(l)).collect();
            #[cfg(not(target_arch = "x86_64"))]
            let levels = vec![0u8];
            for &level in &levels {
                let mut out = vec![0.25f32; m * n]; // accumulates onto what is there
                gemm_with(level, m, k, n, &a, &packed, &mut out);
                for (i, (&g, &w)) in out.iter().zip(&want).enumerate() {
                    assert!((f64::from(g) - 0.25 - w).abs() < 1e-4, "level {level} ({m},{k},{n})[{i}]: {g} vs {}", w + 0.25);
                }
            }
        }
    }

    #[test]
    fn activations_match_the_standard_library() {
        let xs: Vec<f32> = (-2000..=2000).map(|i| i as f32 * 0.01).chain([-100.0, -90.0, 90.0, 100.0]).collect();
        let mut out = vec![0.0; xs.len()];
        for (kind, f) in [
            (Unary::Sigmoid, (|x: f64| 1.0 / (1.0 + (-x).exp())) as fn(f64) -> f64),
            (Unary::Tanh, f64::tanh),
            (Unary::Relu, |x: f64| x.max(0.0)),
        ] {
            for simd_path in [false, true] {
                if simd_path {
                    unary(kind, &xs, &mut out);
                } else {
                    unary_generic(kind, &xs, &mut out);
                }
                for (&x, &y) in xs.iter().zip(&out) {
                    let want = f(f64::from(x));
                    assert!((f64::from(y) - want).abs() <= 2e-7 + 2e-7 * want.abs(), "{kind:?}({x}) = {y}, want {want}");
                }
            }
        }
        unary(Unary::Exp, &xs, &mut out);
        for (&x, &y) in xs.iter().zip(&out) {
            let want = f64::from(x).exp();
            if want < 1e30 && want > 1e-30 {
                assert!((f64::from(y) - want).abs() <= 3e-7 * want, "exp({x}) = {y}, want {want}");
            }
        }
    }
}

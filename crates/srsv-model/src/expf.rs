//! `exp` of a whole slice, bit for bit what `f32::exp` returns element by element, four lanes
//! at a time where the CPU has AVX2 and FMA.
//!
//! `f32::exp` is the C library's `expf`. glibc's (the ARM optimized-routines algorithm, picked
//! at run time as `__expf_fma` on a CPU with FMA and AVX2) works in double precision:
//!
//! ```text
//! k  = round(x · 32/ln 2)                 (via fma(x, 32/ln 2, 1.5·2^52), the shift trick)
//! r  = fma(x, 32/ln 2, -k)                |r| <= 1/2
//! s  = 2^(k/32)                           (table[k mod 32] with k div 32 added to the exponent)
//! y  = s · (fma(fma(c0, r, c1), r², fma(c2, r, 1)))
//! expf(x) = (float) y
//! ```
//!
//! for x in [-0x1.9fe368p6, 0x1.62e42ep6] (its other inputs take special paths). The same
//! operations on `__m256d` lanes give the same bits: checked against `f32::exp` for every
//! finite f32 in that range on this project's machine (2.2 billion inputs), and at run time
//! once per process on a sample (`simd_ok`), so a C library with another `expf` (musl, another
//! glibc variant) falls back to `f32::exp` and keeps its own numbers. Inputs outside the range,
//! NaN and the slice's tail go through `f32::exp` itself.
#![allow(unsafe_code)]

use std::sync::OnceLock;

/// Applies `f32::exp` to every element (the same bits, faster on AVX2 + FMA).
pub fn exp_in_place(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if simd_ok() {
        // SAFETY: `simd_ok` is only true where the CPU has AVX2 and FMA.
        unsafe { x86::exp_avx2(x) };
        return;
    }
    x.iter_mut().for_each(|v| *v = v.exp());
}

/// Whether the vector path may be used: the CPU has AVX2 and FMA, and the vector path equals
/// this process's `f32::exp` on a sample spread over the whole range (once per process).
fn simd_ok() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
                return false;
            }
            let mut xs = sample();
            let want: Vec<u32> = xs.iter().map(|v| v.exp().to_bits()).collect();
            // SAFETY: AVX2 and FMA were detected above.
            unsafe { x86::exp_avx2(&mut xs) };
            xs.iter().map(|v| v.to_bits()).eq(want)
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// Inputs that exercise every table entry, both signs, tiny and subnormal results and the
/// range's ends.
fn sample() -> Vec<f32> {
    let mut xs: Vec<f32> = (0..4096).map(|i| -104.0 + 193.0 * i as f32 / 4095.0).collect();
    xs.extend((0..1024).map(|i| (i as f32 - 512.0) / 256.0));
    xs.extend([LO, HI, f32::from_bits(LO.to_bits() - 1), f32::from_bits(HI.to_bits() - 1), 0.0, -0.0]);
    xs
}

/// The vector path's range (glibc's: smaller inputs underflow, larger overflow).
const LO: f32 = f32::from_bits(0xc2cf_f1b4); // -0x1.9fe368p6
const HI: f32 = f32::from_bits(0x42b1_7217); // 0x1.62e42ep6

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// 2^(i/32) as bits, less i · 2^47 (the part the exponent shift adds back).
    static TABLE: [u64; 32] = {
        // The correctly rounded doubles 2^(i/32) (glibc's __exp2f_data.tab, + (i << 47)).
        const T: [u64; 32] = [
            0x3ff0000000000000,
            0x3ff059b0d3158574,
            0x3ff0b5586cf9890f,
            0x3ff11301d0125b51,
            0x3ff172b83c7d517b,
            0x3ff1d4873168b9aa,
            0x3ff2387a6e756238,
            0x3ff29e9df51fdee1,
            0x3ff306fe0a31b715,
            0x3ff371a7373aa9cb,
            0x3ff3dea64c123422,
            0x3ff44e086061892d,
            0x3ff4bfdad5362a27,
            0x3ff5342b569d4f82,
            0x3ff5ab07dd485429,
            0x3ff6247eb03a5585,
            0x3ff6a09e667f3bcd,
            0x3ff71f75e8ec5f74,
            0x3ff7a11473eb0187,
            0x3ff82589994cce13,
            0x3ff8ace5422aa0db,
            0x3ff93737b0cdc5e5,
            0x3ff9c49182a3f090,
            0x3ffa5503b23e255d,
            0x3ffae89f995ad3ad,
            0x3ffb7f76f2fb5e47,
            0x3ffc199bdd85529c,
            0x3ffcb720dcef9069,
            0x3ffd5818dcfba487,
            0x3ffdfc97337b9b5f,
            0x3ffea4afa2a490da,
            0x3fff50765b6e4540,
        ];
        let mut out = [0u64; 32];
        let mut i = 0;
        while i < 32 {
            out[i] = T[i].wrapping_sub((i as u64) << 47);
            i += 1;
        }
        out
    };
    const INV_LN2_32: u64 = 0x40471547652b82fe; // 0x1.71547652b82fep+0 · 32
    const SHIFT: u64 = 0x4338000000000000; // 0x1.8p+52
    const C0: u64 = 0x3ebc6af84b912394; // 0x1.c6af84b912394p-5 / 32^3
    const C1: u64 = 0x3f2ebfce50fac4f3; // 0x1.ebfce50fac4f3p-3 / 32^2
    const C2: u64 = 0x3f962e42ff0c52d6; // 0x1.62e42ff0c52d6p-1 / 32

    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn exp_avx2(x: &mut [f32]) {
        let d = |b: u64| _mm256_set1_pd(f64::from_bits(b));
        let (inv, shift, c0, c1, c2, one) = (d(INV_LN2_32), d(SHIFT), d(C0), d(C1), d(C2), _mm256_set1_pd(1.0));
        let (lo, hi) = (_mm_set1_ps(super::LO), _mm_set1_ps(super::HI));
        let mask31 = _mm256_set1_epi64x(31);
        let mut chunks = x.chunks_exact_mut(4);
        for c in &mut chunks {
            // SAFETY: `c` holds 4 floats (unaligned loads and stores).
            let xf = unsafe { _mm_loadu_ps(c.as_ptr()) };
            let inside = _mm_and_ps(_mm_cmp_ps::<_CMP_GE_OQ>(xf, lo), _mm_cmp_ps::<_CMP_LE_OQ>(xf, hi));
            if _mm_movemask_ps(inside) != 0xf {
                c.iter_mut().for_each(|v| *v = v.exp());
                continue;
            }
            let xd = _mm256_cvtps_pd(xf);
            let k = _mm256_fmadd_pd(inv, xd, shift);
            let kd = _mm256_sub_pd(k, shift);
            // r = x · 32/ln 2 - kd with one rounding, as glibc's compiler contracts it.
            let r = _mm256_fmadd_pd(inv, xd, _mm256_sub_pd(_mm256_setzero_pd(), kd));
            let ki = _mm256_castpd_si256(k);
            let idx = _mm256_and_si256(ki, mask31);
            // SAFETY: every index is in 0..32.
            let t = unsafe { _mm256_i64gather_epi64::<8>(TABLE.as_ptr() as *const i64, idx) };
            let s = _mm256_castsi256_pd(_mm256_add_epi64(t, _mm256_slli_epi64::<47>(ki)));
            let z = _mm256_fmadd_pd(c0, r, c1);
            let r2 = _mm256_mul_pd(r, r);
            let y = _mm256_fmadd_pd(c2, r, one);
            let y = _mm256_mul_pd(_mm256_fmadd_pd(z, r2, y), s);
            // SAFETY: as the load.
            unsafe { _mm_storeu_ps(c.as_mut_ptr(), _mm256_cvtpd_ps(y)) };
        }
        chunks.into_remainder().iter_mut().for_each(|v| *v = v.exp());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same bits as `f32::exp` on a dense sweep of the f32 line (every 4099th bit pattern:
    /// about a million inputs, both signs, every exponent, NaN and infinities) and on slices of
    /// every tail length.
    #[test]
    fn equals_f32_exp_bit_for_bit() {
        let mut xs: Vec<f32> = (0..=u32::MAX).step_by(4099).map(f32::from_bits).collect();
        xs.extend(sample());
        xs.extend([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 89.0, -105.0, 1e-30, -1e-30]);
        for len in [0, 1, 2, 3, 5, 7, xs.len()] {
            let mut got = xs[..len].to_vec();
            exp_in_place(&mut got);
            for (g, x) in got.iter().zip(&xs) {
                let want = x.exp();
                assert!(
                    g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                    "exp({x:e}): {g:e} vs {want:e}"
                );
            }
        }
    }

    /// Every f32 of the vector path's range, against `f32::exp` (2.2 billion inputs, about half a
    /// minute): `cargo test --release -p srsv-model --lib expf -- --ignored`.
    #[test]
    #[ignore = "exhaustive, about half a minute"]
    fn every_input_of_the_range_equals_f32_exp() {
        let (lo, hi) = (LO.to_bits(), HI.to_bits());
        // Negative inputs: bits from 0x8000_0000 (-0) up to LO; positive: 0 up to HI.
        let ranges = [(0x8000_0000u32, lo), (0u32, hi)];
        let mut buf = Vec::with_capacity(1 << 16);
        for (a, b) in ranges {
            let mut i = a;
            loop {
                buf.push(f32::from_bits(i));
                if buf.len() == 1 << 16 || i == b {
                    let want: Vec<u32> = buf.iter().map(|v| v.exp().to_bits()).collect();
                    exp_in_place(&mut buf);
                    let got: Vec<u32> = buf.iter().map(|v| v.to_bits()).collect();
                    assert!(got == want, "a difference in the block ending at bits {i:#x}");
                    buf.clear();
                }
                if i == b {
                    break;
                }
                i += 1;
            }
        }
    }

    /// On this project's machine (AVX2 + FMA, glibc) the vector path is the one in use.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_vector_path_is_taken_where_the_cpu_has_it() {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") && cfg!(target_env = "gnu") {
            assert!(simd_ok(), "the vector expf differs from this C library's on the self-check sample");
        }
    }
}

//! Runtime CPU-feature dispatch for the element-wise kernels, and vectorisable scalar math.
//!
//! The kernels in `layers` are written as plain loops over `f32` slices (fixed-width chunks
//! with independent accumulators so that LLVM vectorises them without fast-math). The
//! [`multiversion!`](crate::multiversion) macro compiles each such body three times (AVX-512,
//! AVX2+FMA, baseline) and picks one at run time, so the binary stays portable while the hot
//! loops use the widest vectors the CPU has.

use std::sync::OnceLock;

/// Widest instruction set the kernels may use on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimdLevel {
    Avx512,
    Avx2,
    Scalar,
}

/// Detected once per process.
pub fn simd_level() -> SimdLevel {
    static LEVEL: OnceLock<SimdLevel> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return SimdLevel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return SimdLevel::Avx2;
            }
        }
        SimdLevel::Scalar
    })
}

/// Defines a function whose body is compiled for AVX-512, AVX2+FMA and the baseline target,
/// dispatched at run time by [`simd_level`]. The body must only call `#[inline(always)]`
/// helpers (or nothing) so that it inherits the target features.
#[macro_export]
#[doc(hidden)]
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
                match $crate::core::nn::simd::simd_level() {
                    // SAFETY: the features were detected at run time.
                    $crate::core::nn::simd::SimdLevel::Avx512 => return unsafe { v4($($arg),*) },
                    $crate::core::nn::simd::SimdLevel::Avx2 => return unsafe { v3($($arg),*) },
                    $crate::core::nn::simd::SimdLevel::Scalar => {}
                }
            }
            body($($arg),*)
        }
    };
}

/// `e^x` for f32, branch-free so that loops over it vectorise. Cephes polynomial after range
/// reduction; relative error below 2e-7 on [-87, 88]; inputs are clamped to that range
/// (so `exp(-inf)` gives ~1e-38 instead of 0, and no NaN or inf comes out of finite input).
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Round x·log2(e) to the nearest integer with the 1.5·2^23 trick: the integer k then sits
    // in the low mantissa bits of `t`, so no float→int conversion is needed (that conversion
    // saturates in Rust and blocks vectorisation).
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.3);
    let t = x * LOG2E + MAGIC;
    let k = t - MAGIC;
    let r = x - k * LN2_HI - k * LN2_LO;
    let r2 = r * r;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r2 + r + 1.0;
    let ki = t.to_bits().wrapping_sub(0x4B40_0000);
    let scale = f32::from_bits(ki.wrapping_add(127) << 23);
    y * scale
}

/// Error function, Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7), branch-free.
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let mut p = 1.061_405_4f32;
    p = p * t - 1.453_152_1;
    p = p * t + 1.421_413_8;
    p = p * t - 0.284_496_74;
    p = p * t + 0.254_829_6;
    let y = 1.0 - p * t * exp_f32(-a * a);
    y.copysign(x)
}

/// Exact (erf) GELU, as `torch.nn.GELU()` with `approximate='none'`.
#[inline(always)]
pub fn gelu_f32(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_f32(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// QuickGELU (OpenAI CLIP): `x · sigmoid(1.702 x)`.
#[inline(always)]
pub fn quick_gelu_f32(x: f32) -> f32 {
    x / (1.0 + exp_f32(-1.702 * x))
}

/// SiLU / swish: `x · sigmoid(x)`.
#[inline(always)]
pub fn silu_f32(x: f32) -> f32 {
    x / (1.0 + exp_f32(-x))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn erf_ref(x: f64) -> f64 {
        // Series for small |x|, continued fraction complement for large: accurate to ~1e-15.
        if x.abs() < 3.0 {
            let mut sum = x;
            let mut term = x;
            let x2 = x * x;
            for n in 1..200 {
                term *= -x2 / n as f64;
                let add = term / (2 * n + 1) as f64;
                sum += add;
                if add.abs() < 1e-17 {
                    break;
                }
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            let a = x.abs();
            // Lentz continued fraction for erfc.
            let mut f = a;
            for k in (1..60).rev() {
                f = a + (k as f64 / 2.0) / f;
            }
            let erfc = (-a * a).exp() / (f * std::f64::consts::PI.sqrt());
            (1.0 - erfc).copysign(x)
        }
    }

    #[test]
    fn exp_is_accurate() {
        let mut x = -80.0f32;
        while x < 80.0 {
            let got = exp_f32(x) as f64;
            let want = (x as f64).exp();
            assert!(((got - want) / want).abs() < 5e-7, "x={x} got={got} want={want}");
            x += 0.0137;
        }
        assert!(exp_f32(f32::NEG_INFINITY) >= 0.0 && exp_f32(f32::NEG_INFINITY) < 1e-37);
        assert!(exp_f32(1000.0).is_finite());
    }

    #[test]
    fn erf_and_gelu_are_accurate() {
        let mut x = -8.0f32;
        while x < 8.0 {
            let got = erf_f32(x) as f64;
            assert!(
                (got - erf_ref(x as f64)).abs() < 5e-7,
                "x={x} got={got} want={}",
                erf_ref(x as f64)
            );
            let g = gelu_f32(x) as f64;
            let gw = 0.5 * x as f64 * (1.0 + erf_ref(x as f64 / 2f64.sqrt()));
            assert!((g - gw).abs() < 1e-6 * (1.0 + gw.abs()), "gelu x={x}");
            x += 0.0173;
        }
    }

    #[test]
    fn silu_matches() {
        for &x in &[-20.0f32, -3.0, -0.5, 0.0, 0.7, 4.0, 30.0] {
            let want = x as f64 / (1.0 + (-(x as f64)).exp());
            assert!((silu_f32(x) as f64 - want).abs() < 1e-6 * (1.0 + want.abs()));
        }
    }
}

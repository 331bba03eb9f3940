//! Hot loops compiled three times, for the x86-64 baseline, for AVX2 and for AVX-512, with the
//! choice made at run time, so that one binary runs on any x86-64 machine and uses the wider
//! instructions where the CPU has them.
//!
//! A loop body passed to [`widest`] is compiled into a function with the widest instructions
//! the CPU has enabled (together with everything it calls that is `#[inline(always)]` or
//! inlined) only if the closure itself is inlined there, so every caller writes it
//! `widest(#[inline(always)] || ...)`: a plain closure with a large body stays a baseline
//! function of its own that the wrapper merely calls (the SPH loops ran that way, unseen, until
//! `perf annotate` showed no VEX instruction in them). Rust never fuses a multiply and an add
//! on its own, so every path does the same IEEE operations in the same order and gives the same
//! bits; explicit vector code (the AVX-512 loops of the density sums, the candidate scans, the
//! gravity lists) keeps that order too, and tests compare it with the scalar code bit for bit.
//! `TREESPH_SIMD=avx2` stops at AVX2, `baseline` (or `reference`) forces the baseline path.

use std::sync::OnceLock;

/// Whether [`widest`] takes the AVX2 path: the CPU reports AVX2 and `TREESPH_SIMD` does not
/// ask for the baseline.
pub fn avx2() -> bool {
    static AVX2: OnceLock<bool> = OnceLock::new();
    *AVX2.get_or_init(|| {
        let forced_off = matches!(std::env::var("TREESPH_SIMD").ok().as_deref(), Some("baseline" | "reference"));
        #[cfg(target_arch = "x86_64")]
        let available = std::arch::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let available = false;
        available && !forced_off
    })
}

/// Whether the explicit AVX-512 loops run: the CPU reports AVX-512F and `TREESPH_SIMD` does
/// not ask for a narrower path (`baseline`, `reference` or `avx2`).
pub fn avx512() -> bool {
    static AVX512: OnceLock<bool> = OnceLock::new();
    *AVX512.get_or_init(|| {
        let forced_off =
            matches!(std::env::var("TREESPH_SIMD").ok().as_deref(), Some("baseline" | "reference" | "avx2"));
        #[cfg(target_arch = "x86_64")]
        let available = std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("popcnt");
        #[cfg(not(target_arch = "x86_64"))]
        let available = false;
        available && !forced_off
    })
}

/// Whether `TREESPH_SIMD=reference` asks for the plain sequential loops that the vectorised
/// ones are tested against (read once).
pub fn reference() -> bool {
    static REFERENCE: OnceLock<bool> = OnceLock::new();
    *REFERENCE.get_or_init(|| std::env::var("TREESPH_SIMD").ok().as_deref() == Some("reference"))
}

/// Runs `f`, compiled for AVX-512 when [`avx512`] holds, else for AVX2 when [`avx2`] holds,
/// where `f` is an `#[inline(always)]` closure (module documentation).
#[inline(always)]
pub fn widest<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        #[target_feature(enable = "avx512f,avx2,popcnt")]
        #[inline]
        unsafe fn with_avx512<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        // SAFETY: `avx512()` holds only when the CPU reports AVX-512F and POPCNT (and with them AVX2).
        return unsafe { with_avx512(f) };
    }
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        #[target_feature(enable = "avx2")]
        #[inline]
        unsafe fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        // SAFETY: `avx2()` holds only when the CPU reports AVX2.
        return unsafe { with_avx2(f) };
    }
    f()
}

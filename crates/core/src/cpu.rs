//! Hot loops compiled twice, for the x86-64 baseline and for AVX2, with the choice made at run
//! time, so that one binary runs on any x86-64 machine and uses the wider instructions where
//! the CPU has them.
//!
//! A loop body passed to [`widest`] is compiled into a function with AVX2 enabled (together
//! with everything it calls that is `#[inline(always)]` or inlined) only if the closure itself
//! is inlined there, so every caller writes it `widest(#[inline(always)] || ...)`: a plain
//! closure with a large body stays a baseline function of its own that the AVX2 wrapper merely
//! calls (the SPH loops ran that way, unseen, until `perf annotate` showed no VEX instruction
//! in them). Without FMA enabled the
//! compiler fuses no multiply–add, so both paths do the same IEEE operations in the same order
//! and give the same bits. `TREESPH_SIMD=baseline` (or `reference`) forces the baseline path.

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

/// Runs `f`, compiled for AVX2 when [`avx2`] holds and `f` is an `#[inline(always)]` closure
/// (module documentation).
#[inline(always)]
pub fn widest<R>(f: impl FnOnce() -> R) -> R {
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

//! The instruction sets the kernels of [`crate::cpu`] are compiled for (the products, the
//! heads, the sine and cosine, the octaves), detected once at run time: the one choice
//! every kernel family dispatches on (`dispatch!` in [`crate::cpu`]).
//!
//! Every kernel computes each output with the same sequence of IEEE operations (fused
//! multiply-adds in a fixed order) whatever the vector width, so the three levels give
//! the same bits: the choice only changes the speed.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set, in the order of [`best`]'s preference (a level runs where every
/// level above it runs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// Portable code (fused multiply-adds through libm's `fma` where the CPU lacks them).
    Scalar,
    /// x86-64 AVX2 + FMA: 8 f32 (4 f64) lanes.
    Avx2,
    /// x86-64 AVX-512 (F, DQ, VL) + FMA: 16 f32 (8 f64) lanes.
    Avx512,
}

static LEVEL: AtomicU8 = AtomicU8::new(u8::MAX);

thread_local! {
    static OVERRIDE: std::cell::Cell<Option<Isa>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with the kernels called from this thread using `isa` (one of [`available`])
/// instead of the best one: tests compare the levels bit for bit. Work that `f` hands to
/// other threads keeps their own level.
pub fn with_isa<R>(isa: Isa, f: impl FnOnce() -> R) -> R {
    assert!(isa <= best(), "{isa:?} does not run on this CPU");
    let before = OVERRIDE.with(|o| o.replace(Some(isa)));
    let out = f();
    OVERRIDE.with(|o| o.set(before));
    out
}

/// The instruction set the kernels use on this thread: the best this CPU runs, unless
/// [`with_isa`] says otherwise.
pub fn detected() -> Isa {
    OVERRIDE.with(|o| o.get()).unwrap_or_else(best)
}

/// The best instruction set this CPU runs.
pub fn best() -> Isa {
    match LEVEL.load(Ordering::Relaxed) {
        0 => Isa::Scalar,
        1 => Isa::Avx2,
        2 => Isa::Avx512,
        _ => {
            let isa = probe();
            LEVEL.store(isa as u8, Ordering::Relaxed);
            isa
        }
    }
}

/// Every level this CPU runs, lowest first (tests compare them bit for bit).
pub fn available() -> Vec<Isa> {
    [Isa::Scalar, Isa::Avx2, Isa::Avx512]
        .into_iter()
        .filter(|&i| i <= best())
        .collect()
}

#[cfg(target_arch = "x86_64")]
fn probe() -> Isa {
    use std::arch::is_x86_feature_detected as has;
    if has!("avx512f") && has!("avx512dq") && has!("avx512vl") && has!("fma") {
        Isa::Avx512
    } else if has!("avx2") && has!("fma") {
        Isa::Avx2
    } else {
        Isa::Scalar
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn probe() -> Isa {
    Isa::Scalar
}

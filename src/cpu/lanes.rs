//! The lane trait: a vector of f32 lanes and the operations the kernels built on it need
//! (the products' tiles, [`crate::cpu::gemm`]), implemented once per instruction set, in
//! its file ([`super::scalar`], `avx2`, `avx512`); and [`from_fn`], the always-inlined
//! array builder of the lane code.
//!
//! The methods are `unsafe` for one reason common to all: an implementation's intrinsics
//! exist only on a CPU that runs its instruction set, and the methods are compiled into
//! (always inlined in) that set's entry points, whose `#[target_feature]`s they need.

/// A vector of f32 lanes and the operations the tiles need.
///
/// Every method is `#[inline(always)]` in every implementation, so that it compiles into
/// the instruction set's entry point with that set's target features.
pub(super) trait Lanes {
    /// Lanes per vector.
    const V: usize;
    /// Widest panel, in vectors, that leaves registers for the B row and a broadcast.
    const NV_MAX: usize;
    /// Whether the products' panels copy B's panel rows together first (measured where
    /// set; see `PACK_MIN_STRIDE` in [`super::gemm`]).
    const PACK_B: bool;
    type F: Copy;
    /// All lanes +0.
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU.
    unsafe fn zero() -> Self::F;
    /// Every lane `x`.
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU.
    unsafe fn splat(x: f32) -> Self::F;
    /// The V floats from `p` (any alignment).
    ///
    /// # Safety
    /// `p` addresses V readable f32s, and the implementation's instruction set runs on this
    /// CPU.
    unsafe fn load(p: *const f32) -> Self::F;
    /// `v` to the V floats from `p` (any alignment).
    ///
    /// # Safety
    /// `p` addresses V writable f32s no live reference covers, and the implementation's
    /// instruction set runs on this CPU.
    unsafe fn store(p: *mut f32, v: Self::F);
    /// Asks for the cache line holding `p` ahead of its read (results unchanged).
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU (`p` is a hint, never read:
    /// any address will do).
    unsafe fn prefetch(p: *const f32);
    /// a·b + c, one rounding.
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU.
    unsafe fn fma(a: Self::F, b: Self::F, c: Self::F) -> Self::F;
    /// a + b.
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU.
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F;
    /// a where a > 0, else +0 (NaN → 0).
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU.
    unsafe fn relu(a: Self::F) -> Self::F;
    /// g where y > 0, else +0.
    ///
    /// # Safety
    /// The implementation's instruction set runs on this CPU.
    unsafe fn keep_where_positive(g: Self::F, y: Self::F) -> Self::F;
}

/// `std::array::from_fn` for the lane code of the instruction sets' entry points, always
/// inlined (the closure with it: small, called from one place). A `from_fn` the compiler
/// leaves out of line is compiled for the baseline x86-64, outside the entry point's target
/// features, so its intrinsics and multiply-adds become calls (seen once, in IPE's
/// dampings: the encoding 2× slower).
#[inline(always)]
pub(super) fn from_fn<T: Copy, const N: usize>(mut f: impl FnMut(usize) -> T) -> [T; N] {
    let mut out = [std::mem::MaybeUninit::<T>::uninit(); N];
    for (i, o) in out.iter_mut().enumerate() {
        o.write(f(i));
    }
    // SAFETY: every element was written above, and MaybeUninit<T> has T's layout.
    unsafe { std::mem::transmute_copy(&out) }
}

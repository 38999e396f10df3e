//! Matrix products on f32 slices through gemm's kernels (`gemm-f32`, AVX-512 or AVX2
//! chosen at run time): the one place that calls them, for the benchmark's ceilings and
//! LPIPS' convolutions.

/// `c (m×n) = a (m×k) · b (k×n)`, all row-major, with the thread count of the current
/// rayon pool (the benchmark's ceiling is measured with it).
pub fn product(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize) {
    product_on(a, b, c, m, k, n, rayon::current_num_threads())
}

/// [`product`] on this thread only (the caller parallelises over tiles).
pub fn product_on_this_thread(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize) {
    product_on(a, b, c, m, k, n, 1)
}

fn product_on(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize, threads: usize) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "product: slices shorter than {m}×{k}·{k}×{n}"
    );
    let (dst, lhs, rhs) = (c.as_mut_ptr(), a.as_ptr(), b.as_ptr());
    // SAFETY: the lengths are checked above; `c` is a unique borrow.
    unsafe {
        matmul(
            m,
            n,
            k,
            dst,
            [n, 1],
            false,
            lhs,
            [k, 1],
            rhs,
            [n, 1],
            threads,
        )
    }
}

/// `dst (m×n) [+]= lhs (m×k) · rhs (k×n)` with [row, column] strides, through gemm's f32
/// kernels (`gemm-f32`, what the `gemm` front crate dispatches f32 to) on `threads`
/// threads of the current rayon pool (1: this thread only).
///
/// # Safety
/// `dst`, `lhs` and `rhs` must address every element their sizes and strides reach, and
/// `dst` must not overlap the inputs.
#[allow(clippy::too_many_arguments)]
unsafe fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_strides: [usize; 2],
    accumulate: bool,
    lhs: *const f32,
    lhs_strides: [usize; 2],
    rhs: *const f32,
    rhs_strides: [usize; 2],
    threads: usize,
) {
    let parallelism = if threads > 1 {
        gemm_common::Parallelism::Rayon(threads)
    } else {
        gemm_common::Parallelism::None
    };
    let [dst_rs, dst_cs] = dst_strides.map(|s| s as isize);
    let [lhs_rs, lhs_cs] = lhs_strides.map(|s| s as isize);
    let [rhs_rs, rhs_cs] = rhs_strides.map(|s| s as isize);
    // The kernels want a column-oriented destination: a row-major product is computed as
    // its transpose, dstᵀ = rhsᵀ·lhsᵀ (what the `gemm` front crate does before dispatch).
    let (m, n, dst_rs, dst_cs, lhs, lhs_rs, lhs_cs, rhs, rhs_rs, rhs_cs) = if dst_cs < dst_rs {
        (
            n, m, dst_cs, dst_rs, rhs, rhs_cs, rhs_rs, lhs, lhs_cs, lhs_rs,
        )
    } else {
        (
            m, n, dst_rs, dst_cs, lhs, lhs_rs, lhs_cs, rhs, rhs_rs, rhs_cs,
        )
    };
    gemm_f32::gemm::f32::get_gemm_fn()(
        m,
        n,
        k,
        dst,
        dst_cs,
        dst_rs,
        accumulate,
        lhs,
        lhs_cs,
        lhs_rs,
        rhs,
        rhs_cs,
        rhs_rs,
        1.0,
        1.0,
        false,
        false,
        false,
        parallelism,
    )
}

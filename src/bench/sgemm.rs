use std::time::Instant;

/// Measured f32 GEMM throughput in GFLOPS: the best of `repeats` runs of an m x k by k x n
/// product on all rayon threads, through the `gemm` crate (the kernel burn's flex backend uses).
pub fn sgemm_gflops(m: usize, k: usize, n: usize, repeats: usize) -> f64 {
    let a = vec![1.0f32; m * k];
    let b = vec![0.5f32; k * n];
    let mut c = vec![0.0f32; m * n];
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        // SAFETY: the slices hold exactly m*k, k*n and m*n row-major elements, as the strides say.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(0),
            );
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    assert!(
        (c[0] - 0.5 * k as f32).abs() < 1e-3 * k as f32,
        "gemm gave a wrong product"
    );
    2.0 * (m * k * n) as f64 / best / 1e9
}

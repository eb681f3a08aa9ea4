//! CPU features the vector kernels need, detected once per process.
//!
//! Every kernel that has an AVX2 + FMA or AVX-512 form asks here, so one environment
//! variable switches a whole run to the portable code for comparison: `RGBN_PORTABLE=1`
//! turns off AVX2 (and with it AVX-512), `RGBN_NO_AVX512=1` only AVX-512.

/// Whether the AVX2 + FMA kernels run on this CPU (`RGBN_PORTABLE=1` says no).
pub fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| {
            std::env::var_os("RGBN_PORTABLE").is_none()
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU has AVX-512F and VL (`RGBN_NO_AVX512=1` says no).
#[cfg(target_arch = "x86_64")]
pub fn avx512_available() -> bool {
    static AVX512: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVX512.get_or_init(|| {
        std::env::var_os("RGBN_NO_AVX512").is_none()
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
    })
}

//! Wider vectors where the CPU has them. The baseline x86-64 target compiles loops to
//! 4-lane SSE; [`wide`] runs a kernel compiled for AVX2 (8 lanes) when the CPU reports it,
//! else as it is. No fused multiply-add is enabled, so both paths round alike and give
//! the same bits.

/// A loop for [`wide`], its arguments as fields. `run` must be `#[inline(always)]`, and so
/// must what it calls: only code inlined into the AVX2 function is compiled for AVX2 (a
/// closure would not do: the compiler may place its body in another codegen unit).
pub trait Kernel {
    type Output;
    fn run(self) -> Self::Output;
}

/// `kernel.run()`, compiled for AVX2 where this CPU has it.
#[inline(always)]
pub fn wide<K: Kernel>(kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        fn with_avx2<K: Kernel>(kernel: K) -> K::Output {
            kernel.run()
        }
        // SAFETY: the CPU was just found to support AVX2, the one precondition of a
        // `target_feature` function.
        return unsafe { with_avx2(kernel) };
    }
    kernel.run()
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Scale<'a>(&'a [f32]);

    impl Kernel for Scale<'_> {
        type Output = Vec<f32>;
        #[inline(always)]
        fn run(self) -> Vec<f32> {
            self.0.iter().map(|v| 0.3 / v.sqrt() - v * 1.1).collect()
        }
    }

    #[test]
    fn the_wide_path_gives_the_same_bits() {
        let data: Vec<f32> = (0..1001).map(|i| (i as f32 * 0.37).sin() + 1.5).collect();
        assert_eq!(wide(Scale(&data)), Scale(&data).run());
    }
}

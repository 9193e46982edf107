//! Wider vectors where the CPU has them. The baseline x86-64 target compiles loops to
//! 4-lane SSE; [`wide`] runs a kernel compiled for AVX2 (8 lanes) when given the proof
//! that the CPU has it, else as it is. No fused multiply-add is enabled, so both paths
//! round alike and give the same bits.
//!
//! The proofs ([`Avx`], [`Avx2`]) are found once, when a plan is made (an FFT plan, a
//! solver's state), and carried by it: the hot loops never ask the CPU again, and code
//! that holds no proof cannot take a vector path.

/// Proof that this CPU has AVX: only [`Avx::detect`] makes one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Avx(());

impl Avx {
    /// The proof, where the CPU has AVX.
    pub fn detect() -> Option<Avx> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            return Some(Avx(()));
        }
        None
    }
}

/// Proof that this CPU has AVX2: only [`Avx2::detect`] makes one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Avx2(());

impl Avx2 {
    /// The proof, where the CPU has AVX2.
    pub fn detect() -> Option<Avx2> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Some(Avx2(()));
        }
        None
    }
}

/// A loop for [`wide`], its arguments as fields. `run` must be `#[inline(always)]`, and so
/// must what it calls: only code inlined into the AVX2 function is compiled for AVX2 (a
/// closure would not do: the compiler may place its body in another codegen unit).
pub trait Kernel {
    type Output;
    fn run(self) -> Self::Output;
}

/// `kernel.run()`, compiled for AVX2 when given the proof that this CPU has it.
#[inline(always)]
pub fn wide<K: Kernel>(avx2: Option<Avx2>, kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    if avx2.is_some() {
        #[target_feature(enable = "avx2")]
        fn with_avx2<K: Kernel>(kernel: K) -> K::Output {
            kernel.run()
        }
        // SAFETY: the token proves the CPU supports AVX2, the one precondition of a
        // `target_feature` function.
        return unsafe { with_avx2(kernel) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = avx2;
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
        assert_eq!(wide(Avx2::detect(), Scale(&data)), Scale(&data).run());
        assert_eq!(wide(None, Scale(&data)), Scale(&data).run());
    }
}

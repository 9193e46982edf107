//! The base layer: helpers every other layer may use and that use nothing of accom's —
//! FFT plans, atomic file writes, the error of a file not read or written, column sidecars of tables, input files with limits, config-file field checks, CSV tables, content hashes,
//! the seeded generator and AVX2 dispatch.

pub mod atomic_file;
pub mod columns;
pub mod fft;
pub mod fields;
pub mod file_error;
pub mod hash;
pub mod input_file;
pub mod npy;
mod real_rows;
pub mod rng;
pub mod robust;
pub mod simd;
pub mod table;

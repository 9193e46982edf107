//! Round-trip time of a verified set (set + read-back) on the pseudo-terminal, and the
//! throughput of a burst of 1000 sets. Run: `cargo bench --bench lens`.

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};

use accom::hardware::optotune::{DriverConfig, Optotune};
use accom::hardware::sim::{EmulatorConfig, LensEmulator};

fn setup(reply_latency: Duration) -> (LensEmulator, Optotune) {
    let emu = LensEmulator::spawn(EmulatorConfig {
        reply_latency,
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let driver =
        Optotune::open(emu.port_path().to_str().unwrap(), DriverConfig::default()).expect("driver");
    (emu, driver)
}

/// Median and 99th percentile of single verified sets, printed once (criterion reports
/// means and medians, not tails).
fn percentiles(label: &str, reply_latency: Duration) {
    let (_emu, mut driver) = setup(reply_latency);
    let mut times: Vec<Duration> = (0..2000)
        .map(|i| {
            let ma = f64::from(i % 200);
            let started = Instant::now();
            driver.set_current_ma(ma).expect("set");
            started.elapsed()
        })
        .collect();
    times.sort();
    let at = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
    println!(
        "{label}: verified set median {:.1} µs, p99 {:.1} µs, max {:.1} µs (n = {})",
        at(0.5).as_secs_f64() * 1e6,
        at(0.99).as_secs_f64() * 1e6,
        at(1.0).as_secs_f64() * 1e6,
        times.len()
    );
}

fn bench(c: &mut Criterion) {
    percentiles("emulator latency 0", Duration::ZERO);
    percentiles("emulator latency 0.5 ms", Duration::from_micros(500));
    for (name, latency) in [
        ("latency-0", Duration::ZERO),
        ("latency-0.5ms", Duration::from_micros(500)),
    ] {
        let (_emu, mut driver) = setup(latency);
        let mut i = 0u32;
        c.bench_function(&format!("verified_set/{name}"), |b| {
            b.iter(|| {
                i = i.wrapping_add(1);
                driver.set_current_ma(f64::from(i % 200)).expect("set")
            })
        });
        let mut group = c.benchmark_group(format!("burst_1000_sets/{name}"));
        group.sample_size(10);
        group.bench_function("verified", |b| {
            b.iter(|| {
                for k in 0..1000 {
                    driver.set_current_ma(f64::from(k % 200)).expect("set");
                }
            })
        });
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);

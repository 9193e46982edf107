//! Stimulus solvers on a 1920×1080 RGB textured plane at +1.4 D (ChromaBlur), against
//! the speed goals of issue 2. Run: `cargo bench --bench render`.

use criterion::{Criterion, criterion_group, criterion_main};
use rayon::prelude::*;

use accom::render::admm::{AdmmOptions, admm};
use accom::render::conv::{Boundary, Convolver};
use accom::render::methods::Viewing;
use accom::render::objective::Problem;
use accom::render::plane::{Filter, Plane};
use accom::render::scene::noise_texture;
use accom::render::tikhonov::{Prior, tikhonov};
use accom::render::tv::TvKind;

struct Channel {
    target: Plane,
    screen: Filter,
}

fn channels() -> Vec<Channel> {
    let (h, w) = (1080, 1920);
    let texture = noise_texture(h, w, 1, 1.0, 0.5, 0.2);
    let viewing = Viewing::line_primaries(1.1, 6.0, [620.0, 530.0, 455.0], 1).unwrap();
    (0..3)
        .map(|p| {
            let natural = viewing.kernel(p, 1.4, 1.0, 1.1).unwrap();
            let target = Convolver::new(h, w, &natural, Boundary::Circular).apply(&texture);
            Channel {
                target,
                screen: viewing.screen_kernel(p, 1.1).unwrap(),
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let channels = channels();
    let mut group = c.benchmark_group("stimulus_1920x1080_rgb");
    group.sample_size(10);
    group.bench_function("tikhonov", |b| {
        b.iter(|| {
            // The three primaries are independent and solved in parallel, as `render` does.
            channels.par_iter().for_each(|ch| {
                tikhonov(
                    &ch.target,
                    &ch.screen,
                    Boundary::Circular,
                    Prior::Gradient,
                    1e-3,
                );
            })
        })
    });
    group.bench_function("admm_100_iterations", |b| {
        b.iter(|| {
            channels.par_iter().for_each(|ch| {
                let problem = Problem {
                    target: ch.target.clone(),
                    filter: ch.screen.clone(),
                    boundary: Boundary::Circular,
                    tv: TvKind::Isotropic,
                    psi: 1e-3,
                };
                // The defaults' ρ (scaled: 0.01 at ψ = 0.001) and α, without early stops.
                let defaults = AdmmOptions::default();
                let options = AdmmOptions::fixed(
                    100,
                    defaults.rho,
                    defaults.adaptive_rho,
                    defaults.relaxation,
                );
                admm(&problem, &options, None).expect("a finite solve");
            })
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

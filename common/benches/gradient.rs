//! The gradient kernel: ∇L of every swarm for N = 16, 256 and 4096 individuals in total, two
//! swarms of N/2 each, at random feasible positions (seeded, every pair well clear of contact).
//!
//! Throughput is counted in ORDERED pairs, N·(N−1), which is what the sums of eq. (10) run
//! over; so criterion's "elem/s" is ordered pairs per second. Because criterion prints only
//! time and rate, the bench ends with its own best-of-rounds timing and prints ns per ordered
//! pair directly (the number the kernel's target, ≤ 1.5 ns at N = 4096, is stated in).
//!
//!     cargo bench -p lbcs-common --bench gradient            # criterion + ns/pair table
//!     cargo bench -p lbcs-common --bench gradient -- 4096    # criterion filter

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput};
use lbcs::model::{Gains, Model, SwarmParams, SwarmPositions};
use nalgebra::Vector2;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

const SIZES: [usize; 3] = [16, 256, 4096];

/// Lattice pitch and jitter of the start positions: with radius 0.5 (contact at distance 1),
/// two points of neighbouring cells are at least PITCH − 2·JITTER = 1.5 apart, so Q and W are
/// ≥ ½(1.5² − 1) ≈ 0.63 and no pair is near contact.
const PITCH: f64 = 3.0;
const JITTER: f64 = 0.75;

/// Two swarms of n/2 with the paper's gains, mixed on one jittered lattice (as when the two
/// swarms pass through each other), targets far outside it.
fn setup(n: usize, seed: u64) -> (Model, Vec<SwarmPositions>) {
    assert!(n.is_multiple_of(2));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;

    let side = (n as f64).sqrt().ceil() as usize;
    // Fisher–Yates over the cells, so the two swarms interleave at random.
    let mut cells: Vec<usize> = (0..side * side).collect();
    for i in (1..cells.len()).rev() {
        let j = ((unit() * (i + 1) as f64) as usize).min(i);
        cells.swap(i, j);
    }
    let mut swarms = vec![SwarmPositions::default(), SwarmPositions::default()];
    for (k, &cell) in cells[..n].iter().enumerate() {
        let (cx, cy) = ((cell % side) as f64, (cell / side) as f64);
        let s = &mut swarms[k % 2];
        s.xs.push(PITCH * cx + JITTER * (2.0 * unit() - 1.0));
        s.ys.push(PITCH * cy + JITTER * (2.0 * unit() - 1.0));
    }
    let far = PITCH * side as f64 + 50.0;
    let params = |target: Vector2<f64>| SwarmParams {
        count: n / 2,
        radius: 0.5,
        target,
        target_radius: 0.5,
        gains: Gains::PAPER,
    };
    let model = Model::new(
        vec![
            params(Vector2::new(far, far)),
            params(Vector2::new(-50.0, far)),
        ],
        vec![],
    );
    (model, swarms)
}

fn ordered_pairs(n: usize) -> u64 {
    (n * (n - 1)) as u64
}

/// What an agent does for its swarm, done for every swarm: centres, then `eval_swarm`.
fn all_gradients(model: &Model, all: &[SwarmPositions], grads: &mut [SwarmPositions]) -> f64 {
    let centres = model.centres(all);
    let mut s = 0.0;
    for (p, g) in grads.iter_mut().enumerate() {
        s += model.eval_swarm(p, all, &centres, g).s;
    }
    s
}

fn criterion_benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("gradient");
    for n in SIZES {
        let (model, all) = setup(n, 7);
        let mut grads = vec![SwarmPositions::default(); all.len()];
        group.throughput(Throughput::Elements(ordered_pairs(n)));
        if n >= 4096 {
            // ~20 ms per call: criterion's default 100 samples would take minutes.
            group.sample_size(20);
            group.measurement_time(Duration::from_secs(8));
        } else {
            group.sample_size(50);
            group.measurement_time(Duration::from_secs(3));
        }
        group.bench_with_input(BenchmarkId::new("eval_swarm", n), &n, |b, _| {
            b.iter(|| all_gradients(&model, black_box(&all), &mut grads))
        });
        group.bench_with_input(BenchmarkId::new("evaluate", n), &n, |b, _| {
            b.iter(|| model.evaluate(black_box(&all)).lyapunov)
        });
    }
    group.finish();
}

/// Best and median of `rounds` timings, each the mean over a batch of ~`batch` wall time.
/// The best is the number to quote on a shared, noisy machine: noise only ever adds time, and
/// many short batches give the best a fair chance to catch the core undisturbed.
fn time_per_call(mut f: impl FnMut(), rounds: usize, batch: Duration) -> (f64, f64) {
    let start = Instant::now();
    f();
    let one = start.elapsed().max(Duration::from_nanos(100));
    let iters = (batch.as_secs_f64() / one.as_secs_f64()).ceil().max(1.0) as u32;
    let mut per_call: Vec<f64> = (0..rounds)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..iters {
                f();
            }
            t.elapsed().as_secs_f64() * 1e9 / f64::from(iters)
        })
        .collect();
    per_call.sort_by(f64::total_cmp);
    (per_call[0], per_call[rounds / 2])
}

fn print_ns_per_pair() {
    println!();
    println!("ns per ORDERED pair, N·(N−1) pairs, centres + eval_swarm for both swarms:");
    println!(
        "{:>6} {:>12} {:>12} {:>14}",
        "N", "best ns/pr", "median", "best ms/call"
    );
    for n in SIZES {
        let (model, all) = setup(n, 7);
        let mut grads = vec![SwarmPositions::default(); all.len()];
        let (best, median) = time_per_call(
            || {
                black_box(all_gradients(&model, black_box(&all), &mut grads));
            },
            60,
            Duration::from_millis(20),
        );
        let pairs = ordered_pairs(n) as f64;
        println!(
            "{n:>6} {:>12.3} {:>12.3} {:>14.3}",
            best / pairs,
            median / pairs,
            best * 1e-6
        );
    }
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    criterion_benches(&mut c);
    c.final_summary();
    // `cargo test --benches` runs this binary without `--bench` (criterion's quick test
    // mode); the timing table is only for real bench runs.
    if std::env::args().any(|a| a == "--bench") {
        print_ns_per_pair();
    }
}

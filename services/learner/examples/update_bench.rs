//! Learner update throughput (forward + backward + Adam, samples/s, minibatch 256) of the
//! default's net (tiny, goal frame, the surface-rule range-rate channel) with `pool = "both"` and
//! with `pool = "time"`, on the system allocator (glibc's malloc here). `update_bench_mimalloc` is
//! the same measurement on mimalloc, the `dynav` binary's allocator; run the two one after the
//! other on a quiet machine:
//!
//!     cargo run --release -p dynav-learner --example update_bench [SAMPLES] [ROUNDS]
//!     cargo run --release -p dynav-learner --example update_bench_mimalloc [SAMPLES] [ROUNDS]

fn main() -> Result<(), Box<dyn std::error::Error>> {
    run("system")
}

/// Parses `[SAMPLES] [ROUNDS]` (default 4096, 3) and prints one line per round, naming the
/// allocator the binary runs on.
pub fn run(allocator: &str) -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let samples: usize = args.next().map_or(Ok(4096), |s| s.parse())?;
    let rounds: usize = args.next().map_or(Ok(3), |s| s.parse())?;
    for (round, (both, time)) in dynav_learner::bench::pool_rates(samples, rounds)?.into_iter().enumerate() {
        println!(
            "{allocator} allocator, round {round}: pool both {both:6.0} samples/s, pool time {time:6.0} samples/s"
        );
    }
    Ok(())
}

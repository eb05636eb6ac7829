//! `update_bench` on mimalloc, the `dynav` binary's global allocator:
//!
//!     cargo run --release -p dynav-learner --example update_bench_mimalloc [SAMPLES] [ROUNDS]

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

// The measurement itself (its `main` is that example's, unused here).
#[allow(dead_code)]
#[path = "update_bench.rs"]
mod update_bench;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    update_bench::run("mimalloc")
}

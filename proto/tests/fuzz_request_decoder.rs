//! Property-based fuzzing of the policy server's request decoder: whatever bytes arrive on
//! `dynav/policy/{name}/act`, decoding and validating an `ActRequest` returns a value or an
//! error, never panics, and never accepts a request that breaks the contract.
//! 100,000 random payloads and 100,000 mutations of valid ones, from a seeded ChaCha generator
//! (the same cases every run; a failure names its case number).
//!
//! No proptest: shrinking is of no use to inputs this small, and its `std` feature turns on
//! regex-syntax's default feature in the test build only, which changed that crate's hash and
//! rebuilt everything above it (regex, tracing-subscriber, zenoh, burn) a second time beside the
//! `cargo build -p dynav` copy.

use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::{ActRequest, OBS_MAP_LEN};
use dynav_proto::msg::std_msgs::Header;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn valid(batch: u32) -> Vec<u8> {
    let mut r = ActRequest::new(Header::new(7, "f"), "p", ActRequest::MODE_STOCHASTIC, 3);
    for i in 0..batch {
        r.push(i, &vec![0.5; OBS_MAP_LEN], [1.0, 2.0, 3.0, 4.0], [5.0, 6.0]).expect("push");
    }
    cdr::encode(&r).expect("encode")
}

fn check(bytes: &[u8]) {
    if let Ok(req) = cdr::decode::<ActRequest>(bytes) {
        if req.validate().is_ok() {
            let n = req.batch as usize;
            assert!(n >= 1);
            assert_eq!(req.agent_ids.len(), n);
            assert_eq!(req.obstacle_map.len(), n * OBS_MAP_LEN);
            assert_eq!(req.state.len(), n * 4);
            assert_eq!(req.command.len(), n * 2);
            assert!(req.obstacle_map.iter().chain(&req.state).chain(&req.command).all(|v| v.is_finite()));
        }
    }
}

/// Runs `case` on `cases` inputs drawn by `draw` from a fixed seed; a panic names the case.
fn cases<T: std::fmt::Debug>(cases: u32, mut draw: impl FnMut(&mut ChaCha8Rng) -> T, case: impl Fn(&T)) {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for i in 0..cases {
        let input = draw(&mut rng);
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| case(&input))).is_err() {
            panic!("case {i} panicked on {input:?}");
        }
    }
}

#[test]
fn random_payloads_never_panic() {
    let draw = |r: &mut ChaCha8Rng| {
        let n = r.random_range(0..256);
        (0..n).map(|_| r.random::<u8>()).collect::<Vec<u8>>()
    };
    cases(100_000, draw, |bytes| {
        check(bytes);
        // With a valid little-endian header in front, the body parser is reached every time.
        let mut framed = vec![0u8, 1, 0, 0];
        framed.extend_from_slice(bytes);
        check(&framed);
    });
}

#[test]
fn mutated_valid_requests_never_panic_or_pass_broken() {
    let base: Vec<Vec<u8>> = [1u32, 2].iter().map(|&b| valid(b)).collect();
    let draw = |r: &mut ChaCha8Rng| {
        let flips: Vec<(u16, u8)> = (0..r.random_range(1..8)).map(|_| (r.random(), r.random())).collect();
        (r.random_range(0usize..2), flips, r.random::<u16>(), r.random::<bool>())
    };
    cases(100_000, draw, |(which, flips, cut, truncate)| {
        let mut bytes = base[*which].clone();
        let len = bytes.len();
        for &(pos, val) in flips {
            // Bias mutations towards the header and the length fields at the front.
            let i = if pos % 2 == 0 { (pos as usize) % 96 } else { (pos as usize) % len };
            bytes[i % len] = val;
        }
        if *truncate {
            bytes.truncate((*cut as usize) % len);
        }
        check(&bytes);
    });
}

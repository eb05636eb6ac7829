//! Property-based fuzzing of the policy server's request decoder: whatever bytes arrive on
//! `dynav/policy/{name}/act`, decoding and validating an `ActRequest` returns a value or an
//! error, never panics, and never accepts a request that breaks the contract.
//! 100,000 random payloads and 100,000 mutations of valid ones (proptest, deterministic seed).

use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::{ActRequest, OBS_MAP_LEN};
use dynav_proto::msg::std_msgs::Header;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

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

fn runner(cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        Config { cases, failure_persistence: None, ..Config::default() },
        TestRng::from_seed(RngAlgorithm::ChaCha, &[42; 32]),
    )
}

#[test]
fn random_payloads_never_panic() {
    runner(100_000)
        .run(&proptest::collection::vec(any::<u8>(), 0..256), |bytes| {
            check(&bytes);
            // With a valid little-endian header in front, the body parser is reached every time.
            let mut framed = vec![0u8, 1, 0, 0];
            framed.extend_from_slice(&bytes);
            check(&framed);
            Ok(())
        })
        .expect("no panic");
}

#[test]
fn mutated_valid_requests_never_panic_or_pass_broken() {
    let base: Vec<Vec<u8>> = [1u32, 2].iter().map(|&b| valid(b)).collect();
    let strategy =
        (0usize..2, proptest::collection::vec((any::<u16>(), any::<u8>()), 1..8), any::<u16>(), any::<bool>());
    runner(100_000)
        .run(&strategy, |(which, flips, cut, truncate)| {
            let mut bytes = base[which].clone();
            let len = bytes.len();
            for (pos, val) in flips {
                // Bias mutations towards the header and the length fields at the front.
                let i = if pos % 2 == 0 { (pos as usize) % 96 } else { (pos as usize) % len };
                bytes[i % len] = val;
            }
            if truncate {
                bytes.truncate((cut as usize) % len);
            }
            check(&bytes);
            Ok(())
        })
        .expect("no panic");
}

//! The `dynav` binary as a user runs it: the README's demo, `dynav sim`, and clear errors.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn dynav() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dynav"));
    c.env("RUST_LOG", "warn");
    c
}

#[test]
fn demo_flies_scenario_one_over_the_bus_and_prints_metrics() {
    let out = dynav().args(["demo", "--episodes", "4", "--agents", "2"]).output().expect("run dynav demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "demo failed: {}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("outcome"), "{stdout}");
    assert!(stdout.contains("episodes 4 "), "{stdout}");
    let rows = stdout.lines().filter(|l| l.contains(" s1 ")).count();
    assert_eq!(rows, 4, "{stdout}");
    // Flown by the embedded trained policy through the policy server, not the controller.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("flown by policy \"dynav-default\""), "{stderr}");
    assert!(stdout.contains(" 0 policy failures"), "{stdout}");
}

#[test]
fn demo_with_the_goal_seeker_baseline() {
    let out = dynav().args(["demo", "--episodes", "2", "--agents", "2", "--goal-seeker"]).output().expect("run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("straight-to-goal controller"));
    assert!(stdout.contains("episodes 2 "), "{stdout}");
}

#[test]
fn sim_runs_a_bounded_session_with_the_goal_seeker() {
    let out = dynav()
        .args(["sim", "--agents", "2", "--episodes", "3", "--rate", "0", "--scenario", "4", "--lidar", "mid360"])
        .output()
        .expect("run dynav sim");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("episodes 3 "), "{stdout}");
    assert!(stdout.contains(" s4 "), "{stdout}");
}

#[test]
fn sim_stops_cleanly_on_sigterm() {
    // A session far longer than the test: only the signal ends it.
    let mut child = dynav()
        .args(["sim", "--agents", "1", "--episodes", "1000000", "--rate", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start dynav sim");
    // Drain both pipes while it runs: the episode table can outgrow a pipe's buffer, and a
    // child blocked on a full pipe would never exit.
    let drain = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let stdout = drain(Box::new(child.stdout.take().expect("stdout")));
    let stderr = drain(Box::new(child.stderr.take().expect("stderr")));
    std::thread::sleep(Duration::from_millis(1500));
    assert!(child.try_wait().expect("try_wait").is_none(), "dynav sim ended before the signal");
    let ok = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("kill").success();
    assert!(ok, "kill -TERM");
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().expect("try_wait").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("dynav sim did not exit within 30 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = child.wait().expect("wait");
    let (stdout, stderr) = (stdout.join().expect("stdout reader"), stderr.join().expect("stderr reader"));
    assert_eq!(status.code(), Some(0), "{stderr}\n{stdout}");
    assert!(stdout.contains("episodes "), "the summary is printed: {stdout}");
}

#[test]
fn bad_arguments_get_clear_errors() {
    let cases: [(&[&str], &str); 4] = [
        (&["sim", "--scenario", "9", "--episodes", "1"], "unknown scenario"),
        (&["sim", "--lidar", "velodyne", "--episodes", "1"], "unknown --lidar"),
        (&["sim", "--listen", "127.0.0.1:7447", "--episodes", "1"], "not of the form"),
        (&["sim", "--config", "/nonexistent/sim.toml"], "cannot read the sim config /nonexistent/sim.toml"),
    ];
    for (args, want) in cases {
        let out = dynav().args(args).output().expect("run dynav");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(stderr.contains(want), "{args:?}: {stderr}");
    }
}

#[test]
fn config_errors_name_the_key() {
    let dir = std::env::temp_dir().join(format!("dynav-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("sim.toml");
    std::fs::write(&path, "[reward]\nk_p = -1.0\n").expect("write config");
    let out = dynav().args(["sim", "--episodes", "1", "--config"]).arg(&path).output().expect("run dynav");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("reward.k_p"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_runs_hand_written_pilots_on_the_same_episodes() {
    let dir = dynav_tests::TempDir::new("eval-planners");
    let run = |planner: &str| {
        let json = dir.path().join(format!("{planner}.json"));
        let out = dynav()
            .args(["eval", "--planner", planner, "--episodes", "6", "--scenarios", "4", "--envs", "3", "--json"])
            .arg(&json)
            .output()
            .expect("run dynav eval");
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "{planner}: {}\n{stdout}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains(&format!("planner {planner}")), "{stdout}");
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
        assert_eq!(v["planner"], planner);
        assert_eq!(v["results"][0]["episodes"], 6);
        assert!(stdout.contains("t_p_ms") && stdout.contains("t_p (ms per decision"), "{stdout}");
        let rate = v["results"][0]["success_rate"].as_f64().expect("rate");
        // Everything but the measured processing time repeats exactly on the same seeds.
        let mut results = v["results"].clone();
        for r in results.as_array_mut().expect("results") {
            assert!(r["processing"]["t_p_ms"].as_f64().is_some_and(|t| t >= 0.0), "{r}");
            r.as_object_mut().expect("object").remove("processing");
        }
        (results, rate)
    };
    // Hovering never reaches a goal; the blind flyer reaches some in the obstacle-free-ish s4.
    let (_, hover) = run("hover");
    assert_eq!(hover, 0.0);
    let (first, straight) = run("straight");
    assert!(straight > 0.0, "{first}");
    // Same seeds, same episodes, same results.
    let (again, _) = run("straight");
    assert_eq!(first, again);
    let (_, sensor) = run("sensor");
    assert!((0.0..=1.0).contains(&sensor));
    // Exactly one of --model and --planner, and a known planner.
    let out = dynav().args(["eval", "--planner", "vfh", "--episodes", "1"]).output().expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("hover, straight, sensor, privileged"));
    let out = dynav().args(["eval", "--episodes", "1"]).output().expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--model"), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn eval_of_a_model_ends_with_the_blind_flyer_on_the_same_episodes() {
    let dir = dynav_tests::TempDir::new("eval-blind");
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    let common = ["eval", "--episodes", "6", "--scenarios", "1,4", "--envs", "3", "--json"];
    let json = dir.path().join("model.json");
    let out = dynav().args(common).arg(&json).arg("--model").arg(&model).output().expect("run dynav eval");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("beside the blind straight-to-goal flyer"), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    // The blind rows are `--planner straight` on the same episodes, exactly.
    let planner_json = dir.path().join("straight.json");
    let out = dynav().args(common).arg(&planner_json).args(["--planner", "straight"]).output().expect("run");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let p: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&planner_json).expect("json")).expect("parse");
    for k in 0..2 {
        for field in ["scenario", "success_rate", "collision_rate", "episodes"] {
            assert_eq!(v["blind"][k][field], p["results"][k][field], "{field} of row {k}");
        }
        let rate = |j: &serde_json::Value| j["success_rate"].as_f64().expect("a success rate");
        let (m, b) = (rate(&v["results"][k]), rate(&p["results"][k]));
        let row =
            stdout.lines().find(|l| l.starts_with(&format!("s{} ", [1, 4][k])) && l.contains("points")).expect("row");
        assert!(row.contains(&format!("{:+.1} points", (m - b) * 100.0)), "{row}");
    }
    // --no-blind leaves it out.
    let out = dynav().args(common).arg(dir.path().join("x.json")).arg("--model").arg(&model).arg("--no-blind").output();
    let stdout = String::from_utf8_lossy(&out.expect("run").stdout).into_owned();
    assert!(!stdout.contains("blind straight-to-goal"), "{stdout}");
}

#[test]
fn eval_stochastic_samples_the_models_actions_and_repeats_on_the_same_seeds() {
    let dir = dynav_tests::TempDir::new("eval-stochastic");
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    let run = |tag: &str, extra: &[&str]| {
        let json = dir.path().join(format!("{tag}.json"));
        let out = dynav()
            .args(["eval", "--episodes", "4", "--scenarios", "4", "--envs", "2", "--model"])
            .arg(&model)
            .args(extra)
            .arg("--json")
            .arg(&json)
            .output()
            .expect("run dynav eval");
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "{tag}: {}\n{stdout}", String::from_utf8_lossy(&out.stderr));
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
        for r in v["results"].as_array_mut().expect("results") {
            r.as_object_mut().expect("object").remove("processing");
        }
        (v, stdout)
    };
    let (mean, stdout) = run("mean", &[]);
    assert_eq!(mean["actions"], "mean");
    assert!(stdout.contains("deterministic actions"), "{stdout}");
    let (sampled, stdout) = run("sampled", &["--stochastic"]);
    assert_eq!(sampled["actions"], "sampled");
    assert!(stdout.contains("sampled actions"), "{stdout}");
    // Other flights than the mean's, and the same ones again on the same seeds.
    assert_ne!(sampled["results"], mean["results"]);
    let (again, _) = run("again", &["--stochastic"]);
    assert_eq!(again["results"], sampled["results"]);
    // A planner has no actions to sample.
    let out = dynav().args(["eval", "--planner", "straight", "--stochastic", "--episodes", "1"]).output().expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--stochastic"), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn eval_also_flies_the_training_worlds() {
    // The training arena with its static obstacles only (the sanity stage's world): a hovering
    // drone never arrives and nothing hits it; the blind flyer arrives or hits a static.
    let dir = dynav_tests::TempDir::new("eval-train");
    let sim = dir.path().join("static.toml");
    std::fs::write(&sim, "[arena]\ndynamic_count = 0\n").expect("sim config");
    let run = |planner: &str| {
        let json = dir.path().join(format!("{planner}.json"));
        let out = dynav()
            .args(["eval", "--planner", planner, "--episodes", "6", "--scenarios", "train,mix", "--envs", "3"])
            .arg("--sim-config")
            .arg(&sim)
            .arg("--json")
            .arg(&json)
            .output()
            .expect("run dynav eval");
        assert!(out.status.success(), "{planner}: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
        let r = v["results"].as_array().expect("results").clone();
        assert_eq!(r.iter().map(|r| r["scenario"].as_str().unwrap_or("?")).collect::<Vec<_>>(), ["train", "mix"]);
        r
    };
    let hover = run("hover");
    assert_eq!(hover[0]["success_rate"], 0.0);
    assert_eq!(hover[0]["dynamic_collision_rate"], 0.0, "no dynamic obstacle in that arena: {}", hover[0]);
    let straight = run("straight");
    assert_eq!(straight[0]["dynamic_collision_rate"], 0.0, "{}", straight[0]);
    let (ok, hit) =
        (straight[0]["success_rate"].as_f64().expect("rate"), straight[0]["collision_rate"].as_f64().expect("rate"));
    assert!(ok + hit > 0.99, "the blind flyer arrives or hits within the episode: {}", straight[0]);
}

#[test]
fn eval_says_how_the_dynamic_hits_came_about() {
    // Scenario 4 (10 wandering obstacles, no statics): a hovering drone is hit by obstacles that
    // close the gap themselves, with the drone slower than 0.5 m/s.
    let dir = dynav_tests::TempDir::new("eval-hits");
    let json = dir.path().join("hover.json");
    let out = dynav()
        .args(["eval", "--planner", "hover", "--episodes", "6", "--scenarios", "4", "--envs", "3", "--seed", "7"])
        .arg("--json")
        .arg(&json)
        .output()
        .expect("run dynav eval");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    let r = &v["results"][0];
    let hits = (r["dynamic_collision_rate"].as_f64().expect("rate") * 6.0).round() as u64;
    assert!(hits > 0, "the wandering obstacles hit the hovering drone: {r}");
    let h = &r["dynamic_hits"];
    assert_eq!(h["count"].as_u64(), Some(hits), "{h}");
    assert_eq!((h["hovering"].as_f64(), h["closed_by_drone"].as_f64()), (Some(1.0), Some(0.0)), "{h}");
    assert!(h["obstacle_approach"].as_f64().expect("speed") > 0.0, "{h}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("dynamic hits: closed by the drone"), "{stdout}");
}

#[test]
fn report_writes_the_tables_pictures_and_json() {
    let dir = dynav_tests::TempDir::new("report");
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    let out = dynav()
        .args(["report", "--episodes", "2", "--envs", "2", "--planners", "straight", "--speeds", "2", "--traces", "1"])
        .args(["--dodge-speeds", "5"])
        .arg("--model")
        .arg(&model)
        // A learned baseline that exists and one that does not; the ablation pair (the same file
        // twice, so that its columns are filled).
        .arg("--learned")
        .arg(format!("again={},later=does/not/exist.onnx", model.display()))
        .arg("--ablation")
        .arg(format!("{},{}", model.display(), model.display()))
        .arg("--out")
        .arg(dir.path())
        .output()
        .expect("run dynav report");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let md = std::fs::read_to_string(dir.path().join("README.md")).expect("README.md");
    assert!(md.contains("## Table III") && md.contains("## Table IV"), "{md}");
    let (table_iii, rest) = md.split_once("## Table IV").expect("Table IV after Table III");
    // Our two methods and the paper's four per scenario.
    assert_eq!(table_iii.matches("| PPO `dynav-default` |").count(), 5, "{md}");
    assert_eq!(table_iii.matches("| `straight` planner |").count(), 5, "{md}");
    assert_eq!(table_iii.matches("| paper: FAPP |").count(), 5, "{md}");
    assert_eq!(table_iii.matches("| again `dynav-default` |").count(), 5, "{md}");
    assert!(table_iii.contains("Not yet in the table: later (`does/not/exist.onnx` not trained yet)"), "{md}");
    assert!(rest.contains("| 2 m/s |"), "{md}");
    assert!(rest.contains("| ablation: with r_d (`") && rest.contains("| ablation: static form (no r_d) (`"), "{md}");
    assert_eq!(
        rest.split("| 2 m/s |").nth(1).map(|row| row.lines().next().unwrap_or("").matches(" % [").count()),
        Some(3),
        "{md}"
    );
    // The ball dodge: a hovering and a flying table, one row for 5 m/s each, the model beside
    // the baseline that keeps its course and fapp.
    let (_, dodge) = rest.split_once("## Ball dodge").expect("the ball-dodge section");
    assert_eq!(dodge.matches("| 5 m/s |").count(), 2, "{dodge}");
    assert!(dodge.contains("| ball speed | PPO `dynav-default` | `hover` planner | `fapp` planner |"), "{dodge}");
    assert!(dodge.contains("| ball speed | PPO `dynav-default` | `straight` planner | `fapp` planner |"), "{dodge}");
    let pics = std::fs::read_dir(dir.path().join("trajectories")).expect("trajectories").count();
    assert_eq!(pics, 5, "one traced episode per scenario");
    assert!(std::fs::read_to_string(dir.path().join("density.svg")).expect("density").contains("<polyline"));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).expect("json")).expect("parse");
    assert_eq!(v["methods"].as_array().map(Vec::len), Some(3));
    assert_eq!(v["table_iv_ablation"].as_array().map(Vec::len), Some(2));
    assert_eq!(v["methods"][0]["results"][0]["episodes"], 2);
    assert_eq!(v["table_iv"][0]["mean_speed"], 2.0);
    assert_eq!(v["ball_dodge"][0]["mode"], "hovering");
    assert_eq!(v["ball_dodge"][1]["rows"][0]["ball_speed"], 5);
    assert_eq!(v["ball_dodge"][1]["rows"][0]["results"][0]["scenario"], "dodge-fly-5");
}

#[test]
fn bench_probe_scores_every_goal_frame_variant_on_the_four_probes_and_the_hand_reader() {
    let out = dynav()
        .args(["bench", "probe", "--samples", "512", "--epochs", "1", "--frame", "goal"])
        .output()
        .expect("run dynav bench probe");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("tiny ")).collect();
    assert_eq!(rows.len(), 7, "the seven goal-frame variants: {stdout}");
    assert!(rows.iter().any(|r| r.contains(" 3/0 ")), "the range-rate variant: {stdout}");
    assert!(rows.iter().any(|r| r.contains(" 1/1 ")), "the range-rate variant with neighbours: {stdout}");
    assert!(rows.iter().any(|r| r.contains(" 1/surface 2 ")), "the range-rate variant with surface: {stdout}");
    // Five sector readers and the surface reader's table.
    assert_eq!(stdout.matches("hand-written reader").count(), 6, "{stdout}");
    for r in rows {
        // range, bearing, blocked, contact, velocity, moving velocity: all measured, all finite.
        for unit in [" m ", " deg ", " % ", " s ", " m/s "] {
            assert!(r.contains(unit), "{unit:?} missing in {r}");
        }
        assert!(!r.contains("NaN") && !r.contains("inf"), "{r}");
    }
    // One probe only: the others are skipped and print "-".
    let out = dynav()
        .args(["bench", "probe", "--samples", "256", "--epochs", "1", "--frame", "goal", "--probes", "velocity"])
        .output()
        .expect("run dynav bench probe --probes velocity");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    for r in stdout.lines().filter(|l| l.starts_with("tiny ")) {
        assert!(r.contains(" m/s ") && !r.contains(" deg ") && !r.contains(" % ") && r.contains(" - "), "{r}");
    }
    // The hand readers alone: no network row, and the surface reader's 3 x 5 table.
    let out = dynav().args(["bench", "probe", "--samples", "256", "--hand-only"]).output().expect("run --hand-only");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    assert!(!stdout.lines().any(|l| l.starts_with("tiny ")), "{stdout}");
    for w in ["0 ", "1 ", "2 "] {
        let row = stdout.lines().find(|l| l.starts_with(w)).unwrap_or_else(|| panic!("row w = {w}: {stdout}"));
        assert_eq!(row.matches(" % ").count(), 5, "one cell per K: {row}");
        assert!(!row.contains("NaN"), "{row}");
    }
    // --variants picks by place in the full table; a place past its end is refused.
    let out = dynav()
        .args(["bench", "probe", "--samples", "256", "--epochs", "1", "--probes", "contact", "--variants", "1,8"])
        .output()
        .expect("run --variants");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("tiny ")).collect();
    assert_eq!(rows.len(), 2, "{stdout}");
    assert!(rows[0].contains(" world ") && rows[1].contains(" 1/surface 2 "), "{rows:?}");
    let out = dynav().args(["bench", "probe", "--variants", "99"]).output().expect("run");
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--variants 99"));
    let out = dynav().args(["bench", "probe", "--probes", "speed"]).output().expect("run");
    assert!(!out.status.success(), "an unknown probe is refused");
}

#[test]
fn bench_policy_runs_over_tcp_and_a_unix_socket_with_a_zenoh_overlay_and_refuses_one_that_sets_a_section_the_flags_own()
{
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/dynav-default/policy.onnx");
    let dir = dynav_tests::TempDir::new("bench-policy-overlay");
    let no_batching = dir.path().join("no-batching.json5");
    std::fs::write(&no_batching, "{ transport: { link: { tx: { queue: { batching: { enabled: false } } } } } }")
        .expect("write");
    let bench = |overlay: &std::path::Path, links: &str| {
        dynav()
            .args(["bench", "policy", "--model", model, "--requests", "20", "--agents", "2", "--seconds", "0.05"])
            .args(["--link", links])
            .arg("--zenoh-config")
            .arg(overlay)
            .output()
            .expect("run dynav bench policy")
    };
    let out = bench(&no_batching, "tcp,unix");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    for row in [
        "t=1: act round trip b=1 p50",
        "t=1:   of which zenoh echo p50",
        "t=2: served, 2 clients x b=1",
        "t=1 unix: act round trip b=1 p50",
        "t=2 unix: served, 2 clients x b=1",
    ] {
        assert!(stdout.contains(row), "{row:?} missing: {stdout}");
    }
    let left: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .expect("temp dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("dynav-bench-"))
        .map(|e| e.path())
        .collect();
    assert!(left.is_empty(), "the bench's socket directories are removed: {left:?}");
    let client = dir.path().join("client.json5");
    std::fs::write(&client, "{ mode: \"client\" }").expect("write");
    let out = bench(&client, "tcp");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "an overlay that sets the mode is refused");
    assert!(stderr.contains("client.json5") && stderr.contains("mode"), "{stderr}");
}

//! `dynav record` as a real process next to a real `dynav sim`: killed with SIGKILL mid-session
//! it leaves a file whose complete chunks `dynav inspect --recover` turns into a valid indexed
//! recording; SIGINT and SIGTERM finish the file cleanly.

use dynav_proto::bus::free_loopback_port;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn dynav() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dynav"));
    c.env("RUST_LOG", "warn");
    c
}

/// A `dynav sim` killed when dropped; its stderr goes to a file, so a test that waits in vain
/// can say whether the sim is up and what it said.
struct Kill(Child, PathBuf);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
impl Kill {
    fn state(&mut self) -> String {
        let status = exit_state(&mut self.0).unwrap_or_else(|| "running".into());
        format!("the sim is {status}; its stderr:\n{}", std::fs::read_to_string(&self.1).unwrap_or_default())
    }
}

/// How a child ended, or `None` while it runs.
fn exit_state(child: &mut Child) -> Option<String> {
    match child.try_wait() {
        Ok(None) => None,
        Ok(Some(s)) => Some(format!("exited ({s})")),
        Err(e) => Some(format!("unknown ({e})")),
    }
}

struct Dir(PathBuf);
impl Dir {
    fn new(tag: &str) -> Dir {
        let p = std::env::temp_dir().join(format!("dynav-record-cli-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("temp dir");
        Dir(p)
    }
}
impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn sim(port: u16, dir: &Dir) -> Kill {
    let log = dir.0.join("sim.stderr");
    let child = dynav()
        .args(["sim", "--agents", "4", "--rate", "1", "--listen", &format!("tcp/127.0.0.1:{port}")])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("sim log"))
        .spawn()
        .expect("start dynav sim");
    Kill(child, log)
}

fn recorder(port: u16, out: &Path, extra: &[&str]) -> Child {
    dynav()
        .args(["record", "--connect", &format!("tcp/127.0.0.1:{port}"), "--out"])
        .arg(out)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start dynav record")
}

/// Waits until `path` holds `bytes`; if it does not in time, fails with `why()` (the state of
/// the processes that should have written it).
fn wait_for_size(path: &Path, bytes: u64, timeout: Duration, mut why: impl FnMut() -> String) {
    let deadline = Instant::now() + timeout;
    while std::fs::metadata(path).map(|m| m.len()).unwrap_or(0) < bytes {
        assert!(Instant::now() < deadline, "{} did not reach {bytes} bytes; {}", path.display(), why());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// For a test that gives up on a recorder: whether it was still running (it is killed then, so
/// no recorder outlives the failed test) or how it had exited, and what it wrote on stderr.
fn recorder_state(rec: &mut Child) -> String {
    let state = exit_state(rec).unwrap_or_else(|| {
        let _ = rec.kill();
        let _ = rec.wait();
        "running (now killed)".into()
    });
    let mut err = String::new();
    if let Some(mut e) = rec.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    format!("{state}, with stderr:\n{err}")
}

#[test]
fn sigkill_mid_session_then_recover() {
    let dir = Dir::new("kill");
    let port = free_loopback_port().expect("port");
    let mut sim = sim(port, &dir);
    let file = dir.0.join("crash.mcap");
    let mut rec = recorder(port, &file, &["--flush-interval", "200ms"]);
    // Header + session metadata, then at least a few chunks of agent traffic.
    wait_for_size(&file, 200_000, Duration::from_secs(30), || {
        format!("the recorder is {}; {}", recorder_state(&mut rec), sim.state())
    });
    std::thread::sleep(Duration::from_millis(500));
    let killed_at = dynav_proto::msg::std_msgs::now_ns();
    rec.kill().expect("SIGKILL the recorder");
    let status = rec.wait().expect("wait");
    assert!(!status.success(), "killed, not finished");

    // The damaged file: inspect says what is wrong and exits 2; what it reads is the kept part.
    let out = dynav().arg("inspect").arg(&file).output().expect("inspect");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(2), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("missing index"), "{text}");
    assert!(text.contains("--recover"), "{text}");
    let damaged = dynav_recorder::inspect::inspect(&file).expect("inspect damaged");
    let readable = damaged.messages();
    assert!(readable > 100, "{readable} messages readable");
    // Chunks reached the disk at least every 200 ms: the loss is bounded by that (plus slack).
    let last = damaged.end_ns.expect("messages");
    let lost_ms = killed_at.saturating_sub(last) / 1_000_000;
    assert!(lost_ms < 800, "the last readable message is {lost_ms} ms older than the kill");

    let out = dynav().args(["inspect", "--recover"]).arg(&file).output().expect("recover");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains(&format!("recovered {}", file.display())), "{text}");

    let out = dynav().arg("inspect").arg(&file).output().expect("inspect recovered");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("problems:   none"), "{text}");
    let fixed = dynav_recorder::inspect::inspect(&file).expect("inspect recovered");
    assert_eq!(fixed.messages(), readable, "every readable message kept");
    assert!(fixed.scan.statistics.is_some() && fixed.scan.chunk_indexes > 0);
    for id in 0..4 {
        for topic in ["points", "odom", "obs_map", "accel_cmd"] {
            let key = format!("dynav/agent/{id}/{topic}");
            assert!(fixed.channels.values().any(|c| c.topic == key && c.count > 5), "{key} missing");
        }
    }
    assert!(fixed.metadata_named("dynav.session").is_some_and(|m| m["hostname"] == dynav_recorder::hostname()));
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill").args([sig, &child.id().to_string()]).status().expect("kill").success();
    assert!(ok, "kill {sig}");
}

fn wait_with_timeout(mut child: Child, timeout: Duration) -> std::process::Output {
    let deadline = Instant::now() + timeout;
    loop {
        if child.try_wait().expect("try_wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the recorder did not exit within {timeout:?} of the signal");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn sigint_and_sigterm_finish_the_file() {
    let dir = Dir::new("term");
    let port = free_loopback_port().expect("port");
    let mut sim = sim(port, &dir);
    let files = [dir.0.join("int.mcap"), dir.0.join("term.mcap")];
    let mut recs: Vec<Child> = files.iter().map(|f| recorder(port, f, &[])).collect();
    for f in &files {
        wait_for_size(f, 1, Duration::from_secs(30), || {
            let states: Vec<String> = recs.iter_mut().map(recorder_state).collect();
            format!("the recorders are {}; {}", states.join(", "), sim.state())
        });
    }
    std::thread::sleep(Duration::from_millis(1500));
    for (rec, sig) in recs.iter().zip(["-INT", "-TERM"]) {
        signal(rec, sig);
    }
    for ((rec, f), sig) in recs.into_iter().zip(&files).zip(["SIGINT", "SIGTERM"]) {
        let out = wait_with_timeout(rec, Duration::from_secs(15));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{sig}: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains(&format!("wrote {}", f.display())), "{sig}: {stdout}");
        let r = dynav_recorder::inspect::inspect(f).expect("inspect");
        assert!(r.problems().is_empty(), "{sig}: {:?}", r.problems());
        assert!(r.messages() > 50, "{sig}: {} messages", r.messages());
        assert!(r.metadata_named("dynav.session.end").is_some(), "{sig}: finished cleanly");
    }
}

#[test]
fn recorder_cli_errors_are_clear() {
    let dir = Dir::new("errors");
    let existing = dir.0.join("exists.mcap");
    std::fs::write(&existing, b"x").expect("write");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["record".into(), "--compression".into(), "gzip".into()], "invalid value 'gzip'"),
        (vec!["record".into(), "--out".into(), existing.display().to_string()], "exists"),
        (
            vec![
                "record".into(),
                "--keys".into(),
                "a//b".into(),
                "--out".into(),
                dir.0.join("n.mcap").display().to_string(),
            ],
            "not a valid key expression",
        ),
        (vec!["record".into(), "--type".into(), "x/y=nope/msg/T".into()], "not embedded"),
        (vec!["record".into(), "--split-size".into(), "10Q".into()], "unknown unit"),
        (vec!["inspect".into(), "/nonexistent/x.mcap".into()], "/nonexistent/x.mcap"),
        (vec!["inspect".into(), existing.display().to_string()], "not an MCAP file"),
        (vec!["replay".into(), existing.display().to_string(), "--rate=-2".into()], "rate -2 must be >= 0"),
        (
            vec!["replay".into(), existing.display().to_string(), "--plot".into(), "x.svg".into()],
            "only apply with --against",
        ),
        (
            vec!["replay".into(), "/nonexistent/x.mcap".into(), "--against".into(), "paper".into()],
            "/nonexistent/x.mcap",
        ),
    ];
    for (args, want) in cases {
        let out = dynav().args(&args).output().expect("run dynav");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(stderr.contains(want), "{args:?}: {stderr}");
    }
}

/// `dynav inspect FILE | head` closes the pipe before dynav writes: it must end quietly with
/// status 0, not panic (exit 101) as `println!` does on a broken pipe. The same holds for every
/// command's output (`dynav policy contract` here).
#[test]
fn a_closed_stdout_pipe_ends_quietly() {
    let dir = Dir::new("pipe");
    let file = dir.0.join("small.mcap");
    {
        let f = std::fs::File::create(&file).expect("create");
        let mut w = mcap::WriteOptions::new().profile("ros2").create(std::io::BufWriter::new(f)).expect("writer");
        let schema = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data\n").expect("schema");
        let ch = w.add_channel(schema, "dynav/lab/notes", "cdr", &Default::default()).expect("channel");
        for t in 1..=10u64 {
            let h = mcap::records::MessageHeader { channel_id: ch, sequence: t as u32, log_time: t, publish_time: t };
            w.write_to_known_channel(&h, &[0, 1, 0, 0, 2, 0, 0, 0, b'x', 0]).expect("message");
        }
        w.finish().expect("finish");
    }
    let runs: [Vec<std::ffi::OsString>; 2] =
        [vec!["inspect".into(), file.clone().into()], vec!["policy".into(), "contract".into()]];
    for args in runs {
        let mut child = dynav().args(&args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("start dynav");
        drop(child.stdout.take()); // the reader is gone before anything is written
        let out = wait_with_timeout(child, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(out.status.code(), Some(0), "{args:?}: {err}");
    }
}

//! dynav-tests: end-to-end tests across dynav services and against third-party clients.
//!
//! The tests themselves are in `tests/tests/`; this library holds what they share:
//!
//! * [`workspace_root`]: the repository root, to find `proto/msg`, `tests/python`, `target/`.
//! * [`python`]: a Python interpreter in a virtual environment with the third-party packages
//!   of `tests/python/requirements.txt` (rosbags, and later eclipse-zenoh, mcap, ...), created
//!   on first use under `target/pyenv` and reused afterwards.
//! * [`foxglove_client`]: a third-party Foxglove WebSocket client, Foxglove's own npm package
//!   `@foxglove/ws-protocol` with `ws`, installed on first use under `target/foxglove-client` by
//!   `tests/setup/foxglove-client.sh`, and run by `tests/node/foxglove_client.mjs`.
//! * [`dynav_binary`]: the release `dynav` binary the end-to-end tests start.
//! * [`TempDir`]: a uniquely named scratch directory removed on drop.
//! * [`deploy`]: the deployment files (Kubernetes manifests, systemd units) and the command
//!   lines they start, for the tests that hold them to the binaries.
//! * [`prometheus`]: a real Prometheus server (Debian's package, installed by
//!   `tests/setup/debian-packages.sh`) scraping the services, its HTTP API, and a child-process
//!   guard that kills what a test started.
//! * [`pki`]: a test CA and leaf certificates by common name (the `openssl` command line), for
//!   TLS with mutual authentication and access control.
//!
//! Helpers here may panic: they run only inside tests, where a panic is a clear failure.

use std::fs;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub mod deploy;
pub mod netem;
pub mod pki;
pub mod prometheus;

/// The workspace root (the directory holding the workspace `Cargo.toml`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".."))
}

/// `tests/python/requirements.txt`: the pinned third-party Python packages of the tests.
pub fn requirements_file() -> PathBuf {
    workspace_root().join("tests/python/requirements.txt")
}

/// Where the test virtual environment lives: `$DYNAV_PYENV` if set, else `<workspace>/target/pyenv`.
pub fn pyenv_dir() -> PathBuf {
    match std::env::var_os("DYNAV_PYENV") {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => workspace_root().join("target").join("pyenv"),
    }
}

/// The Python interpreter of the test virtual environment, creating or updating the
/// environment first if needed.
///
/// * The environment is created with `$DYNAV_PYTHON` (default `python3`) `-m venv`, and
///   `pip install -r tests/python/requirements.txt` fills it.
/// * A stamp file in the environment holds a hash of the requirements (and of the base
///   interpreter's path); when the requirements change the environment is updated with pip,
///   and rebuilt from scratch if its interpreter no longer runs.
/// * Concurrent callers (test threads, and test binaries run in parallel) are serialised by a
///   lock directory `target/pyenv.lock` created atomically; a lock left by a dead process is
///   taken over. The first successful result is cached for the process.
///
/// # Panics
/// If no base interpreter runs, `venv` or `pip` fail (the panic message includes pip's output),
/// or the lock cannot be had within 20 minutes.
pub fn python() -> PathBuf {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(ensure_pyenv).clone()
}

fn venv_python(env: &Path) -> PathBuf {
    if cfg!(windows) {
        env.join("Scripts").join("python.exe")
    } else {
        env.join("bin").join("python")
    }
}

fn base_python() -> String {
    std::env::var("DYNAV_PYTHON").unwrap_or_else(|_| "python3".to_owned())
}

/// FNV-1a, 64 bit: a stable hash (std's hasher may change between Rust versions).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3))
}

const STAMP: &str = "dynav-requirements.stamp";

fn ensure_pyenv() -> PathBuf {
    let env = pyenv_dir();
    let req = requirements_file();
    let req_text =
        fs::read(&req).unwrap_or_else(|e| panic!("cannot read the test requirements {}: {e}", req.display()));
    let mut hashed = req_text.clone();
    hashed.extend_from_slice(base_python().as_bytes());
    let stamp = format!("{:016x}\n", fnv1a(&hashed));
    let python = venv_python(&env);
    let is_current = || python.exists() && fs::read_to_string(env.join(STAMP)).is_ok_and(|s| s == stamp);
    if is_current() {
        return python;
    }

    let _lock = DirLock::acquire(&env.with_extension("lock"), Duration::from_secs(20 * 60));
    if is_current() {
        return python; // another process finished the job while we waited
    }
    let _ = fs::remove_file(env.join(STAMP));
    let runs = python.exists()
        && Command::new(&python).args(["-c", "import sys, pip"]).output().is_ok_and(|o| o.status.success());
    if !runs {
        if env.exists() {
            fs::remove_dir_all(&env).unwrap_or_else(|e| panic!("cannot remove the broken venv {}: {e}", env.display()));
        }
        if let Some(parent) = env.parent() {
            let _ = fs::create_dir_all(parent);
        }
        run_checked(
            Command::new(base_python()).arg("-m").arg("venv").arg(&env),
            "create the test venv (set DYNAV_PYTHON to a Python >= 3.10 with the venv module)",
        );
    }
    run_checked(
        Command::new(&python).args(["-m", "pip", "install", "--disable-pip-version-check", "-q", "-r"]).arg(&req),
        &format!(
            "install {} into {} (PyPI must be reachable, or the wheels in PIP_FIND_LINKS)",
            req.display(),
            env.display()
        ),
    );
    let tmp = env.join(format!("{STAMP}.{}", std::process::id()));
    fs::write(&tmp, &stamp)
        .and_then(|()| fs::rename(&tmp, env.join(STAMP)))
        .unwrap_or_else(|e| panic!("cannot write the venv stamp in {}: {e}", env.display()));
    python
}

fn run_checked(cmd: &mut Command, what: &str) {
    let output = cmd.output().unwrap_or_else(|e| panic!("cannot {what}: failed to start {cmd:?}: {e}"));
    if !output.status.success() {
        panic!(
            "cannot {what}: {cmd:?} exited with {}\n--- stdout ---\n{}\n--- stderr ---\n{}",
            output.status,
            tail(&String::from_utf8_lossy(&output.stdout), 4000),
            tail(&String::from_utf8_lossy(&output.stderr), 8000),
        );
    }
}

fn tail(text: &str, max: usize) -> &str {
    let start = text.len().saturating_sub(max);
    let start = (start..=text.len()).find(|&i| text.is_char_boundary(i)).unwrap_or(text.len());
    &text[start..]
}

/// An inter-process lock: a directory created atomically, holding the owner's pid; removed on
/// drop. A lock whose owner process no longer exists is taken over.
#[derive(Debug)]
struct DirLock {
    dir: PathBuf,
}

impl DirLock {
    fn acquire(dir: &Path, timeout: Duration) -> DirLock {
        if let Some(parent) = dir.parent() {
            let _ = fs::create_dir_all(parent);
        }
        let start = Instant::now();
        loop {
            match fs::create_dir(dir) {
                Ok(()) => {
                    let _ = fs::write(dir.join("pid"), std::process::id().to_string());
                    return DirLock { dir: dir.to_path_buf() };
                }
                Err(e) if e.kind() == ErrorKind::AlreadyExists => {
                    if Self::is_stale(dir) {
                        let _ = fs::remove_dir_all(dir);
                        continue;
                    }
                }
                Err(e) => panic!("cannot create the lock directory {}: {e}", dir.display()),
            }
            if start.elapsed() > timeout {
                panic!(
                    "waited {timeout:?} for the lock {} (held by pid {:?}); remove it if no test is running",
                    dir.display(),
                    fs::read_to_string(dir.join("pid")).ok()
                );
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// The owner is gone: its pid file names a process that no longer exists (Linux /proc),
    /// or the lock has no pid file and is older than a minute (owner died while creating it).
    fn is_stale(dir: &Path) -> bool {
        match fs::read_to_string(dir.join("pid")) {
            Ok(pid) => {
                let pid = pid.trim();
                Path::new("/proc/self").exists() && !pid.is_empty() && !Path::new("/proc").join(pid).exists()
            }
            Err(_) => fs::metadata(dir)
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age > Duration::from_secs(60)),
        }
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.dir);
    }
}

/// Where `tests/setup/foxglove-client.sh` installs the npm Foxglove client: `$DYNAV_FOXGLOVE_CLIENT`
/// if set, else `<workspace>/target/foxglove-client`.
pub fn foxglove_client_dir() -> PathBuf {
    match std::env::var_os("DYNAV_FOXGLOVE_CLIENT") {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => workspace_root().join("target").join("foxglove-client"),
    }
}

/// The npm prefix holding `@foxglove/ws-protocol` and `ws` (pinned in
/// `tests/setup/foxglove-client.sh`), installed first if they are missing or their pins changed;
/// pass it to `tests/node/foxglove_client.mjs`. Cached for the process.
///
/// # Panics
/// If Node.js or npm is missing or the install fails (no registry): the tests that need the
/// third-party client must fail, saying why, rather than pass without it.
pub fn foxglove_client() -> PathBuf {
    static PREFIX: OnceLock<PathBuf> = OnceLock::new();
    PREFIX
        .get_or_init(|| {
            let prefix = foxglove_client_dir();
            let script = workspace_root().join("tests/setup/foxglove-client.sh");
            run_checked(
                Command::new("bash").arg(&script).arg(&prefix),
                &format!(
                    "install the npm Foxglove client (@foxglove/ws-protocol, ws) into {} with {} (it needs \
                     Node.js 18+ with npm, and the npm registry or a configured mirror)",
                    prefix.display(),
                    script.display()
                ),
            );
            prefix
        })
        .clone()
}

/// The release `dynav` binary: `$DYNAV_BIN` if set, else `target/release/dynav` beside this
/// test executable (`cargo test --workspace --release` builds it; alone, `cargo build --release
/// -p dynav`).
///
/// # Panics
/// If it does not exist, saying how to build it.
pub fn dynav_binary() -> PathBuf {
    if let Some(p) = std::env::var_os("DYNAV_BIN") {
        let path = PathBuf::from(p);
        assert!(path.is_file(), "DYNAV_BIN points at {}, which does not exist", path.display());
        return path;
    }
    // target/release/deps/<test>-<hash> -> target/release/dynav
    let exe = std::env::current_exe().expect("the test executable's path");
    let dir = exe.parent().and_then(Path::parent).map(Path::to_path_buf).unwrap_or_default();
    let path = dir.join(if cfg!(windows) { "dynav.exe" } else { "dynav" });
    assert!(
        path.is_file(),
        "this test starts the real dynav binary, and {} does not exist: build it first with \
         `cargo build --release -p dynav` (cargo test --workspace --release builds it), or set DYNAV_BIN",
        path.display()
    );
    path
}

/// A scratch directory `<temp>/<prefix>-<pid>-<nanos>-<n>`, removed (with its contents) on
/// drop, including when the test panics.
#[derive(Debug)]
pub struct TempDir {
    path: PathBuf,
}

impl TempDir {
    /// Creates a new, empty, uniquely named directory under [`std::env::temp_dir`].
    ///
    /// # Panics
    /// If the directory cannot be created.
    pub fn new(prefix: &str) -> TempDir {
        static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or_default();
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("{prefix}-{}-{nanos}-{n}", std::process::id()));
        fs::create_dir_all(&path).unwrap_or_else(|e| panic!("cannot create {}: {e}", path.display()));
        TempDir { path }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.path);
    }
}

/// Writes ONNX policy models with the independent Python writer
/// (`tests/python/make_policy_models.py`, onnx.helper + numpy) into `dir`. `specs` is its JSON
/// list of models (see the script). Panics with the script's output if it fails.
pub fn make_policy_models(dir: &Path, specs: &serde_json::Value) {
    let spec_file = dir.join(format!("models-{}.json", std::process::id()));
    std::fs::create_dir_all(dir).expect("model dir");
    std::fs::write(&spec_file, serde_json::to_vec(specs).expect("json")).expect("write model specs");
    let out = Command::new(python())
        .arg(workspace_root().join("tests/python/make_policy_models.py"))
        .arg(dir)
        .arg(&spec_file)
        .output()
        .expect("run make_policy_models.py");
    assert!(
        out.status.success(),
        "make_policy_models.py failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The canonical observation spec text of the default encoder (what models must declare).
pub fn default_obs_spec() -> String {
    dynav_proto::obs::obs_spec(&Default::default(), dynav_proto::obs::DEFAULT_COLUMN_S)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_is_stable() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn workspace_root_holds_the_workspace() {
        assert!(workspace_root().join("Cargo.toml").exists());
        assert!(workspace_root().join("proto/msg").is_dir());
    }

    #[test]
    fn dir_lock_excludes_and_recovers() {
        let tmp = TempDir::new("dynav-lock-test");
        let lock_dir = tmp.path().join("x.lock");
        {
            let _held = DirLock::acquire(&lock_dir, Duration::from_secs(1));
            assert!(lock_dir.exists());
            assert!(!DirLock::is_stale(&lock_dir), "our own pid is alive");
        }
        assert!(!lock_dir.exists(), "released on drop");
        // A lock left by a process that no longer exists is taken over.
        fs::create_dir(&lock_dir).expect("fake lock");
        fs::write(lock_dir.join("pid"), "999999999").expect("fake pid");
        let _taken = DirLock::acquire(&lock_dir, Duration::from_secs(5));
        assert_eq!(fs::read_to_string(lock_dir.join("pid")).expect("pid"), std::process::id().to_string());
    }
}

//! Finding ONNX Runtime: dynav loads it at run time (ort's `load-dynamic`), so nothing is
//! downloaded at build time and one binary works with a CPU build, a system build or a GPU build.
//!
//! Where the library comes from, first match wins:
//! 1. an explicit path (`dynav serve --ort-lib PATH`), or the `ORT_DYLIB_PATH` environment
//!    variable — a system ONNX Runtime or a GPU (CUDA) build, used as given;
//! 2. `libonnxruntime.so*` beside the running executable;
//! 3. dynav's cache (`$DYNAV_CACHE_DIR`, else `$XDG_CACHE_HOME/dynav`, else `~/.cache/dynav`),
//!    holding the pinned CPU build, checked against its SHA-256 on every load;
//! 4. otherwise the pinned `onnxruntime` wheel is fetched once from PyPI with `pip download`
//!    (the ordinary client; set `DYNAV_PYTHON` to choose the interpreter), its SHA-256 checked,
//!    and the library extracted into the cache. dynav says so on stderr before it starts.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The pinned ONNX Runtime version (ort 2.0.0-rc.15 speaks its API).
pub const ORT_VERSION: &str = "1.32.0";
/// The library file inside the wheel.
pub const LIB_FILE: &str = "libonnxruntime.so.1.32.0";
const WHEEL_PLATFORM: &str = "manylinux_2_28_x86_64";
const WHEEL_PYTHON: &str = "3.11";
const WHEEL_FILE: &str = "onnxruntime-1.32.0-cp311-cp311-manylinux_2_28_x86_64.whl";
const WHEEL_SHA256: &str = "5a34fc4dfeb5a7b4a74c95dcba1e773d722abda720b474edf1b0c419dc6d163d";
const LIB_SHA256: &str = "6c1585d1bbf45b0712ea4a21b705c5fcb4ba04ff2e30f1fbf81a49faf658638f";

/// Errors of finding or loading ONNX Runtime.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    /// No library could be found or fetched.
    #[error("ONNX Runtime not available: {0}")]
    Unavailable(String),
    /// The library was found but could not be loaded.
    #[error("cannot load ONNX Runtime from {path}: {detail}")]
    Load {
        /// The library file.
        path: PathBuf,
        /// The loader's message.
        detail: String,
    },
}

/// Where the library in use came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// Given explicitly or by `ORT_DYLIB_PATH`.
    Explicit,
    /// Beside the executable.
    BesideExecutable,
    /// dynav's cache.
    Cache,
    /// Fetched into the cache just now.
    Fetched,
}

/// The cache directory.
pub fn cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("DYNAV_CACHE_DIR") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(d).join("dynav");
    }
    match std::env::var_os("HOME") {
        Some(h) => PathBuf::from(h).join(".cache").join("dynav"),
        None => std::env::temp_dir().join("dynav-cache"),
    }
}

/// Lower-case hex SHA-256 of a file.
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    use sha2::Digest;
    use std::io::Read;
    let mut f = std::fs::File::open(path)?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// Lower-case hex SHA-256 of bytes.
pub fn sha256_bytes(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex(&sha2::Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn cached_library() -> PathBuf {
    cache_dir().join(format!("onnxruntime-{ORT_VERSION}")).join(LIB_FILE)
}

fn beside_executable() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("libonnxruntime.so")))
}

/// Finds the library (without loading it), fetching the pinned build if nothing else is there.
pub fn locate(explicit: Option<&Path>) -> Result<(PathBuf, Source), RuntimeError> {
    if let Some(p) = explicit.map(Path::to_path_buf).or_else(|| std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from)) {
        if !p.is_file() {
            return Err(RuntimeError::Unavailable(format!(
                "{} (from --ort-lib or ORT_DYLIB_PATH) is not a file",
                p.display()
            )));
        }
        return Ok((p, Source::Explicit));
    }
    if let Some(p) = beside_executable() {
        return Ok((p, Source::BesideExecutable));
    }
    let cached = cached_library();
    if cached.is_file() {
        match sha256_file(&cached) {
            Ok(h) if h == LIB_SHA256 => return Ok((cached, Source::Cache)),
            Ok(h) => tracing::warn!("{} has SHA-256 {h}, expected {LIB_SHA256}: fetching it again", cached.display()),
            Err(e) => tracing::warn!("cannot read {}: {e}: fetching it again", cached.display()),
        }
    }
    fetch(&cached).map(|p| (p, Source::Fetched))
}

fn fetch(target: &Path) -> Result<PathBuf, RuntimeError> {
    let fail = |m: String| RuntimeError::Unavailable(m);
    if std::env::consts::ARCH != "x86_64" || std::env::consts::OS != "linux" {
        return Err(fail(format!(
            "the pinned ONNX Runtime build is for x86_64 Linux, this is {}-{}: install ONNX Runtime >= 1.24 and set ORT_DYLIB_PATH",
            std::env::consts::ARCH,
            std::env::consts::OS
        )));
    }
    let python = std::env::var("DYNAV_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let dir = target.parent().ok_or_else(|| fail(format!("bad cache path {}", target.display())))?;
    std::fs::create_dir_all(dir).map_err(|e| fail(format!("cannot create {}: {e}", dir.display())))?;
    let work = dir.join(format!(
        ".fetch-{}-{}",
        std::process::id(),
        std::time::UNIX_EPOCH.elapsed().map(|d| d.as_nanos()).unwrap_or(0)
    ));
    std::fs::create_dir_all(&work).map_err(|e| fail(format!("cannot create {}: {e}", work.display())))?;
    let cleanup = |w: &Path| {
        let _ = std::fs::remove_dir_all(w);
    };
    eprintln!(
        "dynav: ONNX Runtime {ORT_VERSION} not found; fetching the pinned onnxruntime wheel from PyPI with pip (one time, ~28 MB) into {}",
        dir.display()
    );
    let out = Command::new(&python)
        .args(["-m", "pip", "download", &format!("onnxruntime=={ORT_VERSION}"), "--no-deps", "--only-binary=:all:"])
        .args(["--platform", WHEEL_PLATFORM, "--python-version", WHEEL_PYTHON, "--implementation", "cp", "--quiet"])
        .arg("-d")
        .arg(&work)
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => {
            cleanup(&work);
            return Err(fail(format!(
                "cannot run `{python} -m pip` ({e}); install pip, or point ORT_DYLIB_PATH at libonnxruntime.so (>= 1.24)"
            )));
        }
    };
    if !out.status.success() {
        cleanup(&work);
        return Err(fail(format!(
            "pip download onnxruntime=={ORT_VERSION} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let wheel = work.join(WHEEL_FILE);
    let got = sha256_file(&wheel).map_err(|e| fail(format!("pip did not leave {}: {e}", wheel.display())))?;
    if got != WHEEL_SHA256 {
        cleanup(&work);
        return Err(fail(format!("{WHEEL_FILE} has SHA-256 {got}, expected {WHEEL_SHA256}: refusing it")));
    }
    let member = format!("onnxruntime/capi/{LIB_FILE}");
    let extract = "import sys, zipfile\nwith zipfile.ZipFile(sys.argv[1]) as z, open(sys.argv[3], 'wb') as f:\n    f.write(z.read(sys.argv[2]))\n";
    let staged = work.join(LIB_FILE);
    let ok = Command::new(&python).arg("-c").arg(extract).arg(&wheel).arg(&member).arg(&staged).status();
    if !ok.is_ok_and(|s| s.success()) {
        cleanup(&work);
        return Err(fail(format!("cannot extract {member} from {WHEEL_FILE}")));
    }
    let got = sha256_file(&staged).map_err(|e| fail(e.to_string()))?;
    if got != LIB_SHA256 {
        cleanup(&work);
        return Err(fail(format!("{LIB_FILE} has SHA-256 {got}, expected {LIB_SHA256}: refusing it")));
    }
    std::fs::rename(&staged, target)
        .map_err(|e| fail(format!("cannot move the library into {}: {e}", target.display())))?;
    cleanup(&work);
    eprintln!("dynav: ONNX Runtime {ORT_VERSION} ready at {}", target.display());
    Ok(target.to_path_buf())
}

static ENVIRONMENT: OnceLock<Result<(ort::environment::Environment, PathBuf), RuntimeError>> = OnceLock::new();

/// The process's ONNX Runtime environment, loading the library on first use (later calls
/// return the same environment, whatever path they pass).
pub fn environment(explicit: Option<&Path>) -> Result<&'static ort::environment::Environment, RuntimeError> {
    let r = ENVIRONMENT.get_or_init(|| {
        let (path, source) = locate(explicit)?;
        tracing::info!(path = %path.display(), ?source, "loading ONNX Runtime");
        let builder =
            ort::init_from(&path).map_err(|e| RuntimeError::Load { path: path.clone(), detail: e.to_string() })?;
        let env = builder
            .with_name("dynav")
            .build()
            .map_err(|e| RuntimeError::Load { path: path.clone(), detail: e.to_string() })?;
        Ok((env, path))
    });
    match r {
        Ok((env, _)) => Ok(env),
        Err(e) => Err(e.clone()),
    }
}

/// Path of the loaded library, if loaded.
pub fn loaded_library() -> Option<&'static Path> {
    match ENVIRONMENT.get() {
        Some(Ok((_, p))) => Some(p.as_path()),
        _ => None,
    }
}

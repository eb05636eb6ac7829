//! The deployment files — the Kubernetes manifests under `deploy/k8s/` and the systemd units under
//! `deploy/systemd/` — read the way Kubernetes and systemd read them, for the tests that hold them
//! to the binaries they start:
//!
//! * [`manifests`]: every YAML document under `deploy/k8s/`, with its file;
//! * [`command_lines`]: every command line a manifest's container or a unit's `Exec*=` starts,
//!   as the program will see it: Kubernetes' `$(VAR)` expansion from the container's `env` (the
//!   downward API's values get sample values: a pod name, a StatefulSet pod's index), `sh -c`
//!   scripts followed to the lines that run a program, with the shell's quoting and `$var`
//!   expansion, and systemd's quoting and `Environment=` variables;
//! * [`expand_k8s`] and [`shell_words`]: those two expansions on their own.
//!
//! Used by this crate's `tests/deploy.rs`, by `dynav`'s unit tests (through this crate) and by
//! `dynav-bridge`'s unit tests, which include this file by path: it needs nothing but std,
//! serde and serde_yaml.

use serde::Deserialize;
use serde_yaml::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Variables that deploy scripts set themselves, with every value a script can give them. A
/// command line that uses one is produced once per value; a script variable missing here is an
/// error, so that no value goes unchecked.
pub const SCRIPT_VARIABLES: &[(&str, &[&str])] = &[
    // deploy/k8s/learner.yaml: `--resume` once the run directory holds a checkpoint.
    ("resume", &["", "--resume"]),
];

/// The programs whose command lines the tests parse with the real binaries' parsers.
pub const PROGRAMS: &[&str] = &["dynav", "dynav-bridge", "dynav-router"];

/// One YAML document of a manifest file.
#[derive(Debug, Clone)]
pub struct Manifest {
    /// The file, relative to the workspace root (`deploy/k8s/zenohd.yaml`).
    pub file: String,
    /// The document's place in the file (0 for the first).
    pub index: usize,
    /// The document.
    pub doc: Value,
}

impl Manifest {
    /// `kind` (empty if absent).
    pub fn kind(&self) -> &str {
        self.doc["kind"].as_str().unwrap_or("")
    }

    /// `metadata.name` (empty if absent).
    pub fn name(&self) -> &str {
        self.doc["metadata"]["name"].as_str().unwrap_or("")
    }

    /// `deploy/k8s/zenohd.yaml: Deployment/zenohd`, for messages.
    pub fn label(&self) -> String {
        format!("{}: {}/{}", self.file, self.kind(), self.name())
    }
}

/// One command line a deployment file starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CommandLine {
    /// Where it comes from: the file, the object and container or unit key, and the values given
    /// to script variables, e.g. `deploy/k8s/learner.yaml: Deployment/dynav-learner, container
    /// learner, resume="--resume"`.
    pub source: String,
    /// The arguments as the program receives them, the program first.
    pub argv: Vec<String>,
}

impl CommandLine {
    /// The program's file name (`dynav` for `/usr/local/bin/dynav`).
    pub fn program(&self) -> &str {
        self.argv.first().map_or("", |p| p.rsplit('/').next().unwrap_or(p))
    }

    /// The value of `--flag VALUE` or `--flag=VALUE` (the first one given).
    pub fn value_of(&self, flag: &str) -> Option<&str> {
        let mut args = self.argv.iter().skip(1);
        while let Some(a) = args.next() {
            if a == flag {
                return args.next().map(String::as_str);
            }
            if let Some(v) = a.strip_prefix(flag).and_then(|r| r.strip_prefix('=')) {
                return Some(v);
            }
        }
        None
    }
}

/// The files under `root/dir` (recursively) whose names end with one of `suffixes`, sorted.
///
/// # Errors
/// If a directory cannot be read.
pub fn files_under(root: &Path, dir: &str, suffixes: &[&str]) -> Result<Vec<PathBuf>, String> {
    fn walk(d: &Path, suffixes: &[&str], out: &mut Vec<PathBuf>) -> Result<(), String> {
        let entries = std::fs::read_dir(d).map_err(|e| format!("cannot read {}: {e}", d.display()))?;
        for entry in entries {
            let path = entry.map_err(|e| format!("cannot read {}: {e}", d.display()))?.path();
            if path.is_dir() {
                walk(&path, suffixes, out)?;
            } else if path.file_name().and_then(|n| n.to_str()).is_some_and(|n| suffixes.iter().any(|s| n.ends_with(s)))
            {
                out.push(path);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(&root.join(dir), suffixes, &mut out)?;
    out.sort();
    Ok(out)
}

/// `path` relative to `root`, with `/` separators (the path itself if it is not under `root`).
pub fn relative(root: &Path, path: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path);
    rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/")
}

/// The YAML documents of `text` (empty documents left out).
///
/// # Errors
/// serde_yaml's message if the text is not YAML (a key given twice in a mapping included).
pub fn yaml_documents(text: &str) -> Result<Vec<(usize, Value)>, String> {
    let mut out = Vec::new();
    for (index, de) in serde_yaml::Deserializer::from_str(text).enumerate() {
        let doc = Value::deserialize(de).map_err(|e| format!("document {index}: {e}"))?;
        if !doc.is_null() {
            out.push((index, doc));
        }
    }
    Ok(out)
}

/// The manifest files: `deploy/k8s/**/*.yaml` and `*.yml`.
///
/// # Errors
/// If the directory cannot be read.
pub fn manifest_files(root: &Path) -> Result<Vec<PathBuf>, String> {
    files_under(root, "deploy/k8s", &[".yaml", ".yml"])
}

/// Every document of every manifest file.
///
/// # Errors
/// If a file cannot be read or is not YAML.
pub fn manifests(root: &Path) -> Result<Vec<Manifest>, String> {
    let mut out = Vec::new();
    for path in manifest_files(root)? {
        let file = relative(root, &path);
        let text = std::fs::read_to_string(&path).map_err(|e| format!("cannot read {file}: {e}"))?;
        for (index, doc) in yaml_documents(&text).map_err(|e| format!("{file}: {e}"))? {
            out.push(Manifest { file: file.clone(), index, doc });
        }
    }
    Ok(out)
}

/// The pod spec an object runs: `spec` of a Pod, `spec.template.spec` of a Deployment,
/// StatefulSet, DaemonSet, ReplicaSet or Job, `spec.jobTemplate.spec.template.spec` of a CronJob.
pub fn pod_spec(doc: &Value) -> Option<&Value> {
    let spec = match doc["kind"].as_str()? {
        "Pod" => &doc["spec"],
        "Deployment" | "StatefulSet" | "DaemonSet" | "ReplicaSet" | "Job" => &doc["spec"]["template"]["spec"],
        "CronJob" => &doc["spec"]["jobTemplate"]["spec"]["template"]["spec"],
        _ => return None,
    };
    spec.is_mapping().then_some(spec)
}

/// The pod template's labels (`metadata.labels` of a Pod).
pub fn pod_labels(doc: &Value) -> Option<&Value> {
    let labels = match doc["kind"].as_str()? {
        "Pod" => &doc["metadata"]["labels"],
        "CronJob" => &doc["spec"]["jobTemplate"]["spec"]["template"]["metadata"]["labels"],
        _ => &doc["spec"]["template"]["metadata"]["labels"],
    };
    labels.is_mapping().then_some(labels)
}

/// The init containers and containers of a pod spec.
pub fn containers(pod_spec: &Value) -> Vec<&Value> {
    ["initContainers", "containers"].iter().filter_map(|k| pod_spec[*k].as_sequence()).flat_map(|s| s.iter()).collect()
}

/// Every command line started by the manifests and the systemd units (`deploy/systemd/*.service`).
/// Containers without a `command` run their image's entrypoint, which these files do not show:
/// they are left out.
///
/// # Errors
/// If a file cannot be read or parsed, or a command line cannot be followed (a variable without
/// a value, shell syntax beyond one simple command per line).
pub fn command_lines(root: &Path) -> Result<Vec<CommandLine>, String> {
    let mut out = Vec::new();
    for m in manifests(root)? {
        out.extend(manifest_command_lines(&m)?);
    }
    for path in files_under(root, "deploy/systemd", &[".service"])? {
        let file = relative(root, &path);
        let text = std::fs::read_to_string(&path).map_err(|e| format!("cannot read {file}: {e}"))?;
        out.extend(unit_command_lines(&file, &text)?);
    }
    Ok(out)
}

/// The command lines of one manifest document's containers.
///
/// # Errors
/// As [`command_lines`].
pub fn manifest_command_lines(m: &Manifest) -> Result<Vec<CommandLine>, String> {
    let Some(spec) = pod_spec(&m.doc) else { return Ok(Vec::new()) };
    let mut out = Vec::new();
    for c in containers(spec) {
        let name = c["name"].as_str().unwrap_or("?");
        let source = format!("{}, container {name}", m.label());
        let Some(command) = c["command"].as_sequence() else { continue };
        let env = container_env(m, c).map_err(|e| format!("{source}: {e}"))?;
        let strings = |v: Option<&Vec<Value>>| -> Result<Vec<String>, String> {
            v.map_or(&[][..], Vec::as_slice)
                .iter()
                .map(|a| {
                    a.as_str().map(|s| expand_k8s(s, &env)).ok_or_else(|| format!("{source}: {a:?} is not a string"))
                })
                .collect()
        };
        let mut argv = strings(Some(command))?;
        argv.extend(strings(c["args"].as_sequence())?);
        match shell_script(&argv) {
            Some(script) => out.extend(script_command_lines(&source, script, &env)?),
            None => out.push(CommandLine { source, argv }),
        }
    }
    Ok(out)
}

/// The environment of container `c` of `m` as its process sees it, with sample values for the
/// downward API (`metadata.name`: the first pod's name, a StatefulSet's pod index label: its
/// first index). Values from ConfigMaps or Secrets are not followed.
fn container_env(m: &Manifest, c: &Value) -> Result<BTreeMap<String, String>, String> {
    let kind = m.kind();
    let first_index = m.doc["spec"]["ordinals"]["start"].as_u64().unwrap_or(0);
    let pod_name = match kind {
        "Pod" => m.name().to_string(),
        "StatefulSet" => format!("{}-{first_index}", m.name()),
        "Deployment" | "ReplicaSet" => format!("{}-6d4cf56db6-x2k4p", m.name()),
        _ => format!("{}-x2k4p", m.name()),
    };
    let mut env = BTreeMap::new();
    for e in c["env"].as_sequence().map_or(&[][..], Vec::as_slice) {
        let name = e["name"].as_str().ok_or("an env entry without a name")?.to_string();
        let value = if let Some(v) = e["value"].as_str() {
            expand_k8s(v, &env)
        } else if let Some(path) = e["valueFrom"]["fieldRef"]["fieldPath"].as_str() {
            match path {
                "metadata.name" => pod_name.clone(),
                "metadata.namespace" => m.doc["metadata"]["namespace"].as_str().unwrap_or("default").to_string(),
                "metadata.uid" => "3f2c9a60-1b7e-4c1d-9a55-0d6f2b8e7a41".to_string(),
                "spec.nodeName" => "node-0".to_string(),
                "spec.serviceAccountName" => "default".to_string(),
                "status.podIP" | "status.hostIP" => "10.0.0.17".to_string(),
                "metadata.labels['apps.kubernetes.io/pod-index']" if kind == "StatefulSet" => first_index.to_string(),
                "metadata.labels['apps.kubernetes.io/pod-index']" => {
                    return Err(format!("env {name}: only a StatefulSet's pods carry apps.kubernetes.io/pod-index"))
                }
                other => match other.strip_prefix("metadata.labels['").and_then(|r| r.strip_suffix("']")) {
                    Some(label) => pod_labels(&m.doc)
                        .and_then(|l| l[label].as_str())
                        .ok_or_else(|| format!("env {name}: the pod template has no label {label:?}"))?
                        .to_string(),
                    None => return Err(format!("env {name}: no sample value for the field {other:?}")),
                },
            }
        } else if e["valueFrom"]["resourceFieldRef"].is_mapping() {
            "1".to_string()
        } else {
            return Err(format!("env {name}: its value is not followed here (only value, fieldRef, resourceFieldRef)"));
        };
        env.insert(name, value);
    }
    Ok(env)
}

/// Kubernetes' expansion of `command` and `args` (and of `env` values): `$(VAR)` becomes the
/// value of VAR if the container's environment defines it and stays as written if not, `$$`
/// becomes `$`, and any other `$` stays.
pub fn expand_k8s(s: &str, env: &BTreeMap<String, String>) -> String {
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find('$') {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        if let Some(tail) = after.strip_prefix('$') {
            out.push('$');
            rest = tail;
        } else if let Some(close) = after.strip_prefix('(').and_then(|t| t.find(')')) {
            let name = &after[1..=close];
            match env.get(name) {
                Some(v) => out.push_str(v),
                None => out.push_str(&rest[i..i + close + 3]),
            }
            rest = &after[close + 2..];
        } else {
            out.push('$');
            rest = after;
        }
    }
    out.push_str(rest);
    out
}

/// The script of `sh -c SCRIPT` (also `/bin/sh`, `bash`, `dash`, with options such as `-ec`).
fn shell_script(argv: &[String]) -> Option<&str> {
    let program = argv.first()?.rsplit('/').next()?;
    if !matches!(program, "sh" | "bash" | "dash") {
        return None;
    }
    let mut args = argv.iter().skip(1);
    for a in args.by_ref() {
        match a.strip_prefix('-') {
            Some(flags) if !flags.starts_with('-') => {
                if flags.contains('c') {
                    break;
                }
            }
            _ => return None,
        }
    }
    args.next().map(String::as_str)
}

/// The command lines of a shell script that start one of [`PROGRAMS`]: lines that begin with
/// the program (or with `exec` and the program). Variables come from the container's
/// environment and [`SCRIPT_VARIABLES`]. A program named anywhere else in a line is an error:
/// the tests could not follow it.
fn script_command_lines(
    source: &str,
    script: &str,
    env: &BTreeMap<String, String>,
) -> Result<Vec<CommandLine>, String> {
    let script = script.replace("\\\n", "");
    let mut out = Vec::new();
    for (n, line) in script.lines().enumerate() {
        let line = line.trim();
        let words: Vec<&str> = line.split_whitespace().collect();
        let start = usize::from(words.first() == Some(&"exec"));
        let is_program = |w: &str| {
            let w = w.trim_matches(|c| matches!(c, '"' | '\'' | ';' | '(' | ')' | '&' | '|'));
            PROGRAMS.contains(&w.rsplit('/').next().unwrap_or(w))
        };
        if line.starts_with('#') || !words.iter().any(|w| is_program(w)) {
            continue;
        }
        let at = format!("{source}, script line {}", n + 1);
        if !words.get(start).is_some_and(|w| is_program(w)) || words.iter().skip(start + 1).any(|w| is_program(w)) {
            return Err(format!("{at}: runs a program other than at the start of the line: {line:?}"));
        }
        for assignment in variants(line) {
            let lookup = |name: &str| {
                assignment
                    .iter()
                    .find(|(k, _)| *k == name)
                    .map(|(_, v)| v.to_string())
                    .or_else(|| env.get(name).cloned())
            };
            let mut argv = shell_words(line, &lookup).map_err(|e| format!("{at}: {e}"))?;
            if start == 1 {
                argv.remove(0);
            }
            let given: Vec<String> = assignment.iter().map(|(k, v)| format!("{k}={v:?}")).collect();
            let source = if given.is_empty() { at.clone() } else { format!("{at}, {}", given.join(", ")) };
            out.push(CommandLine { source, argv });
        }
    }
    Ok(out)
}

/// Every combination of values of the [`SCRIPT_VARIABLES`] that `line` uses.
fn variants(line: &str) -> Vec<Vec<(&'static str, &'static str)>> {
    let mut out = vec![Vec::new()];
    for (name, values) in SCRIPT_VARIABLES {
        let used = line.match_indices('$').any(|(i, _)| {
            let after = &line[i + 1..];
            let after = after.strip_prefix('{').unwrap_or(after);
            after.strip_prefix(name).is_some_and(|r| !r.starts_with(|c: char| c.is_ascii_alphanumeric() || c == '_'))
        });
        if used {
            out = out
                .into_iter()
                .flat_map(|combo| {
                    values.iter().map(move |v| {
                        let mut c = combo.clone();
                        c.push((*name, *v));
                        c
                    })
                })
                .collect();
        }
    }
    out
}

/// Splits one simple command line into words as a POSIX shell does: blanks separate words,
/// `'...'` is literal, `"..."` keeps blanks and expands `$var`, a backslash escapes the next
/// character, `$var` and `${var}` outside quotes are split at blanks (an empty one gives no
/// word), and `#` at the start of a word begins a comment. `lookup` gives a variable's value.
///
/// # Errors
/// A variable `lookup` has no value for, an unterminated quote, or syntax beyond one simple
/// command: operators (`; & | < > ( )`), backquotes, `$(...)`, positional and special
/// parameters, `${var...}` forms other than plain `${var}`.
pub fn shell_words(text: &str, lookup: &dyn Fn(&str) -> Option<String>) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            ' ' | '\t' | '\n' => {
                if in_word {
                    words.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            '#' if !in_word => break,
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(ch) => cur.push(ch),
                        None => return Err(format!("unterminated ' in {text:?}")),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(ch @ ('"' | '\\' | '$' | '`')) => cur.push(ch),
                            Some('\n') => {}
                            Some(ch) => {
                                cur.push('\\');
                                cur.push(ch);
                            }
                            None => return Err(format!("unterminated \" in {text:?}")),
                        },
                        Some('$') => cur.push_str(&expand_variable(&mut chars, lookup, text)?),
                        Some('`') => return Err(format!("command substitution in {text:?}")),
                        Some(ch) => cur.push(ch),
                        None => return Err(format!("unterminated \" in {text:?}")),
                    }
                }
            }
            '\\' => match chars.next() {
                Some('\n') => {}
                Some(ch) => {
                    in_word = true;
                    cur.push(ch);
                }
                None => return Err(format!("a trailing backslash in {text:?}")),
            },
            '$' => {
                let value = expand_variable(&mut chars, lookup, text)?;
                let fields: Vec<&str> = value.split([' ', '\t', '\n']).filter(|f| !f.is_empty()).collect();
                if value.starts_with([' ', '\t', '\n']) && in_word {
                    words.push(std::mem::take(&mut cur));
                    in_word = false;
                }
                for (i, f) in fields.iter().enumerate() {
                    if i > 0 {
                        words.push(std::mem::take(&mut cur));
                    }
                    cur.push_str(f);
                    in_word = true;
                }
                if value.ends_with([' ', '\t', '\n']) && in_word {
                    words.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            ';' | '&' | '|' | '<' | '>' | '(' | ')' | '`' => {
                return Err(format!("shell syntax beyond a simple command ({c:?}) in {text:?}"))
            }
            ch => {
                in_word = true;
                cur.push(ch);
            }
        }
    }
    if in_word {
        words.push(cur);
    }
    Ok(words)
}

/// The value of the variable after a `$` (a lone `$` stays itself).
fn expand_variable(
    chars: &mut std::iter::Peekable<std::str::Chars<'_>>,
    lookup: &dyn Fn(&str) -> Option<String>,
    text: &str,
) -> Result<String, String> {
    let mut name = String::new();
    match chars.peek() {
        Some('{') => {
            chars.next();
            loop {
                match chars.next() {
                    Some('}') => break,
                    Some(ch) if ch.is_ascii_alphanumeric() || ch == '_' => name.push(ch),
                    _ => return Err(format!("a ${{...}} form other than ${{name}} in {text:?}")),
                }
            }
        }
        Some(ch) if ch.is_ascii_alphabetic() || *ch == '_' => {
            while let Some(ch) = chars.peek().copied().filter(|c| c.is_ascii_alphanumeric() || *c == '_') {
                name.push(ch);
                chars.next();
            }
        }
        Some(ch) if ch.is_ascii_digit() || matches!(ch, '@' | '*' | '#' | '?' | '$' | '!' | '-' | '(') => {
            return Err(format!("${ch} (a special parameter or substitution) in {text:?}"))
        }
        _ => return Ok("$".to_string()),
    }
    if name.is_empty() || name.starts_with(|c: char| c.is_ascii_digit()) {
        return Err(format!("a bad variable name after $ in {text:?}"));
    }
    lookup(&name).ok_or_else(|| {
        format!("${name} has no value here: define it in the container's env or add it to deploy::SCRIPT_VARIABLES")
    })
}

/// The unit keys that hold a command line.
const EXEC_KEYS: &[&str] =
    &["ExecCondition", "ExecStartPre", "ExecStart", "ExecStartPost", "ExecReload", "ExecStop", "ExecStopPost"];

/// The command lines of a systemd unit's `Exec*=` keys (`ExecStart=`, `ExecStartPre=`, ...):
/// continuation lines joined, the `@-:+!` prefixes dropped, quotes and backslashes as systemd
/// reads them, and `$VAR`/`${VAR}` from the unit's `Environment=` assignments (both split at
/// blanks here; systemd keeps `${VAR}` one word — the units set no variables so far).
///
/// # Errors
/// A line the tests cannot follow: a `%` specifier, a variable the unit does not set, shell
/// syntax (systemd runs no shell).
pub fn unit_command_lines(file: &str, text: &str) -> Result<Vec<CommandLine>, String> {
    let text = text.replace("\\\n", " ");
    let none = |_: &str| None;
    let mut env = BTreeMap::new();
    for line in text.lines() {
        if let Some(v) = line.trim().strip_prefix("Environment=") {
            for word in shell_words(v, &none).map_err(|e| format!("{file}: {e}"))? {
                let (k, v) = word.split_once('=').ok_or_else(|| format!("{file}: Environment= without =: {word:?}"))?;
                env.insert(k.to_string(), v.to_string());
            }
        }
    }
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.starts_with(['#', ';']) {
            continue;
        }
        let Some((key, value)) = line.split_once('=') else { continue };
        let key = key.trim();
        if !EXEC_KEYS.contains(&key) {
            continue;
        }
        let at = format!("{file}: {key}= (line {})", n + 1);
        let value = value.trim().trim_start_matches(['@', '-', ':', '+', '!']);
        if value.replace("%%", "").contains('%') {
            return Err(format!("{at}: a % specifier, which these tests do not expand"));
        }
        let lookup = |name: &str| env.get(name).cloned();
        let argv = shell_words(&value.replace("%%", "%"), &lookup).map_err(|e| format!("{at}: {e}"))?;
        out.push(CommandLine { source: at, argv });
    }
    Ok(out)
}

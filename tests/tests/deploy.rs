//! The deployment files against the tools that read them, without starting anything:
//!
//! * every Kubernetes manifest under `deploy/k8s/` against the API's schemas for Kubernetes
//!   1.37 in strict mode (kubernetes-validate, offline, through
//!   `tests/python/validate_manifests.py`), and a broken manifest refused;
//! * the house rules the schemas cannot see: one namespace, non-root containers with resources,
//!   selectors that select, references (ConfigMaps, claims, Services, the autoscaler's target,
//!   the routers the clients connect to) that resolve, the kustomization listing every file;
//! * every TOML file under `deploy/` and `models/` parses, the learner's config is one the
//!   learner accepts, and every JSON5 Zenoh config (the router ConfigMap's included) is accepted
//!   by zenoh's own parser, the ConfigMap's equal to `deploy/zenoh/router.json5` but for its
//!   listen endpoint;
//! * the Containerfile builds what the manifests run, with ONNX Runtime pinned as the runtime
//!   loader pins it.
//!
//! That the binaries accept the command lines is tested beside their parsers: `dynav`'s unit
//! tests (services/dynav/src/main.rs) and `dynav-bridge`'s (services/cli/src/bin).

use dynav_proto::acl::AclSpec;
use dynav_tests::deploy::{self, CommandLine, Manifest};
use serde_json::Value as Json;
use serde_yaml::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Kubernetes version whose API schemas the manifests must meet: the newest that
/// kubernetes-validate (tests/python/requirements.txt) ships.
const KUBERNETES_VERSION: &str = "1.37.0";

/// Where every pod mounts its certificate volume (cert-manager's CSI driver: `ca.crt`,
/// `tls.crt`, `tls.key`).
const TLS_MOUNT: &str = "/etc/dynav-tls";

fn root() -> PathBuf {
    dynav_tests::workspace_root()
}

fn manifests() -> Vec<Manifest> {
    deploy::manifests(&root()).unwrap_or_else(|e| panic!("{e}"))
}

fn command_lines() -> Vec<CommandLine> {
    deploy::command_lines(&root()).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs `validate_manifests.py --strict` on `paths` and returns its report.
fn validate(paths: &[&Path]) -> Json {
    let out = Command::new(dynav_tests::python())
        .arg(root().join("tests/python/validate_manifests.py"))
        .args(["--kubernetes-version", KUBERNETES_VERSION, "--strict"])
        .args(paths)
        .output()
        .expect("run validate_manifests.py");
    assert!(
        out.status.success(),
        "validate_manifests.py failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("validate_manifests.py printed no JSON report ({e}):\n{}", String::from_utf8_lossy(&out.stdout))
    })
}

/// The report's files by path relative to `base`.
fn report_files<'a>(report: &'a Json, base: &Path) -> BTreeMap<String, &'a Json> {
    report["files"]
        .as_array()
        .expect("files")
        .iter()
        .map(|f| (deploy::relative(base, Path::new(f["path"].as_str().expect("path"))), f))
        .collect()
}

fn object<'a>(all: &'a [Manifest], kind: &str, name: &str) -> Option<&'a Manifest> {
    all.iter().find(|m| m.kind() == kind && m.name() == name)
}

#[test]
fn every_manifest_is_valid_against_the_kubernetes_api_schemas() {
    let root = root();
    let report = validate(&[&root.join("deploy/k8s")]);
    assert_eq!(report["strict"], true);
    assert_eq!(report["schema_version"], "1.37", "{}", report["validator"]);
    let versions: Vec<&str> =
        report["versions"].as_array().expect("versions").iter().filter_map(Json::as_str).collect();
    assert_eq!(
        versions.last(),
        Some(&KUBERNETES_VERSION),
        "{} ships schemas up to {:?}: validate against the newest (KUBERNETES_VERSION)",
        report["validator"],
        versions.last()
    );

    let files = report_files(&report, &root);
    let expected: BTreeSet<String> =
        deploy::manifest_files(&root).expect("manifest files").iter().map(|p| deploy::relative(&root, p)).collect();
    assert_eq!(files.keys().cloned().collect::<BTreeSet<_>>(), expected, "every manifest file was checked");
    assert!(expected.len() >= 6, "namespace, router, policy server, learner, workers and kustomization: {expected:?}");

    // The Python and the Rust side (which the other tests read) see the same documents.
    let ours = manifests();
    let mut checked = 0;
    for (file, f) in &files {
        assert!(f["error"].is_null(), "{file}: {}", f["error"]);
        let docs = f["documents"].as_array().expect("documents");
        assert!(!docs.is_empty(), "{file} holds no document");
        let rust: Vec<(usize, &str)> = ours.iter().filter(|m| &m.file == file).map(|m| (m.index, m.kind())).collect();
        let python: Vec<(usize, &str)> = docs
            .iter()
            .map(|d| (d["index"].as_u64().expect("index") as usize, d["kind"].as_str().unwrap_or("")))
            .collect();
        assert_eq!(rust, python, "{file}: the documents serde_yaml and PyYAML read");
        for d in docs {
            let what = format!("{file} document {}: {}/{}", d["index"], d["kind"], d["name"]);
            match d["status"].as_str() {
                Some("valid") => checked += 1,
                Some("skipped") => assert_eq!(d["kind"], "Kustomization", "{what} was skipped: {}", d["error"]),
                _ => panic!(
                    "{what} is refused by the Kubernetes {KUBERNETES_VERSION} schema: {} (at {})",
                    d["error"], d["path"]
                ),
            }
        }
    }
    assert!(checked >= 11, "{checked} objects checked");
}

#[test]
fn a_broken_manifest_is_refused() {
    let dir = dynav_tests::TempDir::new("deploy-broken-manifests");
    let broken = dir.path().join("broken.yaml");
    std::fs::write(
        &broken,
        r#"apiVersion: apps/v1
kind: Deployment
metadata: {name: typo, namespace: dynav}
spec:
  replicas: four
  selector: {matchLabels: {app: a}}
  template:
    metadata: {labels: {app: a}}
    spec:
      containers: [{name: c, image: "dynav:0.1.0"}]
---
apiVersion: v1
kind: Service
metadata: {name: unknown-field}
spec:
  ports: [{port: 7447, targetPrt: 7447}]
---
apiVersion: v1
kind: ConfigMap
metadata: {name: fine}
data: {a: b}
"#,
    )
    .expect("write");
    std::fs::write(dir.path().join("syntax.yaml"), "kind: [ConfigMap\n").expect("write");
    std::fs::write(dir.path().join("twice.yaml"), "apiVersion: v1\nkind: ConfigMap\nkind: Secret\n").expect("write");
    let report = validate(&[dir.path()]);
    let files = report_files(&report, dir.path());
    assert_eq!(files.len(), 3, "{files:?}");

    let docs = files["broken.yaml"]["documents"].as_array().expect("documents");
    let status: Vec<&str> = docs.iter().map(|d| d["status"].as_str().unwrap_or("")).collect();
    assert_eq!(status, ["invalid", "invalid", "valid"], "{docs:?}");
    assert_eq!(docs[0]["path"], "spec.replicas", "{}", docs[0]);
    // Strict mode: a field the API does not define is an error, not ignored.
    assert!(docs[1]["error"].as_str().is_some_and(|e| e.contains("targetPrt")), "{}", docs[1]);

    let syntax = files["syntax.yaml"];
    assert!(syntax["error"].as_str().is_some_and(|e| !e.is_empty()), "{syntax}");
    let twice = files["twice.yaml"];
    assert!(twice["error"].as_str().is_some_and(|e| e.contains("duplicate key")), "{twice}");
    // serde_yaml (the Rust tests' reader) refuses both as well.
    assert!(deploy::yaml_documents("kind: [ConfigMap\n").is_err());
    assert!(deploy::yaml_documents("apiVersion: v1\nkind: ConfigMap\nkind: Secret\n").is_err());
}

#[test]
fn the_kustomization_lists_every_manifest() {
    let root = root();
    let all = manifests();
    let k = all.iter().find(|m| m.kind() == "Kustomization").expect("deploy/k8s/kustomization.yaml");
    assert_eq!(k.file, "deploy/k8s/kustomization.yaml");
    assert_eq!(k.doc["apiVersion"], "kustomize.config.k8s.io/v1beta1");
    assert_eq!(k.doc["namespace"], "dynav");
    let listed: BTreeSet<String> = k.doc["resources"]
        .as_sequence()
        .expect("resources")
        .iter()
        .map(|r| format!("deploy/k8s/{}", r.as_str().expect("a resource path")))
        .collect();
    let files: BTreeSet<String> = deploy::manifest_files(&root)
        .expect("files")
        .iter()
        .map(|p| deploy::relative(&root, p))
        .filter(|f| f != &k.file)
        .collect();
    assert_eq!(listed, files, "kustomization.yaml's resources are exactly the other manifests");
}

/// `doc[key]` of a mapping of strings, as a map.
fn string_map(v: &Value) -> BTreeMap<String, String> {
    v.as_mapping()
        .map(|m| m.iter().filter_map(|(k, v)| Some((k.as_str()?.to_string(), v.as_str()?.to_string()))).collect())
        .unwrap_or_default()
}

/// A container's effective security setting: its own, else the pod's.
fn security<'a>(pod: &'a Value, c: &'a Value, key: &str) -> &'a Value {
    let own = &c["securityContext"][key];
    if own.is_null() {
        &pod["securityContext"][key]
    } else {
        own
    }
}

fn workloads(all: &[Manifest]) -> impl Iterator<Item = &Manifest> {
    all.iter().filter(|m| deploy::pod_spec(&m.doc).is_some())
}

#[test]
fn every_object_follows_the_house_rules() {
    let all = manifests();
    let mut problems = Vec::new();
    let mut check = |ok: bool, what: String| {
        if !ok {
            problems.push(what);
        }
    };
    assert!(object(&all, "Namespace", "dynav").is_some(), "a Namespace dynav");
    for m in all.iter().filter(|m| m.kind() != "Kustomization") {
        let at = m.label();
        if m.kind() != "Namespace" {
            check(m.doc["metadata"]["namespace"] == "dynav", format!("{at}: not in the namespace dynav"));
        }
        check(
            m.doc["metadata"]["labels"]["app.kubernetes.io/part-of"] == "dynav",
            format!("{at}: no label app.kubernetes.io/part-of=dynav"),
        );
    }

    let pvcs: BTreeSet<&str> = all.iter().filter(|m| m.kind() == "PersistentVolumeClaim").map(|m| m.name()).collect();
    let config_maps: BTreeMap<&str, &Manifest> =
        all.iter().filter(|m| m.kind() == "ConfigMap").map(|m| (m.name(), m)).collect();
    for m in workloads(&all) {
        let at = m.label();
        let pod = deploy::pod_spec(&m.doc).expect("pod spec");
        let labels = string_map(deploy::pod_labels(&m.doc).unwrap_or(&Value::Null));
        let selector = string_map(&m.doc["spec"]["selector"]["matchLabels"]);
        check(
            !selector.is_empty() && selector.iter().all(|(k, v)| labels.get(k) == Some(v)),
            format!("{at}: selector {selector:?} does not select its pods {labels:?}"),
        );
        check(pod["automountServiceAccountToken"] == false, format!("{at}: mounts a service account token"));
        check(pod["enableServiceLinks"] == false, format!("{at}: gets the Services' environment variables"));
        let volumes: BTreeMap<&str, &Value> = pod["volumes"]
            .as_sequence()
            .map_or(&[][..], Vec::as_slice)
            .iter()
            .map(|v| (v["name"].as_str().unwrap_or(""), v))
            .collect();
        for (name, v) in &volumes {
            if let Some(claim) = v["persistentVolumeClaim"]["claimName"].as_str() {
                check(pvcs.contains(claim), format!("{at}: volume {name} claims {claim}, which no manifest defines"));
            }
            if let Some(cm) = v["configMap"]["name"].as_str() {
                check(config_maps.contains_key(cm), format!("{at}: volume {name} mounts ConfigMap {cm}, not defined"));
            }
        }
        for c in deploy::containers(pod) {
            let at = format!("{at}, container {}", c["name"].as_str().unwrap_or("?"));
            let image = c["image"].as_str().unwrap_or("");
            check(!image.is_empty() && image.contains(':'), format!("{at}: image {image:?} has no tag"));
            check(c["imagePullPolicy"] == "IfNotPresent", format!("{at}: imagePullPolicy is not IfNotPresent"));
            if image.starts_with("dynav:") {
                // The image has no entrypoint (deploy/container/Containerfile): say what runs.
                check(c["command"].is_sequence(), format!("{at}: a dynav container without a command"));
            }
            for side in ["requests", "limits"] {
                for r in ["cpu", "memory"] {
                    check(!c["resources"][side][r].is_null(), format!("{at}: no resources.{side}.{r}"));
                }
            }
            check(*security(pod, c, "runAsNonRoot") == true, format!("{at}: runAsNonRoot is not true"));
            check(security(pod, c, "runAsUser").as_u64() == Some(10001), format!("{at}: runAsUser is not 10001"));
            check(c["securityContext"]["allowPrivilegeEscalation"] == false, format!("{at}: may escalate privileges"));
            check(c["securityContext"]["privileged"] != true, format!("{at}: privileged"));
            check(c["securityContext"]["readOnlyRootFilesystem"] == true, format!("{at}: writable root filesystem"));
            let drops: Vec<&str> = c["securityContext"]["capabilities"]["drop"]
                .as_sequence()
                .map_or(&[][..], Vec::as_slice)
                .iter()
                .filter_map(Value::as_str)
                .collect();
            check(drops.contains(&"ALL"), format!("{at}: does not drop ALL capabilities"));
            check(
                security(pod, c, "seccompProfile")["type"] == "RuntimeDefault",
                format!("{at}: no RuntimeDefault seccomp profile"),
            );
            let ports: BTreeSet<String> = c["ports"]
                .as_sequence()
                .map_or(&[][..], Vec::as_slice)
                .iter()
                .flat_map(|p| {
                    [p["name"].as_str().map(str::to_string), p["containerPort"].as_u64().map(|n| n.to_string())]
                })
                .flatten()
                .collect();
            for probe in ["readinessProbe", "livenessProbe", "startupProbe"] {
                let port = &c[probe]["tcpSocket"]["port"];
                let port = port.as_str().map(str::to_string).or_else(|| port.as_u64().map(|n| n.to_string()));
                if let Some(port) = port {
                    check(ports.contains(&port), format!("{at}: {probe} probes port {port}, which it does not open"));
                }
            }
            for mount in c["volumeMounts"].as_sequence().map_or(&[][..], Vec::as_slice) {
                let name = mount["name"].as_str().unwrap_or("");
                check(volumes.contains_key(name), format!("{at}: mounts volume {name}, which the pod does not have"));
            }
        }
    }
    let zenohd = object(&all, "Deployment", "zenohd").expect("Deployment zenohd");
    let router = &deploy::pod_spec(&zenohd.doc).expect("pod")["containers"][0];
    check(
        router["readinessProbe"]["tcpSocket"]["port"].is_string()
            && router["livenessProbe"]["tcpSocket"]["port"].is_string(),
        "zenohd: readiness and liveness tcpSocket probes".into(),
    );

    // Services select pods and reach a port they open.
    let services: Vec<&Manifest> = all.iter().filter(|m| m.kind() == "Service").collect();
    for s in &services {
        let at = s.label();
        let selector = string_map(&s.doc["spec"]["selector"]);
        let selected: Vec<&Manifest> = workloads(&all)
            .filter(|w| {
                let labels = string_map(deploy::pod_labels(&w.doc).unwrap_or(&Value::Null));
                !selector.is_empty() && selector.iter().all(|(k, v)| labels.get(k) == Some(v))
            })
            .collect();
        check(!selected.is_empty(), format!("{at}: its selector {selector:?} selects no workload's pods"));
        for p in s.doc["spec"]["ports"].as_sequence().map_or(&[][..], Vec::as_slice) {
            let target = &p["targetPort"];
            let target = target.as_str().map(str::to_string).or_else(|| target.as_u64().map(|n| n.to_string()));
            let target = target.or_else(|| p["port"].as_u64().map(|n| n.to_string())).unwrap_or_default();
            let opened = selected.iter().any(|w| {
                deploy::containers(deploy::pod_spec(&w.doc).expect("pod")).iter().any(|c| {
                    c["ports"].as_sequence().map_or(&[][..], Vec::as_slice).iter().any(|cp| {
                        cp["name"].as_str() == Some(target.as_str())
                            || cp["containerPort"].as_u64().map(|n| n.to_string()) == Some(target.clone())
                    })
                })
            });
            check(opened, format!("{at}: port {:?} targets {target}, which its pods do not open", p["port"]));
        }
        if s.doc["spec"]["ports"].is_null() {
            check(s.doc["spec"]["clusterIP"] == "None", format!("{at}: no ports but not headless"));
        }
    }
    for st in all.iter().filter(|m| m.kind() == "StatefulSet") {
        let svc = st.doc["spec"]["serviceName"].as_str().unwrap_or("");
        check(
            object(&all, "Service", svc).is_some(),
            format!("{}: its serviceName {svc:?} is not defined", st.label()),
        );
    }
    for h in all.iter().filter(|m| m.kind() == "HorizontalPodAutoscaler") {
        let target = &h.doc["spec"]["scaleTargetRef"];
        let (kind, name) = (target["kind"].as_str().unwrap_or(""), target["name"].as_str().unwrap_or(""));
        match object(&all, kind, name) {
            None => check(false, format!("{}: scales {kind}/{name}, which is not defined", h.label())),
            Some(w) => {
                let replicas = w.doc["spec"]["replicas"].as_u64().unwrap_or(1);
                let (lo, hi) =
                    (h.doc["spec"]["minReplicas"].as_u64().unwrap_or(1), h.doc["spec"]["maxReplicas"].as_u64());
                check(
                    hi.is_some_and(|hi| lo <= replicas && replicas <= hi),
                    format!("{}: {kind}/{name} starts with {replicas}, outside {lo}..{hi:?}", h.label()),
                );
            }
        }
    }

    // Every Zenoh endpoint a command connects to is a Service of this namespace with that port.
    for line in command_lines().iter().filter(|l| deploy::PROGRAMS.contains(&l.program())) {
        for (i, a) in line.argv.iter().enumerate() {
            if a != "--connect" || !line.source.starts_with("deploy/k8s/") {
                continue;
            }
            let endpoint = line.argv.get(i + 1).map_or("", String::as_str);
            // Inside the cluster too, links leave the machine: TLS, with the pod's certificate.
            check(endpoint.starts_with("tls/"), format!("{}: --connect {endpoint} is not a TLS endpoint", line.source));
            for flag in ["--tls-ca", "--tls-cert", "--tls-key"] {
                let file = line.value_of(flag).unwrap_or("");
                check(
                    file.starts_with(&format!("{TLS_MOUNT}/")),
                    format!("{}: {flag} {file:?} is not in the certificate volume {TLS_MOUNT}", line.source),
                );
            }
            let host_port = endpoint.strip_prefix("tls/").and_then(|e| e.rsplit_once(':'));
            let found = host_port.is_some_and(|(host, port)| {
                host.strip_suffix(".dynav.svc.cluster.local").and_then(|svc| object(&all, "Service", svc)).is_some_and(
                    |s| {
                        s.doc["spec"]["ports"].as_sequence().is_some_and(|ps| {
                            ps.iter().any(|p| p["port"].as_u64().map(|n| n.to_string()).as_deref() == Some(port))
                        })
                    },
                )
            });
            check(found, format!("{}: --connect {endpoint} is no Service port of the namespace dynav", line.source));
        }
    }
    assert!(problems.is_empty(), "house rules broken:\n  {}", problems.join("\n  "));
}

#[test]
fn every_image_is_this_workspaces() {
    // The router too: `dynav-router` is built with this workspace's TLS fix, where eclipse/zenoh's
    // zenohd of the same version has the unpatched link (vendor/zenoh-link-tls/PATCHED.md).
    let dynav_image = format!("dynav:{}", env!("CARGO_PKG_VERSION"));
    let all = manifests();
    for m in workloads(&all) {
        for c in deploy::containers(deploy::pod_spec(&m.doc).expect("pod")) {
            let image = c["image"].as_str().unwrap_or("");
            assert_eq!(
                image,
                dynav_image,
                "{}: image {image:?} is not {dynav_image} (deploy/container/Containerfile)",
                m.label()
            );
        }
    }
    let zenohd = object(&all, "Deployment", "zenohd").expect("Deployment zenohd");
    let router = &deploy::pod_spec(&zenohd.doc).expect("pod")["containers"][0];
    assert_eq!(router["command"][0], "dynav-router", "the cluster's router");
}

#[test]
fn every_deployed_command_line_is_found_and_expanded() {
    let lines: Vec<CommandLine> =
        command_lines().into_iter().filter(|l| deploy::PROGRAMS.contains(&l.program())).collect();
    let from = |prefix: &str| lines.iter().filter(|l| l.source.starts_with(prefix)).collect::<Vec<_>>();
    let sources = || lines.iter().map(|l| l.source.as_str()).collect::<Vec<_>>();
    for file in [
        "deploy/k8s/policy-server.yaml",
        "deploy/k8s/rollout-workers.yaml",
        "deploy/systemd/dynav-sim.service",
        "deploy/systemd/dynav-bridge.service",
    ] {
        assert_eq!(from(file).len(), 1, "{file}: {:?}", sources());
    }
    // The learner's script runs one command, with and without --resume.
    let learner = from("deploy/k8s/learner.yaml");
    assert_eq!(learner.len(), 2, "{:?}", sources());
    assert_eq!(learner.iter().filter(|l| l.argv.iter().any(|a| a == "--resume")).count(), 1);
    assert!(learner.iter().all(|l| l.argv[..3] == ["dynav", "train", "learner"]), "{learner:?}");
    assert!(learner.iter().all(|l| l.value_of("--run-dir") == Some("/var/lib/dynav/runs/k8s")), "{learner:?}");

    // The workers' name and seed come from the downward API: the first pod's.
    let worker = from("deploy/k8s/rollout-workers.yaml")[0];
    assert_eq!(worker.value_of("--name"), Some("dynav-worker-0"), "{worker:?}");
    assert_eq!(worker.value_of("--seed"), Some("0"), "{worker:?}");
    for l in &lines {
        assert!(l.argv.iter().all(|a| !a.contains('$')), "{}: an unexpanded variable in {:?}", l.source, l.argv);
    }
}

#[test]
fn kubernetes_shell_and_systemd_expansion_follow_their_rules() {
    let env = BTreeMap::from([("POD_NAME".to_string(), "w-3".to_string()), ("EMPTY".to_string(), String::new())]);
    assert_eq!(deploy::expand_k8s("--name=$(POD_NAME)", &env), "--name=w-3");
    assert_eq!(deploy::expand_k8s("$(UNDEFINED) $$(POD_NAME) $$ $x $(", &env), "$(UNDEFINED) $(POD_NAME) $ $x $(");
    assert_eq!(deploy::expand_k8s("a$(EMPTY)b", &env), "ab");

    let vars = |name: &str| match name {
        "resume" => Some("--resume".to_string()),
        "empty" => Some(String::new()),
        "two" => Some("a b".to_string()),
        _ => None,
    };
    let words = |s: &str| deploy::shell_words(s, &vars);
    assert_eq!(
        words(r#"exec dynav --x "a b" 'c $d' e\ f $resume"#).expect("words"),
        ["exec", "dynav", "--x", "a b", "c $d", "e f", "--resume"]
    );
    assert_eq!(words("dynav $empty \"$empty\" ${two}x # comment").expect("words"), ["dynav", "", "a", "bx"]);
    for bad in ["dynav; rm", "dynav $undefined", "dynav \"$@\"", "dynav 'open", "dynav $(date)", "a && b"] {
        assert!(words(bad).is_err(), "{bad:?} was followed");
    }

    let unit = "[Service]\nEnvironment=HOST=10.0.0.1 \"MODE=client\"\nExecStart=-/usr/local/bin/dynav sim \\\n  --mode $MODE --connect tcp/${HOST}:7447\nExecSearchPath=/x\n";
    let lines = deploy::unit_command_lines("x.service", unit).expect("unit");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert_eq!(lines[0].program(), "dynav");
    assert_eq!(lines[0].argv[1..], ["sim", "--mode", "client", "--connect", "tcp/10.0.0.1:7447"]);
    assert_eq!(lines[0].value_of("--connect"), Some("tcp/10.0.0.1:7447"));
    assert!(deploy::unit_command_lines("y.service", "ExecStart=/usr/bin/dynav --name %i\n").is_err());
    assert!(deploy::unit_command_lines("z.service", "ExecStart=/usr/bin/dynav $NOT_SET\n").is_err());
}

#[test]
fn every_toml_file_parses_and_the_learner_takes_its_config() {
    let root = root();
    let mut files = deploy::files_under(&root, "deploy", &[".toml"]).expect("deploy/");
    files.extend(deploy::files_under(&root, "models", &[".toml"]).expect("models/"));
    let names: Vec<String> = files.iter().map(|p| deploy::relative(&root, p)).collect();
    for want in ["deploy/bridge/drone.toml", "models/dynav-default/train.toml", "models/dynav-default/sim.toml"] {
        assert!(names.iter().any(|n| n == want), "{want} not among {names:?}");
    }
    for (path, name) in files.iter().zip(&names) {
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{name}: {e}"));
        if let Err(e) = toml::from_str::<toml::Table>(&text) {
            panic!("{name} is not TOML: {e}");
        }
    }
    assert!(toml::from_str::<toml::Table>("[run\nname = 1\n").is_err(), "a broken TOML file is refused");

    // The learner's config in its ConfigMap is one the learner takes as it is.
    let all = manifests();
    let cm = object(&all, "ConfigMap", "dynav-learner-config").expect("ConfigMap dynav-learner-config");
    let text = cm.doc["data"]["train.toml"].as_str().expect("data train.toml");
    let cfg = dynav_learner::train::TrainConfig::from_toml(text).unwrap_or_else(|e| panic!("{}: {e}", cm.label()));
    assert_eq!(cfg.run.policy, "dynav-train");
    assert!(dynav_learner::train::TrainConfig::from_toml("[run]\npolicy = \"a/b\"\n").is_err());
    assert!(dynav_learner::train::TrainConfig::from_toml("[run]\npolcy = \"x\"\n").is_err());
}

/// The keys at which `a` and `b` differ, as `path: a vs b`.
fn differences(a: &Json, b: &Json, path: &str, out: &mut Vec<String>) {
    match (a, b) {
        (Json::Object(x), Json::Object(y)) => {
            for key in x.keys().chain(y.keys()).collect::<BTreeSet<_>>() {
                let null = Json::Null;
                differences(x.get(key).unwrap_or(&null), y.get(key).unwrap_or(&null), &format!("{path}/{key}"), out);
            }
        }
        _ if a != b => out.push(format!("{path}: {a} vs {b}")),
        _ => {}
    }
}

#[test]
fn every_json5_config_is_accepted_by_zenoh() {
    let root = root();
    let files = deploy::files_under(&root, "deploy", &[".json5"]).expect("deploy/");
    assert!(!files.is_empty());
    for f in &files {
        if let Err(e) = zenoh::Config::from_file(f) {
            panic!("{}: zenoh refuses it: {e}", deploy::relative(&root, f));
        }
    }
    let all = manifests();
    let cm = object(&all, "ConfigMap", "zenohd-config").expect("ConfigMap zenohd-config");
    let text = cm.doc["data"]["router.json5"].as_str().expect("data router.json5");
    let in_cluster =
        zenoh::Config::from_json5(text).unwrap_or_else(|e| panic!("{}: zenoh refuses it: {e}", cm.label()));
    let on_host = zenoh::Config::from_file(root.join("deploy/zenoh/router-tls.json5")).expect("router-tls.json5");

    // deploy/zenoh/router-tls.json5 but for where it listens (every address of the pod), the
    // certificate files (the pod's CSI volume) and the identities of its access control.
    let mut a = serde_json::to_value(&in_cluster).expect("config as JSON");
    let mut b = serde_json::to_value(&on_host).expect("config as JSON");
    assert_eq!(a["listen"]["endpoints"], serde_json::json!(["tls/0.0.0.0:7447"]), "{}", a["listen"]);
    let tls = &a["transport"]["link"]["tls"];
    for (key, file) in
        [("root_ca_certificate", "ca.crt"), ("listen_certificate", "tls.crt"), ("listen_private_key", "tls.key")]
    {
        assert_eq!(tls[key], format!("{TLS_MOUNT}/{file}"), "{key}");
    }
    let spec = AclSpec::from_file(&root.join("deploy/k8s/acl.toml")).expect("deploy/k8s/acl.toml");
    let mut made = zenoh::Config::default();
    made.insert_json5("access_control", &spec.to_json5().expect("a valid ACL")).expect("zenoh takes it");
    let made = serde_json::to_value(&made).expect("config as JSON")["access_control"].clone();
    assert_eq!(
        a["access_control"], made,
        "the ConfigMap's access_control is not what deploy/k8s/acl.toml makes; regenerate it with\n  \
         cargo run --release -p dynav-proto --example acl_json5 -- deploy/k8s/acl.toml"
    );
    for c in [&mut a, &mut b] {
        c["listen"]["endpoints"] = Json::Null;
        c["access_control"]["rules"] = Json::Null;
        c["access_control"]["subjects"] = Json::Null;
        c["access_control"]["policies"] = Json::Null;
        for key in ["root_ca_certificate", "listen_certificate", "listen_private_key"] {
            c["transport"]["link"]["tls"][key] = Json::Null;
        }
    }
    let mut diff = Vec::new();
    differences(&a, &b, "", &mut diff);
    assert!(
        diff.is_empty(),
        "the ConfigMap's router differs from deploy/zenoh/router-tls.json5 beyond its listen endpoint, \
         certificate files and ACL identities:\n  {}",
        diff.join("\n  ")
    );
    assert_eq!(a["mode"], "router");
    assert_eq!(a["scouting"]["multicast"]["enabled"], false);
    assert_eq!(a["scouting"]["gossip"]["enabled"], false);

    // The parser is strict: a misspelt key or a bad value is refused, not ignored.
    assert!(zenoh::Config::from_json5(r#"{ mode: "router", listn: { endpoints: [] } }"#).is_err());
    assert!(zenoh::Config::from_json5(r#"{ mode: "routr" }"#).is_err());
    assert!(zenoh::Config::from_json5(r#"{ mode: "router", listen: { endpoints: ["0.0.0.0:7447"] } }"#).is_err());
    assert!(zenoh::Config::from_json5(r#"{ mode: "router", scouting: { gossip: { enabled: "no" } } }"#).is_err());
}

/// The string constant `name` of services/policy/src/runtime.rs.
fn runtime_const(source: &str, name: &str) -> String {
    let line = source
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("const {name}:")) || l.contains(&format!(" const {name}:")))
        .unwrap_or_else(|| panic!("no const {name} in services/policy/src/runtime.rs"));
    line.split('"').nth(1).unwrap_or_else(|| panic!("const {name} is not a string: {line}")).to_string()
}

#[test]
fn the_containerfile_builds_what_the_manifests_run() {
    let root = root();
    let file = std::fs::read_to_string(root.join("deploy/container/Containerfile")).expect("Containerfile");
    let instructions: Vec<&str> =
        file.lines().map(str::trim).filter(|l| !l.starts_with('#') && !l.is_empty()).collect();
    let has = |s: &str| file.contains(s);

    // Stage 1: the Rust toolchain the workspace asks for, building both binaries from the lock file.
    let from: Vec<&str> = instructions.iter().filter_map(|l| l.strip_prefix("FROM ")).collect();
    assert_eq!(from, ["rust:1.95-bookworm AS build", "debian:bookworm-slim"], "the two stages");
    let workspace: toml::Table =
        toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml")).expect("TOML");
    let needed = workspace["workspace"]["package"]["rust-version"].as_str().expect("rust-version");
    let minor = |v: &str| v.split('.').nth(1).and_then(|m| m.parse::<u32>().ok()).expect("a 1.N version");
    assert!(minor("1.95") >= minor(needed), "rust:1.95 is older than the workspace's rust-version {needed}");
    assert!(has("cargo build --release --locked -p dynav -p dynav-cli"));

    // ONNX Runtime: the build dynav's own loader pins (services/policy/src/runtime.rs), checked
    // against the same SHA-256s, at the path ORT_DYLIB_PATH names.
    let runtime = std::fs::read_to_string(root.join("services/policy/src/runtime.rs")).expect("runtime.rs");
    for name in ["WHEEL_FILE", "WHEEL_SHA256", "LIB_SHA256", "WHEEL_PLATFORM", "WHEEL_PYTHON"] {
        let value = runtime_const(&runtime, name);
        assert!(has(&value), "the Containerfile lacks {name} = {value:?} of runtime.rs");
    }
    assert!(has(&format!("onnxruntime=={}", dynav_policy::runtime::ORT_VERSION)));
    let lib = dynav_policy::runtime::LIB_FILE;
    let ort_path = instructions
        .iter()
        .find_map(|l| l.split_whitespace().find_map(|w| w.strip_prefix("ORT_DYLIB_PATH=")))
        .expect("ENV ORT_DYLIB_PATH=...");
    assert!(ort_path.ends_with(&format!("/{lib}")), "ORT_DYLIB_PATH={ort_path} is not the pinned {lib}");
    assert!(has(&format!("onnxruntime/capi/{lib}")), "the library taken from the wheel");

    // Stage 2: the binaries, the model the policy server serves, the unprivileged user.
    assert!(has("/usr/local/bin/"));
    let server =
        command_lines().into_iter().find(|l| l.source.starts_with("deploy/k8s/policy-server.yaml")).expect("server");
    let model = server.value_of("--model").expect("--model");
    let copy = instructions
        .iter()
        .find(|l| l.starts_with("COPY ") && l.ends_with(model))
        .unwrap_or_else(|| panic!("the image does not hold {model}, which the policy server serves"));
    let source = copy.split_whitespace().nth(1).expect("COPY SRC DEST");
    assert!(root.join(source).is_file(), "COPY {source}: no such file in the build context");
    assert!(instructions.contains(&"USER 10001:10001"), "runs as 10001 (the manifests' runAsUser)");

    let ignore = std::fs::read_to_string(root.join(".dockerignore")).expect(".dockerignore");
    let ignored: BTreeSet<&str> = ignore.lines().map(str::trim).filter(|l| !l.starts_with('#')).collect();
    for dir in ["target", "runs", ".git"] {
        assert!(
            ignored.contains(dir) || ignored.contains(format!("{dir}/").as_str()),
            ".dockerignore does not exclude {dir}"
        );
    }
}

/// The cert-manager CSI volume of a workload's pods and the common name it asks for.
fn certificate_volume(m: &Manifest) -> (&Value, String) {
    let pod = deploy::pod_spec(&m.doc).expect("pod spec");
    let tls: Vec<&Value> = pod["volumes"]
        .as_sequence()
        .map_or(&[][..], Vec::as_slice)
        .iter()
        .filter(|v| v["csi"]["driver"] == "csi.cert-manager.io")
        .collect();
    assert_eq!(tls.len(), 1, "{}: not one cert-manager CSI volume: {tls:?}", m.label());
    let cn = tls[0]["csi"]["volumeAttributes"]["csi.cert-manager.io/common-name"].as_str().unwrap_or("").to_string();
    (tls[0], cn)
}

#[test]
fn every_pod_gets_a_certificate_of_its_identity_in_the_clusters_acl() {
    let all = manifests();
    let spec = AclSpec::from_file(&root().join("deploy/k8s/acl.toml")).expect("deploy/k8s/acl.toml");
    let mut names = BTreeMap::new();
    for m in workloads(&all) {
        let at = m.label();
        let (volume, cn) = certificate_volume(m);
        let attrs = &volume["csi"]["volumeAttributes"];
        assert_eq!(volume["csi"]["readOnly"], true, "{at}");
        assert_eq!(attrs["csi.cert-manager.io/issuer-name"], "dynav-ca", "{at}: the Issuer of deploy/README.md");
        assert_eq!(attrs["csi.cert-manager.io/issuer-kind"], "Issuer", "{at}");
        let usages = attrs["csi.cert-manager.io/key-usages"].as_str().unwrap_or("");
        assert!(usages.contains("client auth") && usages.contains("server auth"), "{at}: key usages {usages:?}");
        // The files belong to the group the containers run as, so that user 10001 reads its key.
        assert_eq!(attrs["csi.cert-manager.io/fs-group"], "10001", "{at}");
        let pod = deploy::pod_spec(&m.doc).expect("pod spec");
        for c in deploy::containers(pod) {
            let mounted = c["volumeMounts"]
                .as_sequence()
                .map_or(&[][..], Vec::as_slice)
                .iter()
                .any(|v| v["name"] == volume["name"] && v["mountPath"] == TLS_MOUNT && v["readOnly"] == true);
            assert!(
                mounted,
                "{at}: container {:?} does not mount {:?} read-only at {TLS_MOUNT}",
                c["name"], volume["name"]
            );
        }
        names.insert(m.name().to_string(), cn);
    }
    let cn = |workload: &str| names.get(workload).cloned().unwrap_or_else(|| panic!("no workload {workload}"));
    assert!(spec.policy_servers.contains(&cn("dynav-policy-server")), "the policy server's CN is no policy server");
    assert!(spec.learners.contains(&cn("dynav-learner")), "the learner's CN is no learner");
    assert!(spec.policy_servers.contains(&cn("dynav-learner")), "the learner serves dynav-train: a policy server too");

    // Workers: CN = pod name = --name, and every pod the autoscaler may start has its entry.
    assert_eq!(cn("dynav-worker"), "${POD_NAME}");
    let worker = command_lines()
        .into_iter()
        .find(|l| l.source.starts_with("deploy/k8s/rollout-workers.yaml"))
        .expect("the worker's command line");
    let name = worker.value_of("--name").expect("--name");
    assert!(name.starts_with("dynav-worker-"), "the worker's --name {name} is not its pod name");
    let hpa = object(&all, "HorizontalPodAutoscaler", "dynav-worker").expect("the workers' autoscaler");
    let max = hpa.doc["spec"]["maxReplicas"].as_u64().expect("maxReplicas");
    let start = object(&all, "StatefulSet", "dynav-worker").expect("StatefulSet").doc["spec"]["ordinals"]["start"]
        .as_u64()
        .unwrap_or(0);
    for n in start..start + max {
        let pod = format!("dynav-worker-{n}");
        assert!(spec.workers.contains(&pod), "deploy/k8s/acl.toml lacks worker {pod} (maxReplicas {max})");
    }

    // The router's certificate names the host every client connects to.
    let (router, _) = certificate_volume(object(&all, "Deployment", "zenohd").expect("zenohd"));
    let dns = router["csi"]["volumeAttributes"]["csi.cert-manager.io/dns-names"].as_str().unwrap_or("");
    for line in command_lines().iter().filter(|l| l.source.starts_with("deploy/k8s/")) {
        if let Some(endpoint) = line.value_of("--connect") {
            let host = endpoint.strip_prefix("tls/").and_then(|e| e.rsplit_once(':')).map_or("", |(h, _)| h);
            assert!(
                dns.split(',').any(|d| d.trim() == host),
                "{}: connects to {host}, not in the router's certificate ({dns})",
                line.source
            );
        }
    }
}

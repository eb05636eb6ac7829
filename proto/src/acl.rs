//! Access control for dynav's key space: who may publish, query and serve what, by the common
//! name (CN) of the certificate each process shows on its mutually authenticated TLS link.
//!
//! An [`AclSpec`] names the identities of each role (a TOML file, e.g.
//! `deploy/zenoh/acl.toml`); [`AclSpec::access_control`] turns it into Zenoh's own
//! `access_control` config (enabled, `default_permission: "deny"`, rules, subjects by
//! `cert_common_names`, policies), which is enforced by the process that listens: a zenohd
//! router (paste [`AclSpec::to_json5`] into its config, as `deploy/zenoh/router-tls.json5` does)
//! or a dynav service started with `--acl FILE`. Zenoh checks every message that arrives on a
//! link (ingress) and every message it sends on one (egress); what the listening process does
//! itself is not checked.
//!
//! | role | may send | may ask |
//! |---|---|---|
//! | every identity named | subscriptions on `dynav/**`; receives every put on it | |
//! | `drones[].bridge` (agent X) | puts on `dynav/agent/X/**` | `act`, `info` of any policy |
//! | `simulators` | puts on `dynav/agent/**` except the drones' agents | `act`, `info` |
//! | `policy_servers` | queryables and replies on `dynav/policy/*/{act,info}`, puts on `dynav/policy/*/{status,exchange}` | |
//! | `learners` | puts on `dynav/policy/*/update` and `dynav/train/stats` | `act`, `info` |
//! | `workers` (CN = worker name W) | puts on `dynav/train/rollout/W` | `act`, `info` |
//! | `policy_clients` | | `act`, `info` |
//! | `observers` (recorders, dashboards) | | |
//!
//! Anything else is denied: an identity not named (a certificate of the right CA with another CN),
//! a link without a certificate (plain TCP into a process with an ACL), a bridge publishing
//! another drone's keys, a policy update from anyone but a learner. A CN may have several roles
//! (a learner that also serves its policy is in `learners` and `policy_servers`), except that a
//! simulator cannot also be a drone's bridge (the simulators' deny on the drones' agents would
//! apply to it). Zenoh logs each decision at trace level under the target
//! `zenoh::net::routing::interceptor::access_control` ("... is unauthorized to Put (ingress) on
//! dynav/policy/p/update"), and at info level a link whose identity matches no subject.

use crate::keys::{self, KeyError, PolicyTopic, ROOT};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors of an access-control spec.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AclError {
    /// The ACL file cannot be read.
    #[error("cannot read the ACL file {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The ACL file is not valid TOML for an [`AclSpec`].
    #[error("the ACL file {} is not a valid dynav ACL: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the TOML parser said (with the line).
        message: String,
    },
    /// A certificate common name is empty or holds control characters.
    #[error("{role}: certificate common name {name:?} is empty or holds control characters")]
    Name {
        /// Where it was given.
        role: String,
        /// The name.
        name: String,
    },
    /// An agent id or worker name cannot be a key chunk.
    #[error("{role}: {source}")]
    Key {
        /// Where it was given.
        role: String,
        /// Why.
        #[source]
        source: KeyError,
    },
    /// Two drones with the same agent id.
    #[error("agent {0:?} is listed as a drone twice")]
    DuplicateDrone(String),
    /// One CN is the bridge of two drones, or both a simulator and a bridge.
    #[error("{name:?} is both {first} and {second}: give each its own certificate")]
    Conflict {
        /// The CN.
        name: String,
        /// Its first role.
        first: String,
        /// Its other role.
        second: String,
    },
    /// A role without identities.
    #[error("{0} lists no certificate common name")]
    EmptyRole(String),
    /// Nobody is named at all: every message would be denied.
    #[error("the ACL names no identity: every message would be denied")]
    Empty,
}

/// The identities of each role, by certificate common name. Deserialised from TOML:
///
/// ```toml
/// policy_servers = ["policy-server"]
/// learners = ["learner"]
/// workers = ["worker-0", "worker-1"]   # each may publish dynav/train/rollout/{its CN}
/// simulators = ["sim-0"]
/// policy_clients = ["eval"]
/// observers = ["recorder"]
///
/// [[drones]]
/// agent = 1                            # dynav/agent/1/** is bridge-1's alone
/// bridge = ["bridge-1"]
/// ```
///
/// Every key is optional; unknown keys are errors.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AclSpec {
    /// Policy servers: answer `act` and `info`, publish `status` and `exchange`.
    pub policy_servers: Vec<String>,
    /// Learners: the only publishers of policy updates and training stats.
    pub learners: Vec<String>,
    /// Rollout workers: each publishes `dynav/train/rollout/{CN}` (its CN is its worker name).
    pub workers: Vec<String>,
    /// Simulators: publish the keys of any agent that is not one of the `drones`.
    pub simulators: Vec<String>,
    /// Other clients that may query policies (evaluation, benchmarks, replay `--against`).
    pub policy_clients: Vec<String>,
    /// Read-only identities (recorders, dashboards).
    pub observers: Vec<String>,
    /// Real drones: the keys of each agent are its bridge's alone.
    pub drones: Vec<DroneAcl>,
}

/// One drone: its agent id and the CN(s) of its bridge.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DroneAcl {
    /// The agent id (the bridge's `agent_id`), a number or a key chunk.
    #[serde(deserialize_with = "agent_id")]
    pub agent: String,
    /// The CN(s) of its bridge's certificate (more than one while a certificate is rotated).
    pub bridge: Vec<String>,
}

fn agent_id<'de, D: serde::Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Id {
        Number(u64),
        Text(String),
    }
    Ok(match Id::deserialize(d)? {
        Id::Number(n) => n.to_string(),
        Id::Text(s) => s,
    })
}

/// Zenoh ACL message kinds, as its config names them.
const PUT: &str = "put";
const QUERY: &str = "query";
const REPLY: &str = "reply";
const DECLARE_SUBSCRIBER: &str = "declare_subscriber";
const DECLARE_QUERYABLE: &str = "declare_queryable";

fn rule(id: &str, flow: &str, messages: &[&str], key_exprs: &[String], permission: &str) -> Value {
    json!({ "id": id, "flows": [flow], "messages": messages, "key_exprs": key_exprs, "permission": permission })
}

impl AclSpec {
    /// Reads an ACL file (TOML).
    ///
    /// # Errors
    /// [`AclError::Read`] or [`AclError::Parse`], naming the file; the spec is not validated
    /// here ([`AclSpec::access_control`] does).
    pub fn from_file(path: &Path) -> Result<Self, AclError> {
        let text = std::fs::read_to_string(path).map_err(|source| AclError::Read { path: path.into(), source })?;
        toml::from_str(&text).map_err(|e| AclError::Parse { path: path.into(), message: e.to_string() })
    }

    /// Zenoh's `access_control` section for this spec (the value of the `access_control` key of
    /// a Zenoh config), denying everything it does not allow.
    ///
    /// # Errors
    /// An [`AclError`] for an invalid name or id, a conflict of roles, or a spec that names
    /// nobody.
    pub fn access_control(&self) -> Result<Value, AclError> {
        self.validate()?;
        let all = format!("{ROOT}/**");
        let policy_queries = vec![keys::every_policy(PolicyTopic::Act), keys::every_policy(PolicyTopic::Info)];
        let mut rules = vec![
            rule("subscribe", "ingress", &[DECLARE_SUBSCRIBER], std::slice::from_ref(&all), "allow"),
            rule(
                "receive",
                "egress",
                &[PUT, DECLARE_SUBSCRIBER, DECLARE_QUERYABLE],
                std::slice::from_ref(&all),
                "allow",
            ),
            rule("query-policies", "ingress", &[QUERY], &policy_queries, "allow"),
            rule("receive-policy-replies", "egress", &[REPLY], &policy_queries, "allow"),
            rule("serve-policies", "ingress", &[DECLARE_QUERYABLE, REPLY], &policy_queries, "allow"),
            rule("receive-policy-queries", "egress", &[QUERY], &policy_queries, "allow"),
            rule(
                "publish-policy-status",
                "ingress",
                &[PUT],
                &[keys::every_policy(PolicyTopic::Status), keys::every_policy(PolicyTopic::Exchange)],
                "allow",
            ),
            rule(
                "publish-policy-updates",
                "ingress",
                &[PUT],
                &[keys::every_policy(PolicyTopic::Update), keys::TRAIN_STATS.to_string()],
                "allow",
            ),
            rule("publish-any-agent", "ingress", &[PUT], &[keys::ALL_AGENTS.to_string()], "allow"),
        ];
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        let mut readers = Vec::new();
        let mut queriers = Vec::new();
        let mut subject = |id: String, names: &[String], subjects: &mut Vec<Value>| {
            if !names.is_empty() {
                subjects.push(json!({ "id": id, "cert_common_names": names }));
                readers.push(id);
            }
        };

        subject("policy-servers".into(), &self.policy_servers, &mut subjects);
        if !self.policy_servers.is_empty() {
            policies.push(json!({
                "id": "serve",
                "subjects": ["policy-servers"],
                "rules": ["serve-policies", "receive-policy-queries", "publish-policy-status"],
            }));
        }
        subject("learners".into(), &self.learners, &mut subjects);
        if !self.learners.is_empty() {
            policies.push(json!({ "id": "learn", "subjects": ["learners"], "rules": ["publish-policy-updates"] }));
            queriers.push("learners".to_string());
        }
        for w in &self.workers {
            let id = format!("worker-{w}");
            rules.push(rule(
                &format!("publish-rollout-{w}"),
                "ingress",
                &[PUT],
                &[keys::train_rollout(w).map_err(|source| AclError::Key { role: "workers".into(), source })?],
                "allow",
            ));
            subject(id.clone(), std::slice::from_ref(w), &mut subjects);
            policies.push(json!({ "id": id, "subjects": [id], "rules": [format!("publish-rollout-{w}")] }));
            queriers.push(id);
        }
        subject("simulators".into(), &self.simulators, &mut subjects);
        if !self.simulators.is_empty() {
            let mut sim_rules = vec!["publish-any-agent".to_string()];
            if !self.drones.is_empty() {
                let drone_keys = self
                    .drones
                    .iter()
                    .map(|d| keys::agent_all(&d.agent))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|source| AclError::Key { role: "drones".into(), source })?;
                rules.push(rule("no-drone-agents", "ingress", &[PUT], &drone_keys, "deny"));
                sim_rules.push("no-drone-agents".into());
            }
            policies.push(json!({ "id": "simulate", "subjects": ["simulators"], "rules": sim_rules }));
            queriers.push("simulators".into());
        }
        for d in &self.drones {
            let id = format!("bridge-{}", d.agent);
            let own = keys::agent_all(&d.agent).map_err(|source| AclError::Key { role: "drones".into(), source })?;
            rules.push(rule(&format!("publish-agent-{}", d.agent), "ingress", &[PUT], &[own], "allow"));
            subject(id.clone(), &d.bridge, &mut subjects);
            policies.push(json!({ "id": id, "subjects": [id], "rules": [format!("publish-agent-{}", d.agent)] }));
            queriers.push(id);
        }
        subject("policy-clients".into(), &self.policy_clients, &mut subjects);
        if !self.policy_clients.is_empty() {
            queriers.push("policy-clients".into());
        }
        subject("observers".into(), &self.observers, &mut subjects);

        if !queriers.is_empty() {
            policies.push(json!({
                "id": "query",
                "subjects": queriers,
                "rules": ["query-policies", "receive-policy-replies"],
            }));
        }
        policies.insert(0, json!({ "id": "read", "subjects": readers, "rules": ["subscribe", "receive"] }));
        // Only the rules some policy uses.
        let used: std::collections::BTreeSet<String> = policies
            .iter()
            .flat_map(|p| p["rules"].as_array().into_iter().flatten().filter_map(|r| r.as_str().map(str::to_string)))
            .collect();
        rules.retain(|r| r["id"].as_str().is_some_and(|id| used.contains(id)));
        Ok(json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }))
    }

    /// [`AclSpec::access_control`] as JSON5 text (JSON is JSON5; one rule, subject or policy a
    /// line), for a zenohd config's `access_control:` or
    /// `zenoh::Config::insert_json5("access_control", ..)`.
    ///
    /// # Errors
    /// As [`AclSpec::access_control`].
    pub fn to_json5(&self) -> Result<String, AclError> {
        let acl = self.access_control()?;
        let mut out = String::from("{\n");
        out.push_str(&format!("  \"enabled\": {},\n", acl["enabled"]));
        out.push_str(&format!("  \"default_permission\": {},\n", acl["default_permission"]));
        // One rule, subject or policy per line.
        for key in ["rules", "subjects", "policies"] {
            out.push_str(&format!("  \"{key}\": [\n"));
            for item in acl[key].as_array().into_iter().flatten() {
                out.push_str(&format!("    {item},\n"));
            }
            out.push_str("  ],\n");
        }
        out.push('}');
        Ok(out)
    }

    /// Every CN named, with the roles it has.
    pub fn identities(&self) -> BTreeMap<String, Vec<String>> {
        let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let roles: [(&str, &Vec<String>); 6] = [
            ("policy_servers", &self.policy_servers),
            ("learners", &self.learners),
            ("workers", &self.workers),
            ("simulators", &self.simulators),
            ("policy_clients", &self.policy_clients),
            ("observers", &self.observers),
        ];
        for (role, names) in roles {
            for n in names {
                out.entry(n.clone()).or_default().push(role.to_string());
            }
        }
        for d in &self.drones {
            for n in &d.bridge {
                out.entry(n.clone()).or_default().push(format!("the bridge of agent {}", d.agent));
            }
        }
        out
    }

    fn validate(&self) -> Result<(), AclError> {
        let check = |role: &str, names: &[String]| -> Result<(), AclError> {
            for n in names {
                if n.trim().is_empty() || n.chars().any(char::is_control) {
                    return Err(AclError::Name { role: role.into(), name: n.clone() });
                }
            }
            Ok(())
        };
        check("policy_servers", &self.policy_servers)?;
        check("learners", &self.learners)?;
        check("workers", &self.workers)?;
        check("simulators", &self.simulators)?;
        check("policy_clients", &self.policy_clients)?;
        check("observers", &self.observers)?;
        for w in &self.workers {
            keys::validate_chunk("worker name", w)
                .map_err(|source| AclError::Key { role: "workers".into(), source })?;
        }
        let mut agents = std::collections::BTreeSet::new();
        for d in &self.drones {
            let role = format!("drones (agent {:?})", d.agent);
            keys::validate_chunk("agent id", &d.agent)
                .map_err(|source| AclError::Key { role: role.clone(), source })?;
            if !agents.insert(d.agent.clone()) {
                return Err(AclError::DuplicateDrone(d.agent.clone()));
            }
            if d.bridge.is_empty() {
                return Err(AclError::EmptyRole(format!("the bridge of agent {}", d.agent)));
            }
            check(&role, &d.bridge)?;
        }
        for (name, roles) in self.identities() {
            let bridges: Vec<&String> = roles.iter().filter(|r| r.starts_with("the bridge of")).collect();
            if bridges.len() > 1 {
                return Err(AclError::Conflict { name, first: bridges[0].clone(), second: bridges[1].clone() });
            }
            if let (Some(b), true) = (bridges.first(), roles.iter().any(|r| r == "simulators")) {
                return Err(AclError::Conflict { name, first: "simulators".into(), second: (*b).clone() });
            }
        }
        if self.identities().is_empty() {
            return Err(AclError::Empty);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> AclSpec {
        toml::from_str(
            r#"
            policy_servers = ["policy-server"]
            learners = ["learner"]
            workers = ["worker-0"]
            simulators = ["sim-0"]
            policy_clients = ["eval"]
            observers = ["recorder"]
            [[drones]]
            agent = 1
            bridge = ["bridge-1"]
            [[drones]]
            agent = "drone2"
            bridge = ["bridge-2", "bridge-2b"]
            "#,
        )
        .expect("example spec")
    }

    /// The rules of one subject id, by policy.
    fn rules_of(acl: &Value, subject: &str) -> Vec<Value> {
        let rules: BTreeMap<&str, &Value> =
            acl["rules"].as_array().expect("rules").iter().map(|r| (r["id"].as_str().expect("id"), r)).collect();
        acl["policies"]
            .as_array()
            .expect("policies")
            .iter()
            .filter(|p| p["subjects"].as_array().expect("subjects").iter().any(|s| s == subject))
            .flat_map(|p| {
                p["rules"].as_array().expect("rules").iter().map(|r| (*rules[r.as_str().expect("rule id")]).clone())
            })
            .collect()
    }

    /// Whether `subject` has an allow (and no deny) rule for `message` in `flow` whose key
    /// expressions name `key` exactly or by `/**` / `/*/` patterns (a small matcher: enough for
    /// the patterns this module writes).
    fn allowed(acl: &Value, subject: &str, flow: &str, message: &str, key: &str) -> bool {
        let matches = |pattern: &str| {
            let (p, k): (Vec<&str>, Vec<&str>) = (pattern.split('/').collect(), key.split('/').collect());
            if p.last() == Some(&"**") {
                return k.len() >= p.len() && p[..p.len() - 1].iter().zip(&k).all(|(a, b)| a == b || *a == "*");
            }
            p.len() == k.len() && p.iter().zip(&k).all(|(a, b)| a == b || *a == "*")
        };
        let hits = |permission: &str| {
            rules_of(acl, subject).iter().any(|r| {
                r["permission"] == permission
                    && r["flows"].as_array().expect("flows").iter().any(|f| f == flow)
                    && r["messages"].as_array().expect("messages").iter().any(|m| m == message)
                    && r["key_exprs"].as_array().expect("keys").iter().any(|k| matches(k.as_str().expect("key")))
            })
        };
        hits("allow") && !hits("deny")
    }

    #[test]
    fn each_role_gets_exactly_its_keys() {
        let acl = example().access_control().expect("acl");
        assert_eq!(acl["enabled"], true);
        assert_eq!(acl["default_permission"], "deny");
        let put = |s: &str, k: &str| allowed(&acl, s, "ingress", "put", k);
        let query = |s: &str, k: &str| allowed(&acl, s, "ingress", "query", k);

        // Only drone 1's bridge publishes drone 1's keys.
        assert!(put("bridge-1", "dynav/agent/1/status"));
        assert!(!put("bridge-1", "dynav/agent/drone2/status"));
        assert!(put("bridge-drone2", "dynav/agent/drone2/obs_map"));
        assert!(!put("bridge-drone2", "dynav/agent/1/odom"));
        // Simulators publish any other agent, never a drone's.
        assert!(put("simulators", "dynav/agent/7/points"));
        assert!(!put("simulators", "dynav/agent/1/odom"));
        assert!(!put("simulators", "dynav/agent/drone2/goal"));
        // Only learners publish updates and training stats.
        assert!(put("learners", "dynav/policy/p/update"));
        assert!(put("learners", "dynav/train/stats"));
        for s in ["policy-servers", "simulators", "bridge-1", "worker-worker-0", "policy-clients", "observers"] {
            assert!(!put(s, "dynav/policy/p/update"), "{s} may publish an update");
            assert!(allowed(&acl, s, "egress", "put", "dynav/policy/p/update"), "{s} cannot receive updates");
            assert!(allowed(&acl, s, "ingress", "declare_subscriber", "dynav/agent/*/status"), "{s} cannot subscribe");
        }
        // A worker publishes its own rollouts only.
        assert!(put("worker-worker-0", "dynav/train/rollout/worker-0"));
        assert!(!put("worker-worker-0", "dynav/train/rollout/worker-1"));
        // Policy queries: clients, sims, bridges, workers and learners; not observers or servers.
        for s in ["policy-clients", "simulators", "bridge-1", "bridge-drone2", "worker-worker-0", "learners"] {
            assert!(query(s, "dynav/policy/p/act"), "{s} cannot query act");
            assert!(query(s, "dynav/policy/p/info"), "{s} cannot query info");
            assert!(allowed(&acl, s, "egress", "reply", "dynav/policy/p/act"), "{s} gets no replies");
        }
        assert!(!query("observers", "dynav/policy/p/act"));
        assert!(!query("policy-servers", "dynav/policy/p/act"));
        // Servers answer and report.
        assert!(allowed(&acl, "policy-servers", "ingress", "declare_queryable", "dynav/policy/*/act"));
        assert!(allowed(&acl, "policy-servers", "egress", "query", "dynav/policy/p/act"));
        assert!(allowed(&acl, "policy-servers", "ingress", "reply", "dynav/policy/p/act"));
        assert!(put("policy-servers", "dynav/policy/p/status"));
        assert!(!allowed(&acl, "bridge-1", "ingress", "declare_queryable", "dynav/policy/p/act"));
        // Observers only read.
        assert!(!put("observers", "dynav/agent/7/points"));
        // Nothing outside dynav's key space.
        assert!(!allowed(&acl, "learners", "egress", "put", "other/key"));

        let subjects = acl["subjects"].as_array().expect("subjects");
        let drone2 = subjects.iter().find(|s| s["id"] == "bridge-drone2").expect("drone2's subject");
        assert_eq!(drone2["cert_common_names"], json!(["bridge-2", "bridge-2b"]));
    }

    #[test]
    fn unused_roles_leave_no_subject_or_rule() {
        let spec = AclSpec { learners: vec!["learner".into()], ..AclSpec::default() };
        let acl = spec.access_control().expect("acl");
        let ids = |k: &str| -> Vec<String> {
            acl[k].as_array().expect(k).iter().map(|v| v["id"].as_str().expect("id").to_string()).collect()
        };
        assert_eq!(ids("subjects"), vec!["learners"]);
        assert_eq!(ids("policies"), vec!["read", "learn", "query"]);
        let mut rules = ids("rules");
        rules.sort();
        assert_eq!(
            rules,
            vec!["publish-policy-updates", "query-policies", "receive", "receive-policy-replies", "subscribe"]
        );
    }

    #[test]
    fn bad_specs_are_refused_with_the_reason() {
        let err = |spec: AclSpec| spec.access_control().expect_err("refused").to_string();
        assert_eq!(err(AclSpec::default()), "the ACL names no identity: every message would be denied");
        assert!(err(AclSpec { learners: vec![" ".into()], ..Default::default() }).starts_with("learners: certificate"));
        let drone = |agent: &str, bridge: &[&str]| DroneAcl {
            agent: agent.into(),
            bridge: bridge.iter().map(|s| s.to_string()).collect(),
        };
        let e = err(AclSpec { drones: vec![drone("1", &["b"]), drone("1", &["c"])], ..Default::default() });
        assert_eq!(e, "agent \"1\" is listed as a drone twice");
        let e = err(AclSpec { drones: vec![drone("1", &["b"]), drone("2", &["b"])], ..Default::default() });
        assert!(e.contains("\"b\" is both the bridge of agent 1 and the bridge of agent 2"), "{e}");
        let e = err(AclSpec { simulators: vec!["b".into()], drones: vec![drone("1", &["b"])], ..Default::default() });
        assert!(e.contains("\"b\" is both simulators and the bridge of agent 1"), "{e}");
        let e = err(AclSpec { drones: vec![drone("a/b", &["b"])], ..Default::default() });
        assert!(e.contains("agent id \"a/b\" contains '/'"), "{e}");
        let e = err(AclSpec { workers: vec!["w*".into()], ..Default::default() });
        assert!(e.starts_with("workers: worker name \"w*\" contains '*'"), "{e}");
        assert!(err(AclSpec { drones: vec![drone("1", &[])], ..Default::default() }).contains("lists no"));
    }

    #[test]
    fn acl_files_name_the_file_in_their_errors() {
        let dir = std::env::temp_dir().join(format!("dynav-acl-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let missing = dir.join("missing.toml");
        let e = AclSpec::from_file(&missing).expect_err("missing").to_string();
        assert!(e.contains("missing.toml"), "{e}");
        let typo = dir.join("typo.toml");
        std::fs::write(&typo, "learnerz = [\"learner\"]\n").expect("write");
        let e = AclSpec::from_file(&typo).expect_err("unknown key").to_string();
        assert!(e.contains("typo.toml") && e.contains("learnerz"), "{e}");
        let good = dir.join("good.toml");
        std::fs::write(&good, "learners = [\"learner\"]\n[[drones]]\nagent = 3\nbridge = [\"bridge-3\"]\n")
            .expect("write");
        let spec = AclSpec::from_file(&good).expect("good");
        assert_eq!(spec.drones, vec![DroneAcl { agent: "3".into(), bridge: vec!["bridge-3".into()] }]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_json5_text_is_the_section() {
        let spec = example();
        let text = spec.to_json5().expect("json5");
        let back: Value =
            serde_json::from_str(&text.replace(",\n  ]", "\n  ]").replace("],\n}", "]\n}")).expect("JSON");
        assert_eq!(back, spec.access_control().expect("acl"));
        assert!(text.lines().any(|l| l.trim_start().starts_with("{\"cert_common_names\":[\"bridge-1\"]")), "{text}");
    }

    #[cfg(feature = "zenoh")]
    #[test]
    fn zenoh_accepts_the_section() {
        use zenoh::Wait;
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &example().to_json5().expect("json5"))
            .expect("zenoh accepts the section");
        config.insert_json5("mode", "\"peer\"").expect("mode");
        config.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").expect("listen");
        config.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
        // Opening builds zenoh's policy enforcer from the section; it refuses an inconsistent one
        // (a policy naming a rule or subject that does not exist, a repeated id).
        let session = zenoh::open(config).wait().expect("zenoh takes the ACL");
        session.close().wait().expect("close");
        let mut broken = example().access_control().expect("acl");
        broken["policies"][0]["rules"] = json!(["no-such-rule"]);
        let mut config = zenoh::Config::default();
        config.insert_json5("access_control", &broken.to_string()).expect("parses");
        config.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").expect("listen");
        config.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
        assert!(zenoh::open(config).wait().is_err(), "zenoh opened with a policy naming a missing rule");
    }
}

//! Test certificates made with the `openssl` command line: a CA, and leaf certificates signed by
//! it whose common name (CN) is the identity a test wants (the ACL's subjects), each usable for
//! both ends of a mutually authenticated TLS link (serverAuth + clientAuth, subjectAltName
//! `IP:127.0.0.1`, `DNS:localhost`). ECDSA P-256 keys, valid for two days; everything lives in a
//! [`TempDir`] removed on drop.

use crate::TempDir;
use dynav_proto::bus::TlsConfig;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The `openssl` binary (`$DYNAV_OPENSSL`, else `openssl` on the `PATH`).
fn openssl() -> String {
    std::env::var("DYNAV_OPENSSL").unwrap_or_else(|_| "openssl".into())
}

/// `openssl req` arguments for a new P-256 key, unencrypted (every CA and leaf here).
const NEW_EC_KEY: [&str; 5] = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"];

fn run(args: &[&str], dir: &Path) {
    let out = Command::new(openssl())
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} (install openssl): {e}", openssl()));
    assert!(
        out.status.success(),
        "openssl {}: {}\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The CA's request config; `{name}` is replaced by the CA's name, so that two CAs differ.
const CA_CONFIG: &str = "[req]\ndistinguished_name = dn\nprompt = no\n[dn]\nCN = dynav test CA {name}\n\
[v3_ca]\nbasicConstraints = critical,CA:TRUE\nkeyUsage = critical,keyCertSign,cRLSign\n\
subjectKeyIdentifier = hash\n";

const LEAF_EXTENSIONS: &str = "[v3_leaf]\nbasicConstraints = critical,CA:FALSE\n\
keyUsage = critical,digitalSignature\nextendedKeyUsage = serverAuth,clientAuth\n\
subjectAltName = IP:127.0.0.1,DNS:localhost\nsubjectKeyIdentifier = hash\nauthorityKeyIdentifier = keyid\n";

/// A certificate authority in a scratch directory.
#[derive(Debug)]
pub struct TestCa {
    dir: TempDir,
    name: String,
}

impl TestCa {
    /// A new CA (its files are `<name>-ca.pem` and `<name>-ca.key`).
    ///
    /// # Panics
    /// If openssl fails.
    pub fn new(name: &str) -> Self {
        let dir = TempDir::new(&format!("dynav-pki-{name}"));
        std::fs::write(dir.path().join("ca.cnf"), CA_CONFIG.replace("{name}", name)).expect("write ca.cnf");
        std::fs::write(dir.path().join("leaf.cnf"), LEAF_EXTENSIONS).expect("write leaf.cnf");
        let (pem, key) = (format!("{name}-ca.pem"), format!("{name}-ca.key"));
        run(
            &[
                &["req", "-x509"][..],
                &NEW_EC_KEY,
                &["-keyout", &key, "-out", &pem, "-days", "2", "-config", "ca.cnf", "-extensions", "v3_ca"],
            ]
            .concat(),
            dir.path(),
        );
        Self { dir, name: name.into() }
    }

    /// The CA certificate (PEM).
    pub fn certificate(&self) -> PathBuf {
        self.dir.path().join(format!("{}-ca.pem", self.name))
    }

    /// A leaf certificate with common name `cn`, signed by this CA, and its key; returns the TLS
    /// settings of a process with that identity that trusts this CA.
    ///
    /// # Panics
    /// If openssl fails.
    pub fn leaf(&self, cn: &str) -> TlsConfig {
        self.leaf_with_names(cn, &[])
    }

    /// [`Self::leaf`] whose certificate also names `names` (subjectAltName entries such as
    /// `IP:10.0.0.1` or `DNS:router.local`) besides `127.0.0.1` and `localhost`: a listener that
    /// clients reach at another address.
    ///
    /// # Panics
    /// If openssl fails.
    pub fn leaf_with_names(&self, cn: &str, names: &[&str]) -> TlsConfig {
        let d = self.dir.path();
        let extensions = if names.is_empty() {
            "leaf.cnf".to_string()
        } else {
            let file = format!("leaf-{cn}.cnf");
            let sans = LEAF_EXTENSIONS.replace(
                "subjectAltName = IP:127.0.0.1,DNS:localhost",
                &format!("subjectAltName = IP:127.0.0.1,DNS:localhost,{}", names.join(",")),
            );
            std::fs::write(d.join(&file), sans).expect("write the leaf's extensions");
            file
        };
        let (key, csr, pem) = (format!("{cn}.key"), format!("{cn}.csr"), format!("{cn}.pem"));
        run(
            &[&["req", "-new"][..], &NEW_EC_KEY, &["-keyout", &key, "-out", &csr, "-subj", &format!("/CN={cn}")]]
                .concat(),
            d,
        );
        let ca_key = format!("{}-ca.key", self.name);
        let ca_pem = format!("{}-ca.pem", self.name);
        run(
            &[
                "x509",
                "-req",
                "-in",
                &csr,
                "-CA",
                &ca_pem,
                "-CAkey",
                &ca_key,
                "-CAcreateserial",
                "-days",
                "2",
                "-out",
                &pem,
                "-extfile",
                &extensions,
                "-extensions",
                "v3_leaf",
            ],
            d,
        );
        TlsConfig::new(self.certificate(), d.join(pem), d.join(key))
    }

    /// The bus settings of a Zenoh client with identity `cn` that connects to `endpoint` (a
    /// `tls/` router or listener trusting this CA).
    ///
    /// # Panics
    /// If openssl fails.
    pub fn client(&self, endpoint: &str, cn: &str) -> dynav_proto::bus::BusConfig {
        dynav_proto::bus::BusConfig {
            mode: "client".into(),
            connect: vec![endpoint.into()],
            tls: Some(self.leaf(cn)),
            ..dynav_proto::bus::BusConfig::peer(vec![], vec![])
        }
    }

    /// The scratch directory (for other files a test wants next to the certificates).
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leaves_carry_their_common_name_and_verify_against_the_ca() {
        let ca = TestCa::new("unit");
        let leaf = ca.leaf("bridge-7");
        leaf.check_files().expect("PEM files");
        let out = Command::new(openssl())
            .args(["verify", "-CAfile"])
            .arg(&leaf.ca)
            .arg(&leaf.cert)
            .output()
            .expect("openssl verify");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let out =
            Command::new(openssl()).args(["x509", "-noout", "-subject", "-in"]).arg(&leaf.cert).output().expect("x509");
        let subject = String::from_utf8_lossy(&out.stdout);
        assert!(subject.contains("CN = bridge-7") || subject.contains("CN=bridge-7"), "{subject}");
        // Another CA does not vouch for it.
        let other = TestCa::new("other");
        let out = Command::new(openssl())
            .args(["verify", "-CAfile"])
            .arg(other.certificate())
            .arg(&leaf.cert)
            .output()
            .expect("verify");
        assert!(!out.status.success());
    }
}

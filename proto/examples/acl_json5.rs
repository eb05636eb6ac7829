//! Prints Zenoh's `access_control` section (JSON5) for a dynav ACL file, to paste into a zenohd
//! config: `cargo run --release -p dynav-proto --example acl_json5 -- deploy/zenoh/acl.toml`.

use dynav_proto::acl::AclSpec;
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(file) = std::env::args_os().nth(1) else {
        eprintln!("usage: acl_json5 ACL.toml");
        return ExitCode::from(2);
    };
    match AclSpec::from_file(file.as_ref()).and_then(|spec| spec.to_json5()) {
        Ok(text) => {
            println!("{text}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("acl_json5: {e}");
            ExitCode::FAILURE
        }
    }
}

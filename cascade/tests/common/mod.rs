//! Helpers of the tests that run the `cascade` binary.

#![allow(dead_code)] // each test binary uses its own part

pub mod autopilot;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root (configs are named relative to it).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The `cascade` binary, run from the repository root.
pub fn cascade() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cascade"));
    c.current_dir(root());
    c
}

/// Asserts the run succeeded, showing its output when it did not.
pub fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A fresh, empty folder `cascade-<suite>-<pid>-<name>` in the temp dir.
pub fn tmp(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cascade-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `summary.json` of an output folder.
pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Every file iceoryx2 keeps, except its machine-wide management file.
pub fn iceoryx_files() -> std::collections::BTreeSet<String> {
    let mut out = std::collections::BTreeSet::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        let mut stack = vec![PathBuf::from(dir)];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else if !p.to_string_lossy().ends_with("global_mgmt") {
                    out.insert(p.to_string_lossy().into_owned());
                }
            }
        }
    }
    out
}

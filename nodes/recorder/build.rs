//! Records the git revision the binary was built from, when there is one, so every bag's
//! session metadata says which code wrote it. Builds outside a git checkout simply leave it out.

use std::process::Command;

fn main() {
    println!("cargo:rerun-if-env-changed=CARDIOTWIN_GIT_REVISION");
    let git = |args: &[&str]| -> Option<String> {
        let out = Command::new("git").args(args).output().ok()?;
        out.status
            .success()
            .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
            .filter(|s| !s.is_empty())
    };
    // Rebuild when HEAD moves: a new commit rewrites the branch ref, a checkout rewrites HEAD.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let mut watch = vec!["HEAD".to_string(), "packed-refs".to_string()];
        watch.extend(git(&["symbolic-ref", "-q", "HEAD"]));
        // A path that does not exist would make cargo rerun this script on every build.
        for f in watch {
            let p = format!("{dir}/{f}");
            if std::path::Path::new(&p).exists() {
                println!("cargo:rerun-if-changed={p}");
            }
        }
    }
    let rev = std::env::var("CARDIOTWIN_GIT_REVISION")
        .ok()
        .filter(|s| !s.is_empty())
        .or_else(|| git(&["rev-parse", "--short=12", "HEAD"]));
    if let Some(rev) = rev {
        println!("cargo:rustc-env=CARDIOTWIN_GIT_REVISION={rev}");
    }
}

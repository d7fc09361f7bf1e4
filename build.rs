//! Build script: record the git commit the binary is built from as `BOTLAB_GIT_COMMIT`
//! (`unknown` when git or the repository is missing), for `summary.json`.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let output = Command::new("git").args(args).output().ok()?;
    if !output.status.success() {
        return None;
    }
    let text = String::from_utf8(output.stdout).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.to_string())
}

fn main() {
    let commit = git(&["rev-parse", "--short", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=BOTLAB_GIT_COMMIT={commit}");
    // Rebuild when HEAD moves: HEAD itself (a checkout) and the branch it points to (a
    // commit). In a worktree `.git` is a file, so ask git where they are.
    match git(&["rev-parse", "--git-path", "HEAD"]) {
        Some(head) => {
            println!("cargo:rerun-if-changed={head}");
            if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"])
                && let Some(reference) = git(&["rev-parse", "--git-path", &branch])
            {
                println!("cargo:rerun-if-changed={reference}");
            }
        }
        None => println!("cargo:rerun-if-changed=.git/HEAD"),
    }
    println!("cargo:rerun-if-changed=build.rs");
}

//! Stamps the build with the git commit it was built from (`KESTREL_COMMIT`, empty outside a
//! checkout), so that every flight log names the program that wrote it (docs/architecture.md §11),
//! and compiles the flight log's messages (`proto/kestrel.proto`, docs/architecture.md §11) with
//! protox, a protobuf compiler in Rust (no `protoc` needed), into the prost types of
//! `graph::messages` (`$OUT_DIR/kestrel.rs`) and the FileDescriptorSet that is their MCAP schema
//! (`$OUT_DIR/kestrel.fds`, without the comments: every channel's schema record carries it).

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let output = Command::new("git").args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().ok()?;
    output.status.success().then(|| String::from_utf8_lossy(&output.stdout).trim().to_string())
}

const PROTO: &str = "proto/kestrel.proto";

fn compile_messages() {
    let mut descriptors = protox::Compiler::new(["proto"])
        .and_then(|mut compiler| {
            compiler.include_source_info(true).open_file(PROTO)?;
            Ok(compiler.file_descriptor_set())
        })
        .unwrap_or_else(|e| panic!("{PROTO}: {e}"));
    let out = std::path::PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    prost_build::Config::new()
        .out_dir(&out)
        .compile_fds(descriptors.clone())
        .unwrap_or_else(|e| panic!("{PROTO}: generating the Rust types: {e}"));
    for file in &mut descriptors.file {
        file.source_code_info = None;
    }
    std::fs::write(out.join("kestrel.fds"), prost::Message::encode_to_vec(&descriptors)).expect("OUT_DIR is writable");
    println!("cargo:rerun-if-changed={PROTO}");
}

fn main() {
    compile_messages();
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_default();
    println!("cargo:rustc-env=KESTREL_COMMIT={commit}");
    // Built again when HEAD moves (a commit, a checkout). Changes not yet committed are not
    // seen: the stamp names the commit the sources started from. Only paths that exist are
    // watched: cargo takes a missing one as changed, and would build this crate and every crate
    // on it again at every command (a fresh clone keeps its branch in `packed-refs`, with no
    // loose ref file until the first commit). The directory of the branch's loose ref is
    // watched instead, which sees that file appear.
    if let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let watch = |path: &Path| {
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        };
        watch(&Path::new(&git_dir).join("HEAD"));
        let git_path = |path: &str| git(&["rev-parse", "--path-format=absolute", "--git-path", path]);
        if let Some(loose) = git(&["symbolic-ref", "-q", "HEAD"]).and_then(|reference| git_path(&reference)) {
            let loose = Path::new(&loose);
            watch(loose);
            if let Some(directory) = loose.parent() {
                watch(directory);
            }
        }
        if let Some(packed) = git_path("packed-refs") {
            watch(Path::new(&packed));
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}

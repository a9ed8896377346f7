// Generates the gRPC client from the one API contract, proto/ at the repository root.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Relative to this package: CI reuses one target dir across clones in other folders,
    // and an absolute path would keep watching the first clone's file.
    let relative = "../proto/iec_motion/v1/iec_motion.proto";
    println!("cargo:rerun-if-changed={relative}");
    println!("cargo:rerun-if-env-changed=PROTOC");
    // Read when the script runs, not when it was compiled: a compiled build script is
    // reused by clones in other folders that share the target dir.
    let manifest = std::env::var("CARGO_MANIFEST_DIR")?;
    let root = std::path::Path::new(&manifest).join("../proto");
    let file = root.join("iec_motion/v1/iec_motion.proto");
    let mut config = tonic_prost_build::Config::new();
    // The protoc that the protoc-bin-vendored crate ships, so that a build needs only Rust
    // and a C compiler (`pip install .` without root); an explicit PROTOC still wins.
    if std::env::var_os("PROTOC").is_none() {
        config.protoc_executable(protoc_bin_vendored::protoc_bin_path()?);
    }
    tonic_prost_build::configure()
        .build_server(false)
        .compile_with_config(config, &[file], &[root])?;
    Ok(())
}

// Generates the gRPC client from the one API contract, proto/ at the repository root.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Relative to this package: CI reuses one target dir across clones in other folders,
    // and an absolute path would keep watching the first clone's file.
    let relative = "../proto/iec_motion/v1/iec_motion.proto";
    println!("cargo:rerun-if-changed={relative}");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../proto");
    let file = root.join("iec_motion/v1/iec_motion.proto");
    tonic_prost_build::configure()
        .build_server(false)
        .compile_protos(&[file], &[root])?;
    Ok(())
}

//! Compiles schemas/pignav/v1/*.proto with protox (pure Rust, no protoc) and
//! generates prost types. The binary FileDescriptorSet (all files, imports
//! included) is written to OUT_DIR and embedded as MCAP schema data.
use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "pignav/v1/geometry.proto",
        "pignav/v1/sensors.proto",
        "pignav/v1/nav.proto",
    ];
    println!("cargo:rerun-if-changed=schemas");
    let mut compiler = protox::Compiler::new(["schemas"])?;
    compiler.include_imports(true).include_source_info(false);
    compiler.open_files(files)?;
    let fds = compiler.file_descriptor_set();
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("pignav_descriptor.bin"), fds.encode_to_vec())?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}

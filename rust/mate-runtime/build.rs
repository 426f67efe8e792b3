//! Compiles the vendored ONNX schema (`proto/onnx.proto`) into Rust types with `prost-build`.
//! `protox` parses the `.proto` in pure Rust, so no `protoc` binary is needed to build.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/onnx.proto");
    let descriptors = protox::compile(["onnx.proto"], ["proto"])?;
    prost_build::Config::new().compile_fds(descriptors)?;
    Ok(())
}

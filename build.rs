//! Generates the gRPC code and the reflection descriptor set from `proto/` with protox,
//! a pure-Rust protobuf compiler, so no system `protoc` is needed.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "proto/usip/v1/detector.proto";
    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile([proto], ["proto"])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("usip_v1_descriptor.bin"),
        protox::prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        // Cloud bytes become slices of the received buffer instead of copies.
        .bytes(".usip.v1.Cloud.data")
        .compile_fds(fds)?;
    // Our codec in tonic-prost's place (src/serve/codec.rs says why); tonic-prost-build 0.14.9
    // has no public option for it.
    let generated = out_dir.join("usip.v1.rs");
    let code = std::fs::read_to_string(&generated)?;
    let ours = code.replace(
        "tonic_prost::ProstCodec::default()",
        "crate::serve::codec::ScanCodec::default()",
    );
    if ours == code {
        return Err("the generated code no longer names tonic_prost::ProstCodec::default()".into());
    }
    std::fs::write(&generated, ours)?;
    Ok(())
}

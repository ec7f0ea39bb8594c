//! Compiles the episode schemas in `proto/` (Foxglove's and geomvla's) with the pure-Rust
//! `protox` compiler: prost code for the messages and the serialized `FileDescriptorSet` that
//! MCAP stores as protobuf schema data. No `protoc` binary is needed.

use std::path::PathBuf;

fn main() {
    let proto_dir = PathBuf::from("proto");
    let mut files: Vec<PathBuf> = Vec::new();
    for package in ["foxglove", "geomvla"] {
        let dir = proto_dir.join(package);
        println!("cargo:rerun-if-changed={}", dir.display());
        let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
            .map(|e| e.expect("proto dir entry").path())
            .filter(|p| p.extension().is_some_and(|x| x == "proto"))
            .collect();
        entries.sort();
        files.extend(entries);
    }
    let relative: Vec<PathBuf> = files
        .iter()
        .map(|p| {
            p.strip_prefix(&proto_dir)
                .expect("under proto/")
                .to_path_buf()
        })
        .collect();

    let mut compiler = protox::Compiler::new([&proto_dir]).expect("protox compiler");
    compiler.include_imports(true).include_source_info(false);
    compiler
        .open_files(&relative)
        .unwrap_or_else(|e| panic!("compiling episode schemas: {e}"));
    let fds = compiler.file_descriptor_set();

    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    std::fs::write(
        out.join("episode_schemas.bin"),
        compiler.encode_file_descriptor_set(),
    )
    .expect("writing descriptor set");

    prost_build::Config::new()
        .bytes(["."])
        .enable_type_names()
        .compile_fds(fds)
        .expect("prost-build");
}

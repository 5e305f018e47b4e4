//! Replays the committed inputs of the `mcap` fuzz target (`fuzz/seeds/mcap`
//! and `fuzz/regressions/mcap`) through the harness it runs,
//! `mcap_io::fuzz_stream`, in every ordinary `cargo test`. The decoders of
//! radlab-core are replayed by `core/tests/fuzz_corpus.rs`.
//!
//! The seeds are bags written by radlab's own writer; regenerate them with
//! `cargo test -p radlab-workers --test integration -- --ignored fuzz_corpus::write_mcap_seeds`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use radlab_store::bag::Compression;
use radlab_workers::mcap_io::{self, fuzz_stream, open_writer};

fn dir(kind: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz")
        .join(kind)
        .join("mcap")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd.map(|e| e.unwrap().path()).collect();
    v.sort();
    v
}

#[test]
fn mcap_seeds_and_regressions_replay() {
    let seeds = files(&dir("seeds"));
    assert!(!seeds.is_empty(), "no seeds in {}", dir("seeds").display());
    for p in seeds.iter().chain(&files(&dir("regressions"))) {
        let bytes = std::fs::read(p).unwrap();
        if std::panic::catch_unwind(|| fuzz_stream(&bytes)).is_err() {
            panic!("fuzz_stream panicked on {}", p.display());
        }
    }
}

/// A small bag: one schema and channel, `n` CDR messages of 40 bytes.
fn bag(compression: Compression, n: u32) -> Vec<u8> {
    let mut w = open_writer(std::io::Cursor::new(Vec::new()), compression, "fuzz-seeds").unwrap();
    let s = w
        .add_schema(
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            b"uint8[] data\n",
        )
        .unwrap();
    let c = w
        .add_channel(s, "/radar/b_scan", "cdr", &BTreeMap::new())
        .unwrap();
    for i in 0..n {
        let header = mcap_io::mcap::records::MessageHeader {
            channel_id: c,
            sequence: i,
            log_time: 1_733_239_500_000_000_000 + u64::from(i) * 250_000_000,
            publish_time: 0,
        };
        let data: Vec<u8> = (0..40u32).map(|k| (k * 7 + i) as u8).collect();
        w.write_to_known_channel(&header, &data).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

#[test]
#[ignore = "writes fuzz/seeds/mcap; run by hand to regenerate"]
fn write_mcap_seeds() {
    let out = dir("seeds");
    std::fs::create_dir_all(&out).unwrap();
    for (name, c) in [
        ("none", Compression::None),
        ("zstd", Compression::Zstd),
        ("lz4", Compression::Lz4),
    ] {
        std::fs::write(out.join(format!("bag_{name}.mcap")), bag(c, 3)).unwrap();
    }
    // A bag cut before its footer (the ingest's "truncated bag" path).
    let b = bag(Compression::Zstd, 3);
    std::fs::write(out.join("bag_zstd_truncated.mcap"), &b[..b.len() / 2]).unwrap();
}

use std::error::Error;

use ntm_common::Scene;
use ntm_models::bench::{BenchConfig, BenchError, table4};
use ntm_models::dataset::{
    Corruption, DatasetError, GenerationConfig, GenerationWorld, SplitCounts, generate, read_split,
};

/// Every message of `e`'s chain, outermost first; each must leave its cause to the next
/// (what `{:#}` prints), never repeat it.
fn chain(e: &dyn Error) -> Vec<String> {
    let mut out = vec![e.to_string()];
    let mut next = e.source();
    while let Some(cause) = next {
        let last = out.last().expect("a message");
        assert!(!last.contains(&cause.to_string()), "{last:?} repeats its cause {:?}", cause.to_string());
        out.push(cause.to_string());
        next = cause.source();
    }
    out
}

#[test]
fn dataset_errors_name_the_file_and_keep_their_cause() {
    let dir = tempfile::tempdir().expect("tmp");
    let missing = read_split(dir.path(), "train").expect_err("no file");
    assert!(matches!(&missing, DatasetError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound));
    let messages = chain(&missing);
    assert!(messages[0].ends_with("train.safetensors") && messages.len() == 2, "{messages:?}");

    std::fs::write(dir.path().join("val.safetensors"), b"\x01").expect("write");
    let corrupt = read_split(dir.path(), "val").expect_err("corrupt");
    assert!(matches!(&corrupt, DatasetError::Corrupt { source: Corruption::Safetensors(_), .. }), "{corrupt:?}");
    assert!(chain(&corrupt).len() >= 3, "{:?}", chain(&corrupt));

    // A split without the `ntm` entry is foreign.
    let bytes = safetensors::serialize(
        [("starts", safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![0, 1, 3], &[]).expect("view"))],
        None,
    )
    .expect("serialize");
    std::fs::write(dir.path().join("test.safetensors"), bytes).expect("write");
    let foreign = read_split(dir.path(), "test").expect_err("foreign");
    assert!(matches!(&foreign, DatasetError::Corrupt { source: Corruption::NoInfo, .. }), "{foreign:?}");
    chain(&foreign);
}

#[test]
fn a_corrupt_chunk_is_reported_not_regenerated() {
    let scene = Scene::builtin("stonehenge").expect("scene");
    let cfg = GenerationConfig::new("stonehenge", &scene, 2, SplitCounts { train: 4, val: 1, test: 1 }, 0);
    let world = GenerationWorld::new(scene, &cfg).expect("world");
    let dir = tempfile::tempdir().expect("tmp");
    let chunk = dir.path().join(".partial").join("chunk-000000.cbor");
    std::fs::create_dir_all(chunk.parent().expect("parent")).expect("mkdir");
    std::fs::write(&chunk, b"\xff not cbor").expect("write");
    let err = generate(&world, &cfg, dir.path(), &|_| {}).expect_err("corrupt chunk");
    assert!(matches!(&err, DatasetError::Corrupt { path, source: Corruption::Chunk(_) } if path == &chunk), "{err:?}");
    chain(&err);
    assert_eq!(std::fs::read(&chunk).expect("read"), b"\xff not cbor", "the chunk was overwritten");
}

#[test]
fn bench_errors_keep_their_cause() {
    let err = table4("atlantis", &BenchConfig::new(true, 0)).expect_err("unknown scene");
    assert!(matches!(&err, BenchError::Scene { env, .. } if env == "atlantis"), "{err:?}");
    let messages = chain(&err);
    assert_eq!(messages[0], "cannot load scene 'atlantis'");
    assert!(messages[1].contains("unknown scene 'atlantis'"), "{messages:?}");
}

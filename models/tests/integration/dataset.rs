use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use ntm_common::metrics::{CheckMode, check_fleet};
use ntm_common::sampling::Family;
use ntm_common::{Fleet, Scene, Trajectory};
use ntm_models::dataset::{DatasetError, GenerationConfig, GenerationWorld, SPLITS, SplitCounts, generate, read_split};

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .map(|p| (p.file_name().expect("name").to_string_lossy().into_owned(), std::fs::read(&p).expect("read")))
        .collect();
    out.sort();
    out
}

fn small(seed: u64) -> (GenerationWorld, GenerationConfig) {
    let scene = Scene::builtin("stonehenge").expect("scene");
    let cfg = GenerationConfig::new("stonehenge", &scene, 3, SplitCounts { train: 100, val: 20, test: 20 }, seed);
    (GenerationWorld::new(scene, &cfg).expect("world"), cfg)
}

#[test]
fn same_seed_same_bytes_whatever_the_thread_count() {
    let (world, cfg) = small(3);
    let dirs = [tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp")];
    for (threads, dir) in [1, 2].iter().zip(&dirs) {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(*threads).build().expect("pool");
        pool.install(|| generate(&world, &cfg, dir.path(), &|_| {})).expect("generate");
    }
    let (a, b) = (files(dirs[0].path()), files(dirs[1].path()));
    assert_eq!(
        a.iter().map(|f| f.0.as_str()).collect::<Vec<_>>(),
        ["meta.json", "test.safetensors", "train.safetensors", "val.safetensors"]
    );
    assert!(a == b, "1 and 2 threads wrote different bytes");
    // Another seed, other fleets.
    let (world, other) = small(4);
    let dir = tempfile::tempdir().expect("tmp");
    generate(&world, &other, dir.path(), &|_| {}).expect("generate");
    assert_ne!(files(dir.path())[2].1, a[2].1);
}

#[test]
fn every_fleet_starts_and_ends_right_and_passes_the_continuous_checks() {
    let (world, cfg) = small(5);
    let dir = tempfile::tempdir().expect("tmp");
    let meta = generate(&world, &cfg, dir.path(), &|_| {}).expect("generate");
    assert_eq!(meta.counts, cfg.counts);
    assert!(meta.attempts >= cfg.counts.total());
    for (split, n) in SPLITS.iter().zip([100, 20, 20]) {
        let data = read_split(dir.path(), split).expect("read");
        assert_eq!(data.instances.len(), n);
        assert_eq!(data.info["fingerprint"], cfg.fingerprint);
        assert_eq!(data.info["split"], *split);
        for inst in &data.instances {
            let trajectories: Vec<Trajectory> =
                inst.trajectories.iter().map(|r| Trajectory::from_arrays(r).expect("valid")).collect();
            for (t, (s, g)) in trajectories.iter().zip(inst.starts.iter().zip(&inst.goals)) {
                assert_eq!(t.waypoints().len(), 33);
                assert_eq!(t.first().position.coords.as_slice(), s);
                assert_eq!(t.last().position.coords.as_slice(), g);
            }
            let check = check_fleet(
                &Fleet { trajectories },
                &world.exact,
                &world.scene.bounds,
                &cfg.thresholds,
                CheckMode::Continuous,
            );
            assert!(check.all_valid(), "{check:?}");
        }
    }
    // A second call finds the finished dataset and changes nothing.
    let before = files(dir.path());
    generate(&world, &cfg, dir.path(), &|_| {}).expect("again");
    assert!(files(dir.path()) == before);
}

#[test]
fn other_arguments_in_the_same_folder_are_refused_and_corrupt_files_reported() {
    let (world, cfg) = small(6);
    let dir = tempfile::tempdir().expect("tmp");
    generate(&world, &cfg, dir.path(), &|_| {}).expect("generate");
    let other = GenerationConfig { seed: 7, ..cfg.clone() };
    assert!(matches!(generate(&world, &other, dir.path(), &|_| {}), Err(DatasetError::ConfigMismatch { .. })));
    std::fs::write(dir.path().join("val.safetensors"), b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}").expect("write");
    assert!(matches!(read_split(dir.path(), "val"), Err(DatasetError::Corrupt { .. })));
    std::fs::write(dir.path().join("test.safetensors"), b"\x01").expect("write");
    assert!(matches!(read_split(dir.path(), "test"), Err(DatasetError::Corrupt { .. })));
}

/// A conflict family's dataset is ground truth like any other (every fleet passes the
/// continuous checks) though its straight lines meet; the family is part of the run's
/// arguments (another one in the same folder is refused), and a run recorded before
/// families existed reads as the random family it was.
#[test]
fn a_conflict_family_is_de_conflicted_ground_truth_and_part_of_the_arguments() {
    let (world, random) = small(8);
    let ring = GenerationConfig { family: Family::Ring, counts: SplitCounts { train: 16, val: 2, test: 2 }, ..random };
    let dir = tempfile::tempdir().expect("tmp");
    generate(&world, &ring, dir.path(), &|_| {}).expect("generate");
    let data = read_split(dir.path(), "train").expect("read");
    let (mut lines_in_conflict, mut agents) = (0, 0);
    for inst in &data.instances {
        let truth = inst.ground_truth().expect("valid");
        let check = check_fleet(&truth, &world.exact, &world.scene.bounds, &ring.thresholds, CheckMode::Continuous);
        assert!(check.all_valid(), "{check:?}");
        let lines = inst.lines(ring.segments, ring.duration_s).expect("lines");
        let check = check_fleet(&lines, &world.exact, &world.scene.bounds, &ring.thresholds, CheckMode::Continuous);
        lines_in_conflict += check.inter.iter().filter(|&&x| x).count();
        agents += inst.starts.len();
    }
    assert_eq!(lines_in_conflict, agents, "on a ring every straight line meets the others");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("meta.json")).expect("meta")).expect("json");
    assert_eq!(meta["config"]["family"], "ring");
    let swap = GenerationConfig { family: Family::Swap, ..ring.clone() };
    assert!(matches!(generate(&world, &swap, dir.path(), &|_| {}), Err(DatasetError::ConfigMismatch { .. })));

    // A finished random run whose meta.json has no family (written before families).
    let (world, random) = small(9);
    let old = tempfile::tempdir().expect("tmp");
    let random = GenerationConfig { counts: SplitCounts { train: 4, val: 1, test: 1 }, ..random };
    generate(&world, &random, old.path(), &|_| {}).expect("generate");
    let path = old.path().join("meta.json");
    let mut meta: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).expect("meta")).expect("json");
    meta["config"].as_object_mut().expect("config").remove("family").expect("a family key");
    std::fs::write(&path, serde_json::to_vec(&meta).expect("json")).expect("write");
    let before = files(old.path());
    generate(&world, &random, old.path(), &|_| {}).expect("the finished run, found as it was");
    assert!(files(old.path()) == before);
}

/// `proposals` keeps each agent's independent A* path beside the ground truth (the same
/// fleets and times; each from its start to its goal, and most not the ground truth the
/// optimizer made of it); without it the files have no such tensor; a
/// proposals tensor shaped unlike the trajectories is a corrupt file.
#[test]
fn proposals_are_the_independent_paths_beside_an_unchanged_ground_truth() {
    let (world, plain) = small(10);
    let plain = GenerationConfig { counts: SplitCounts { train: 12, val: 2, test: 2 }, ..plain };
    let with = GenerationConfig { proposals: true, ..plain.clone() };
    let (a, b) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    generate(&world, &plain, a.path(), &|_| {}).expect("generate");
    generate(&world, &with, b.path(), &|_| {}).expect("generate");
    let (mut moved, mut agents) = (0, 0);
    for split in SPLITS {
        let (pa, pb) = (read_split(a.path(), split).expect("read"), read_split(b.path(), split).expect("read"));
        assert_eq!(pa.instances.len(), pb.instances.len());
        for (ia, ib) in pa.instances.iter().zip(&pb.instances) {
            assert_eq!((&ia.starts, &ia.goals, &ia.trajectories), (&ib.starts, &ib.goals, &ib.trajectories));
            assert_eq!(ia.proposals, None);
            let proposals = ib.proposals.as_ref().expect("proposals kept");
            let fleet = Fleet::from_arrays(proposals).expect("valid rows");
            for (k, t) in fleet.trajectories.iter().enumerate() {
                assert_eq!(t.first().position.coords.as_slice(), &ib.starts[k]);
                assert_eq!(t.last().position.coords.as_slice(), &ib.goals[k]);
                let times: Vec<f32> = t.waypoints().iter().map(|w| w.t_s).collect();
                assert_eq!(times, ib.trajectories[k].iter().map(|r| r[0]).collect::<Vec<_>>());
                moved += usize::from(proposals[k] != ib.trajectories[k]);
                agents += 1;
            }
        }
    }
    assert!(moved > agents / 2, "the optimizer changed {moved} of {agents} paths");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(b.path().join("meta.json")).expect("meta")).expect("json");
    assert_eq!(meta["config"]["proposals"], true);

    let data = read_split(b.path(), "train").expect("read");
    let (n, w) = (data.instances[0].starts.len(), data.instances[0].trajectories[0].len());
    let short = vec![0.0; data.instances.len() * n * (w - 1) * 4];
    let bytes = ntm_models::dataset::fleets_to_safetensors(
        &data.instances,
        w,
        &[("proposals", vec![data.instances.len(), n, w - 1, 4], short)],
        &data.info,
    )
    .expect("bytes");
    std::fs::write(b.path().join("val.safetensors"), bytes).expect("write");
    let err = read_split(b.path(), "val").expect_err("misshapen proposals");
    assert!(
        matches!(err, DatasetError::Corrupt { source: ntm_models::dataset::Corruption::ProposalShape { .. }, .. }),
        "{err:?}"
    );
}

fn ntm_generate(out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ntm"));
    c.args(["generate", "--env", "stonehenge", "--agents", "4", "--count", "1600", "--seed", "11", "--out"]).arg(out);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    c
}

#[test]
fn a_killed_run_resumes_to_the_same_bytes() {
    let (killed, clean) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    let mut child = ntm_generate(killed.path()).spawn().expect("spawn");
    let marker = killed.path().join(".partial").join("chunk-000002.cbor");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !marker.exists() {
        assert!(Instant::now() < deadline, "no chunk written in time");
        assert!(child.try_wait().expect("wait").is_none(), "the run ended before it could be killed");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().expect("kill");
    child.wait().expect("reap");
    assert!(!killed.path().join("meta.json").exists(), "killed before the end");
    // A write cut short leaves a temporary file behind.
    std::fs::write(killed.path().join(".partial").join("chunk-000099.tmp"), b"half a chunk").expect("write");
    assert!(ntm_generate(killed.path()).status().expect("resume").success());
    assert!(ntm_generate(clean.path()).status().expect("clean run").success());
    let (a, b) = (files(killed.path()), files(clean.path()));
    assert_eq!(a.len(), 4);
    assert!(a == b, "the resumed run differs from the uninterrupted one");
    assert!(!killed.path().join(".partial").exists());
}

use ntm_common::metrics::{CheckMode, Thresholds, check_fleet};
use ntm_common::sampling::{FAMILIES, Family, FreeSpaceSpec, SamplingError, sample_family, sample_start_goal_sets};
use ntm_common::{Bounds, ExactSdf, Fleet, Point, Scene};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn start_goal_sets_are_free_separated_and_seeded() {
    let s = Scene::builtin("building_forest").expect("scene");
    let sdf = ExactSdf::new(&s.mesh).expect("sdf");
    let spec =
        FreeSpaceSpec { clearance_nu: 0.03, min_separation_nu: 0.1, min_start_goal_nu: 0.6, attempts_per_point: 1000 };
    let draw = |seed| {
        sample_start_goal_sets(&sdf, &s.bounds, 16, &spec, &mut ChaCha8Rng::seed_from_u64(seed)).expect("sample")
    };
    let (starts, goals) = draw(11);
    assert_eq!((starts.len(), goals.len()), (16, 16));
    assert_keeps(&spec, &sdf, &s.bounds, &starts, &goals);
    assert_eq!(draw(11), (starts.clone(), goals.clone()), "same seed, same sets");
    assert_ne!(draw(12).0, starts, "another seed, other sets");
}

/// Every point free (inside the volume shrunk by the clearance, that far from obstacles),
/// starts and goals pairwise apart, each goal far enough from its start.
fn assert_keeps(spec: &FreeSpaceSpec, sdf: &ExactSdf, bounds: &Bounds, starts: &[Point], goals: &[Point]) {
    let region = bounds.shrunk(spec.clearance_nu);
    for p in starts.iter().chain(goals) {
        assert!(region.contains(p), "{p:?} is within the clearance of the volume's faces");
        assert!(sdf.distance(p) > spec.clearance_nu, "{p:?} is too close to an obstacle");
    }
    for set in [starts, goals] {
        for i in 0..set.len() {
            for k in i + 1..set.len() {
                assert!((set[i] - set[k]).norm() >= spec.min_separation_nu);
            }
        }
    }
    for (a, b) in starts.iter().zip(goals) {
        assert!((a - b).norm() >= spec.min_start_goal_nu);
    }
}

/// Every family keeps the spec and is seeded, and the structured ones do what they are
/// for: their agents' straight lines meet (continuous inter-agent check, the share of
/// agents in a conflict over 20 sets of 8 and 20 of 16), where random sets' rarely do.
#[test]
fn conflict_families_keep_the_spec_and_their_straight_lines_meet() {
    let s = Scene::builtin("building_forest").expect("scene");
    let sdf = ExactSdf::new(&s.mesh).expect("sdf");
    let spec = FreeSpaceSpec { attempts_per_point: 1000, ..FreeSpaceSpec::default() };
    for family in FAMILIES {
        assert_eq!(Family::from_name(family.name()), Some(family));
        let (mut agents, mut in_conflict) = (0, 0);
        for n in [8, 16] {
            for seed in 0..20 {
                let draw = || sample_family(family, &sdf, &s.bounds, n, &spec, &mut ChaCha8Rng::seed_from_u64(seed));
                let (starts, goals) = draw().unwrap_or_else(|e| panic!("{family:?}, {n} agents, seed {seed}: {e}"));
                assert_eq!((starts.len(), goals.len()), (n, n));
                assert_keeps(&spec, &sdf, &s.bounds, &starts, &goals);
                assert_eq!(draw().expect("again"), (starts.clone(), goals.clone()), "same seed, same sets");
                let lines = Fleet::lines(&starts, &goals, 32, 32.0).expect("lines");
                let check = check_fleet(&lines, &sdf, &s.bounds, &Thresholds::default(), CheckMode::Continuous);
                agents += n;
                in_conflict += check.inter.iter().filter(|&&x| x).count();
            }
        }
        let icr = in_conflict as f64 / agents as f64;
        eprintln!("{}: straight lines' ICR {icr:.3} ({in_conflict} of {agents} agents)", family.name());
        match family {
            Family::Random => assert!(icr < 0.5, "random sets rarely conflict: {icr}"),
            _ => assert!(icr >= 0.5, "{family:?}: its lines should meet, ICR {icr}"),
        }
    }
    assert_eq!(Family::from_name("spiral"), None);
}

/// A mixed set is the set of the family its first draw names, from the stream after that
/// draw (so a mixed dataset's fleets are each one family's, seeded), and 60 sets meet every
/// family.
#[test]
fn a_mixed_set_is_one_family_drawn_from_the_sets_own_stream() {
    use rand::Rng;
    let s = Scene::builtin("building_forest").expect("scene");
    let sdf = ExactSdf::new(&s.mesh).expect("sdf");
    let spec = FreeSpaceSpec { attempts_per_point: 1000, ..FreeSpaceSpec::default() };
    assert_eq!(Family::from_name("mixed"), Some(Family::Mixed));
    let mut seen = Vec::new();
    for seed in 0..60 {
        let mixed = sample_family(Family::Mixed, &sdf, &s.bounds, 8, &spec, &mut ChaCha8Rng::seed_from_u64(seed));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let family = FAMILIES[rng.gen_range(0..FAMILIES.len())];
        assert_eq!(mixed, sample_family(family, &sdf, &s.bounds, 8, &spec, &mut rng), "seed {seed}: {family:?}");
        if !seen.contains(&family) {
            seen.push(family);
        }
    }
    assert_eq!(seen.len(), FAMILIES.len(), "{seen:?}");
}

#[test]
fn impossible_requests_fail_honestly() {
    let s = Scene::builtin("stonehenge").expect("scene");
    let sdf = ExactSdf::new(&s.mesh).expect("sdf");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let no_room = FreeSpaceSpec { clearance_nu: 0.3, ..FreeSpaceSpec::default() };
    assert_eq!(
        sample_start_goal_sets(&sdf, &s.bounds, 2, &no_room, &mut rng),
        Err(SamplingError::NoRoom { clearance_nu: 0.3 })
    );
    // 50 starts 1 nu apart do not fit in a 2 × 2 nu square.
    let crowded = FreeSpaceSpec { min_separation_nu: 1.0, attempts_per_point: 200, ..FreeSpaceSpec::default() };
    let err = sample_start_goal_sets(&sdf, &s.bounds, 50, &crowded, &mut rng).expect_err("crowded");
    assert!(matches!(err, SamplingError::Exhausted { wanted: 50, attempts: 10_000, .. }), "{err:?}");
}

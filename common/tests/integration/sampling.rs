use ntm_common::sampling::{FreeSpaceSpec, SamplingError, sample_start_goal_sets};
use ntm_common::{ExactSdf, Scene};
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
    let region = s.bounds.shrunk(spec.clearance_nu);
    for p in starts.iter().chain(&goals) {
        assert!(region.contains(p), "{p:?} is within the clearance of the volume's faces");
        assert!(sdf.distance(p) > spec.clearance_nu, "{p:?} is too close to an obstacle");
    }
    for set in [&starts, &goals] {
        for i in 0..set.len() {
            for k in i + 1..set.len() {
                assert!((set[i] - set[k]).norm() >= spec.min_separation_nu);
            }
        }
    }
    for (a, b) in starts.iter().zip(&goals) {
        assert!((a - b).norm() >= spec.min_start_goal_nu);
    }
    assert_eq!(draw(11), (starts.clone(), goals.clone()), "same seed, same sets");
    assert_ne!(draw(12).0, starts, "another seed, other sets");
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

use std::io::Write;

use ntm_common::scene::{BUILTIN_SCENES, ImportError, ImportOptions, Placement, SceneError, SceneSource, TriangleMesh};
use ntm_common::sdf::{SignSource, TopologyError};
use ntm_common::{ExactSdf, Point, Scene};

use crate::fixtures::{cube, obj_text};

fn builtin(name: &str) -> Scene {
    Scene::builtin(name).expect("built-in scene")
}

#[test]
fn builtin_scenes_match_the_papers_table_1() {
    // (name, obstacles, paper's vertex count)
    for (name, obstacles, paper_vertices) in
        [("stonehenge", 24, 10995), ("ice_forest", 25, 10692), ("building_forest", 60, 20846)]
    {
        let s = builtin(name);
        assert_eq!(s.obstacle_count(), obstacles, "{name}");
        let ratio = s.mesh.vertices.len() as f64 / paper_vertices as f64;
        assert!(
            (0.75..=1.25).contains(&ratio),
            "{name}: {} vertices, {ratio:.3} of the paper's",
            s.mesh.vertices.len()
        );
    }
    assert_eq!(BUILTIN_SCENES.len(), 3);
    assert!(Scene::builtin("atlantis").is_none());
}

#[test]
fn builtin_scenes_are_constants() {
    // Golden fingerprints: a change here changes every dataset and checkpoint, so it
    // must be deliberate (update the constants and say so in the commit).
    for name in BUILTIN_SCENES {
        assert_eq!(builtin(name).fingerprint(), builtin(name).fingerprint());
    }
    let golden = [
        ("stonehenge", GOLDEN_STONEHENGE),
        ("ice_forest", GOLDEN_ICE_FOREST),
        ("building_forest", GOLDEN_BUILDING_FOREST),
    ];
    for (name, fp) in golden {
        assert_eq!(builtin(name).fingerprint(), fp, "{name}");
    }
}

const GOLDEN_STONEHENGE: &str = "7e0db7ccf3d3fec4317441bfeabd1fa4c9592ea7baac6e3ab3824bdbbaed3528";
const GOLDEN_ICE_FOREST: &str = "25fb9f38309b2978d9dbdfa375b5623f75eceaacce50c5f67533bbe085ed7b6b";
const GOLDEN_BUILDING_FOREST: &str = "58da3423c6ee7b5a05974fce4434fa087e3e975c6468be4034b169b613e1c8f5";

#[test]
fn obstacles_are_closed_outward_disjoint_and_inside_the_flyable_volume() {
    for name in BUILTIN_SCENES {
        let s = builtin(name);
        assert!(ExactSdf::new(&s.mesh).is_ok(), "{name}");
        let per_obstacle: Vec<(ExactSdf, [f32; 3], [f32; 3])> = s
            .mesh
            .obstacles
            .iter()
            .map(|r| {
                let tris = s.mesh.triangles[r.start as usize..r.end as usize].to_vec();
                let one = ntm_common::scene::TriangleMesh {
                    vertices: s.mesh.vertices.clone(),
                    triangles: tris,
                    obstacles: vec![],
                };
                assert!(s.mesh.signed_volume(r.clone()) > 0.0, "{name}: an obstacle is inside-out");
                let used: Vec<[f32; 3]> =
                    one.triangles.iter().flatten().map(|&i| s.mesh.vertices[i as usize]).collect();
                let sub = ntm_common::scene::TriangleMesh { vertices: used, ..Default::default() };
                let (lo, hi) = sub.vertex_bounds().expect("vertices");
                (ExactSdf::new(&one).expect("closed obstacle"), lo, hi)
            })
            .collect();
        for (a, (_, lo_a, hi_a)) in per_obstacle.iter().enumerate() {
            assert!(
                s.bounds.contains(&Point::from(*lo_a)) && s.bounds.contains(&Point::from(*hi_a)),
                "{name}: obstacle {a} leaves the volume"
            );
            let range = &s.mesh.obstacles[a];
            for (b, (sdf_b, lo_b, hi_b)) in per_obstacle.iter().enumerate() {
                let near = (0..3).all(|i| lo_a[i] <= hi_b[i] + 0.01 && lo_b[i] <= hi_a[i] + 0.01);
                if a == b || !near {
                    continue;
                }
                for t in &s.mesh.triangles[range.start as usize..range.end as usize] {
                    for &i in t {
                        let d = sdf_b.distance(&Point::from(s.mesh.vertices[i as usize]));
                        assert!(d > 0.0, "{name}: obstacle {a} touches obstacle {b} (d = {d})");
                    }
                }
            }
        }
    }
}

#[test]
fn load_resolves_names_then_paths() {
    assert_eq!(Scene::load("stonehenge").expect("builtin").name, "stonehenge");
    let err = Scene::load("no/such/scene.obj").expect_err("unknown");
    assert!(matches!(err, SceneError::Unknown(_)), "{err}");
    assert!(err.to_string().contains("building_forest"), "the error lists the built-ins: {err}");
}

#[test]
fn exported_obj_reimports_to_the_same_geometry_and_reports_its_normalization() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = builtin("ice_forest");
    let path = dir.path().join("ice.obj");
    s.export_obj(&path).expect("export");
    let back = Scene::load(path.to_str().expect("utf-8")).expect("reimport");
    assert_eq!(back.mesh.triangles.len(), s.mesh.triangles.len());
    assert_eq!(back.mesh.vertices.len(), s.mesh.vertices.len());
    assert_eq!(back.obstacle_count(), s.obstacle_count());
    let SceneSource::Imported { normalization: n, .. } = back.source else { panic!("imported") };
    // Every original vertex, mapped by the reported transform, is a reimported vertex.
    let mapped = |v: [f32; 3]| [0, 1, 2].map(|i| n.scale * v[i] + n.translation[i]);
    let mut got: Vec<[f32; 3]> = back.mesh.vertices.clone();
    let mut want: Vec<[f32; 3]> = s.mesh.vertices.iter().copied().map(mapped).collect();
    let key = |v: &[f32; 3]| (v[0].to_bits(), v[1].to_bits(), v[2].to_bits());
    got.sort_by_key(key);
    want.sort_by_key(key);
    for (g, w) in got.iter().zip(&want) {
        for i in 0..3 {
            assert!((g[i] - w[i]).abs() < 1e-5, "{g:?} vs {w:?}");
        }
    }
    // The normalized mesh spans 1.8 nu horizontally and stands on the ground.
    let (lo, hi) = back.mesh.vertex_bounds().expect("vertices");
    assert!(((hi[0] - lo[0]).max(hi[1] - lo[1]) - 1.8).abs() < 1e-5);
    assert!(lo[2].abs() < 1e-6);
    assert!(back.bounds.max.z > hi[2]);
}

fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> String {
    let path = dir.path().join(name);
    std::fs::File::create(&path).and_then(|mut f| f.write_all(bytes)).expect("write");
    path.to_str().expect("utf-8").to_owned()
}

fn import_err(path: &str) -> ImportError {
    match Scene::load(path) {
        Err(SceneError::Import(e)) => e,
        other => panic!("{path}: expected an import error, got {other:?}"),
    }
}

#[test]
fn stl_and_ply_cubes_import_with_the_right_sign() {
    let dir = tempfile::tempdir().expect("tempdir");
    let c = cube(0.0, 0.0, 0.0, 1.0, 1);
    // Binary STL: 80-byte header, count, then (normal, 3 vertices, attribute) per triangle.
    let mut stl = vec![0u8; 80];
    stl.extend((c.triangles.len() as u32).to_le_bytes());
    for t in &c.triangles {
        stl.extend([0f32; 3].iter().flat_map(|x| x.to_le_bytes()));
        for &i in t {
            stl.extend(c.vertices[i as usize].iter().flat_map(|x| x.to_le_bytes()));
        }
        stl.extend([0u8; 2]);
    }
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        c.vertices.len(),
        c.triangles.len()
    );
    for v in &c.vertices {
        ply += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for t in &c.triangles {
        ply += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    for path in [write(&dir, "cube.stl", &stl), write(&dir, "cube.PLY", ply.as_bytes())] {
        let s = Scene::load(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        assert_eq!(s.obstacle_count(), 1, "{path}");
        let sdf = ExactSdf::new(&s.mesh).expect("sdf");
        // Normalized: the cube spans [-0.9, 0.9]² × [0, 1.8].
        assert!((sdf.distance(&Point::new(0.0, 0.0, 0.9)) + 0.9).abs() < 1e-5, "{path}");
        assert!((sdf.distance(&Point::new(0.0, 0.0, 2.0)) - 0.2).abs() < 1e-5, "{path}");
    }
}

#[test]
fn an_inside_out_mesh_is_turned_outward() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut c = cube(0.0, 0.0, 0.0, 1.0, 2);
    for t in &mut c.triangles {
        t.swap(1, 2);
    }
    let s = Scene::load(&write(&dir, "inverted.obj", obj_text(&c).as_bytes())).expect("import");
    let sdf = ExactSdf::new(&s.mesh).expect("sdf");
    assert!(sdf.distance(&Point::new(0.0, 0.0, 0.9)) < 0.0);
}

#[test]
fn bad_mesh_files_give_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let c = cube(0.0, 0.0, 0.0, 1.0, 1);
    let open_cube = {
        let mut o = c.clone();
        o.triangles.truncate(10);
        obj_text(&o)
    };
    let nan = obj_text(&c).replacen("v -1 -1 -1", "v NaN -1 -1", 1);
    assert_ne!(nan, obj_text(&c), "the fixture has the vertex to poison");
    let mut truncated_stl = vec![0u8; 80];
    truncated_stl.extend(1000u32.to_le_bytes());
    truncated_stl.extend([0u8; 30]);
    let cases: Vec<(String, &str)> = vec![
        (write(&dir, "empty.obj", b""), "empty"),
        (write(&dir, "comments.obj", b"# nothing\n"), "empty"),
        (write(&dir, "garbage.obj", b"v 1 2 three\nf 1 2 3\n"), "not a valid OBJ"),
        (write(&dir, "nan.obj", nan.as_bytes()), "non-finite"),
        (write(&dir, "huge.obj", b"v 1e30 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n"), "non-finite or absurd"),
        (write(&dir, "index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"), "not a valid OBJ"),
        (write(&dir, "truncated.stl", &truncated_stl), "not a valid STL"),
        (
            write(
                &dir,
                "garbage.ply",
                b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n\x01\x02",
            ),
            "not a valid PLY",
        ),
        (write(&dir, "mesh.fbx", b"whatever"), "unsupported mesh format"),
    ];
    for (path, expected) in cases {
        let e = import_err(&path);
        let msg = e.to_string();
        assert!(msg.contains(expected), "{path}: {msg}");
        assert!(msg.contains(&path), "the error names the file: {msg}");
    }
    // An absurdly large file is refused before it is read (a sparse file: no disk used).
    let huge = dir.path().join("huge.stl");
    std::fs::File::create(&huge)
        .and_then(|f| f.set_len(ntm_common::scene::MAX_MESH_FILE_BYTES + 1))
        .expect("sparse file");
    let e = import_err(huge.to_str().expect("utf-8"));
    assert!(matches!(e, ImportError::TooLarge { .. }), "{e}");
    // A file that cannot be opened at all.
    let dir_as_file = dir.path().join("sub.obj");
    std::fs::create_dir(&dir_as_file).expect("mkdir");
    let e = import_err(dir_as_file.to_str().expect("utf-8"));
    assert!(e.to_string().contains("cannot read") || e.to_string().contains("not a valid"), "{e}");
    // The topology error is typed.
    let ply_bad_index = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n";
    let e = import_err(&write(&dir, "index.ply", ply_bad_index.as_bytes()));
    assert!(
        matches!(e, ImportError::Topology { source: TopologyError::IndexOutOfRange { index: 9, .. }, .. }),
        "{e:?}"
    );
    // Open surfaces are no error: they import, and get a sign from the winding number.
    let open = Scene::load(&write(&dir, "open.obj", open_cube.as_bytes())).expect("an open mesh imports");
    assert_eq!(ExactSdf::new(&open.mesh).expect("sdf").sign_source(), SignSource::WindingNumber);
    // A degenerate extent names what to check.
    let pole = "v 0 0 0\nv 0 0 1\nv 0 0 2\nf 1 2 3\n";
    let e = import_err(&write(&dir, "pole.obj", pole.as_bytes()));
    assert!(e.to_string().contains("degenerate"), "{e}");
    let e = Scene::load_with(&write(&dir, "sideways.obj", pole.as_bytes()), &options("+x", "m"));
    assert!(e.is_ok(), "the same pole lying along x with x up stands: {e:?}");
}

fn options(up: &str, units: &str) -> ImportOptions {
    ImportOptions { up_axis: up.parse().expect("axis"), units: units.parse().expect("units") }
}

/// A Y-up mesh in centimetres: turned to z up, normalized, 1 nu standing for the right
/// number of metres; recorded in the fingerprint; the same through a manifest.
#[test]
fn up_axis_and_units_map_a_file_into_the_scene_frame() {
    let dir = tempfile::tempdir().expect("tempdir");
    // A 200 × 100 × 50 cm box, 100 cm tall along the file's y axis.
    let mut b = ntm_common::scene::MeshBuilder::default();
    b.lattice_box(Placement { x: 0.0, y: 0.0, base_z: 0.0, yaw_rad: 0.0 }, [100.0, 50.0, 25.0], [1, 1, 1]);
    let mut m = b.finish();
    // z up → y up: (x, y, z) ↦ (x, z, -y), the inverse of the +y rotation.
    for v in &mut m.vertices {
        *v = [v[0], v[2], -v[1]];
    }
    let path = write(&dir, "yup.obj", obj_text(&m).as_bytes());
    let s = Scene::load_with(&path, &options("y", "cm")).expect("import");
    let (lo, hi) = s.mesh.vertex_bounds().expect("vertices");
    let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    // 200 cm → 1.8 nu along x, 100 → 0.9 along y, 50 cm high → 0.45 nu along z.
    for (got, want) in extent.iter().zip([1.8, 0.9, 0.45]) {
        assert!((got - want).abs() < 1e-5, "extent {extent:?}");
    }
    assert!((s.metres_per_unit - 2.0 / 1.8).abs() < 1e-6, "2 m span 1.8 nu: {}", s.metres_per_unit);
    let z_up = Scene::load(&path).expect("import as z up");
    assert_ne!(z_up.fingerprint(), s.fingerprint());
    let metres = Scene::load_with(&path, &options("y", "m")).expect("import in metres");
    assert_eq!(metres.mesh, s.mesh, "units scale metres, not the normalized mesh");
    assert_ne!(metres.fingerprint(), s.fingerprint(), "units are in the fingerprint");
    // A manifest carries the options: every --env reads it the same way.
    let manifest = dir.path().join("site.json");
    Scene::write_manifest(&manifest, std::path::Path::new(&path), &options("y", "cm"), None).expect("manifest");
    let via = Scene::load(manifest.to_str().expect("utf-8")).expect("load the manifest");
    assert_eq!(via.fingerprint(), s.fingerprint());
    for (text, expected) in [
        ("{\"mesh\": \"yup.obj\", \"up_axis\": \"w\"}", "no up axis"),
        ("{\"mesh\": \"yup.obj\", \"units\": \"feet\"}", "no unit"),
        ("{\"mesh\": \"yup.obj\", \"colour\": 1}", "unknown field"),
        ("not json", "manifest"),
        ("{\"mesh\": \"missing.obj\"}", "cannot read"),
    ] {
        let bad = write(&dir, "bad.json", text.as_bytes());
        let e = Scene::load(&bad).expect_err(text).to_string();
        assert!(e.contains(expected), "{text}: {e}");
    }
    // Taken as it is (--units nu), a mesh outside the flyable volume is refused.
    let mut far = m.clone();
    for v in &mut far.vertices {
        v[0] += 500.0;
    }
    let e =
        Scene::load_with(&write(&dir, "far.obj", obj_text(&far).as_bytes()), &options("y", "nu")).expect_err("outside");
    assert!(e.to_string().contains("no triangle lies in the flyable volume"), "{e}");
}

/// Duplicated and unreferenced vertices (a triangle soup, as STL exports are) merge into one
/// obstacle per connected part.
#[test]
fn a_triangle_soup_with_unused_vertices_imports_as_its_parts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut soup = TriangleMesh::default();
    for c in [cube(-0.5, 0.0, 0.0, 0.3, 1), cube(0.5, 0.0, 0.0, 0.3, 1)] {
        for t in &c.triangles {
            let base = soup.vertices.len() as u32;
            soup.vertices.extend(t.map(|i| c.vertices[i as usize]));
            soup.vertices.push([9.0, 9.0, 9.0]);
            soup.triangles.push([base, base + 1, base + 2]);
        }
    }
    let s = Scene::load(&write(&dir, "soup.obj", obj_text(&soup).as_bytes())).expect("import");
    assert_eq!(s.obstacle_count(), 2);
    assert_eq!(s.mesh.vertices.len(), 16, "8 corners per cube, unused ones dropped");
    let sdf = ExactSdf::new(&s.mesh).expect("sdf");
    assert_eq!(sdf.sign_source(), SignSource::PseudoNormal, "merged, the soup is two closed cubes");
}

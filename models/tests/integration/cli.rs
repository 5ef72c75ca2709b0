//! The `ntm` command line, run as a user would: one module per command family; every
//! test runs the real binary.

use std::path::Path;
use std::process::{Command, Output};

fn ntm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ntm")).args(args).output().expect("run ntm")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Corners (z up, cm) and 0-based triangles of one part of a mesh.
type Part = (Vec<[f64; 3]>, Vec<[usize; 3]>);

/// `parts` as one OBJ the way CAD and game exports come: Y up, in centimetres, every part
/// with vertices of its own. `(x, y, z)` is written as `(x, z, -y)`, a rotation.
fn y_up_obj_cm(parts: &[Part]) -> String {
    let mut text = String::new();
    let mut base = 1;
    for (corners, triangles) in parts {
        for [x, y, z] in corners {
            text += &format!("v {x} {z} {}\n", -y);
        }
        for [a, b, c] in triangles {
            text += &format!("f {} {} {}\n", a + base, b + base, c + base);
        }
        base += corners.len();
    }
    text
}

/// Four walls and a roof, no floor (open at the bottom), outward, `width` square and
/// `height` high on z = 0, centred at `centre` (cm).
fn floorless_box_cm(centre: [f64; 2], width: f64, height: f64) -> Part {
    let [cx, cy] = centre;
    let h = width / 2.0;
    let mut corners = Vec::new();
    for z in [0.0, height] {
        for y in [cy - h, cy + h] {
            for x in [cx - h, cx + h] {
                corners.push([x, y, z]);
            }
        }
    }
    let triangles = vec![
        [4, 5, 7],
        [4, 7, 6],
        [0, 1, 5],
        [0, 5, 4],
        [2, 6, 7],
        [2, 7, 3],
        [0, 4, 6],
        [0, 6, 2],
        [1, 3, 7],
        [1, 7, 5],
    ];
    (corners, triangles)
}

/// `ntm scene prepare`: a site's mesh to a model, end to end at a small size.
mod prepare {
    use super::*;

    /// A 60 m square site with a ground plate of its own (one open sheet), four floorless
    /// buildings and a fence (a single sheet), Y up, in centimetres.
    fn site() -> String {
        let ground = (
            vec![[-3000.0, -3000.0, 0.0], [3000.0, -3000.0, 0.0], [3000.0, 3000.0, 0.0], [-3000.0, 3000.0, 0.0]],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let fence = (
            vec![[-1000.0, 0.0, 0.0], [1000.0, 0.0, 0.0], [1000.0, 0.0, 300.0], [-1000.0, 0.0, 300.0]],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let mut parts = vec![ground, fence];
        for centre in [[-1500.0, -1500.0], [1500.0, -1500.0], [-1500.0, 1500.0], [1500.0, 1500.0]] {
            parts.push(floorless_box_cm(centre, 800.0, 1500.0));
        }
        y_up_obj_cm(&parts)
    }

    #[test]
    fn an_open_y_up_site_becomes_a_model_the_planner_loads() {
        let dir = tempfile::tempdir().expect("tempdir");
        let obj = dir.path().join("site.obj");
        std::fs::write(&obj, site()).expect("write");
        let out = dir.path().join("prepared");
        let args = ["--fleets", "24", "--agents", "4", "--epochs", "1", "--minutes", "0.2", "--seed", "3"];
        let o = ntm(&[
            &["scene", "prepare", "--env", path(&obj), "--up-axis", "+y", "--units", "cm"][..],
            &args,
            &["--out", path(&out)],
        ]
        .concat());
        assert!(o.status.success(), "{}", stderr(&o));
        let summary = stdout(&o);
        for row in ["| ground truth |", "| training |", "| raw network |", "valid after refinement"] {
            assert!(summary.contains(row), "the summary has {row:?}: {summary}");
        }
        // The layout of models/weights/, beside the manifest.
        let manifest = out.join("scene.json");
        for file in ["site-agents4.safetensors", "site-agents4.json", "site-agents4.eval.json", "scene.json"] {
            assert!(out.join(file).is_file(), "{file} is written");
        }
        let record: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("site-agents4.json")).expect("record")).expect("json");
        let o = ntm(&["scene", "info", "--env", path(&manifest), "--json"]);
        let info: serde_json::Value = serde_json::from_slice(&o.stdout).expect("info");
        let fingerprint = info["fingerprint"].as_str().expect("fingerprint");
        assert_eq!(record["fingerprint"], fingerprint, "the checkpoint records the site's fingerprint");
        let eval: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("site-agents4.eval.json")).expect("eval")).expect("json");
        assert_eq!(eval["fingerprint"], fingerprint);
        let valid = eval["refined"]["valid_fraction"].as_f64().expect("valid fraction");
        assert!((0.0..=1.0).contains(&valid), "{eval}");
        // The model plans on the site read through its manifest.
        let plan = dir.path().join("plan.safetensors");
        let weights = out.join("site-agents4.safetensors");
        let o = ntm(&[
            "plan",
            "--env",
            path(&manifest),
            "--model",
            path(&weights),
            "--agents",
            "4",
            "--seed",
            "1",
            "--out",
            path(&plan),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(plan.is_file());
    }

    #[test]
    fn a_site_without_room_for_the_fleet_is_refused_before_any_work() {
        let dir = tempfile::tempdir().expect("tempdir");
        // A closed box around the flyable volume up to z = 0.3 nu (the file already in the
        // scene frame): the ceiling comes 0.1 nu above it, too close for the clearance.
        let mut enclosure = floorless_box_cm([0.0, 0.0], 3.0, 1.3);
        for c in &mut enclosure.0 {
            c[2] -= 1.0;
        }
        enclosure.1.extend([[0, 2, 3], [0, 3, 1]]);
        let obj = dir.path().join("enclosure.obj");
        std::fs::write(&obj, y_up_obj_cm(&[enclosure])).expect("write");
        let out = dir.path().join("prepared");
        let o =
            ntm(&["scene", "prepare", "--env", path(&obj), "--up-axis", "+y", "--units", "nu", "--out", path(&out)]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("no room for 8 agents")
                && e.contains("% of the flyable volume")
                && e.contains("Try fewer --agents"),
            "{e}"
        );
        assert!(!out.join("data").exists(), "nothing was generated");
    }
}

/// `ntm scene …`
mod scene {
    use ntm_common::{ExactSdf, Point, Scene};

    use super::*;

    #[test]
    fn list_and_info() {
        let o = ntm(&["scene", "list"]);
        assert!(o.status.success());
        let out = stdout(&o);
        for name in ["stonehenge", "ice_forest", "building_forest"] {
            assert!(out.contains(name), "{out}");
        }
        let o = ntm(&["scene", "info", "--env", "building_forest", "--json"]);
        assert!(o.status.success(), "{}", stderr(&o));
        let info: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        assert_eq!(info["obstacles"], 60);
        let scene = Scene::builtin("building_forest").expect("scene");
        assert_eq!(info["vertices"], scene.mesh.vertices.len());
        assert_eq!(info["fingerprint"], scene.fingerprint());
        let o = ntm(&["scene", "info", "--env", "stonehenge"]);
        assert!(stdout(&o).contains("obstacles    24"), "{}", stdout(&o));
    }

    #[test]
    fn sdf_matches_the_library_and_keeps_the_line_order() {
        let dir = tempfile::tempdir().expect("tempdir");
        let points = [[0.0f32, 0.0, 0.2], [0.27, 0.1, 0.1], [-0.9, 0.9, 0.9], [0.5, -0.25, 0.0]];
        let csv: String = points.iter().map(|p| format!("{},{},{}\n", p[0], p[1], p[2])).collect();
        let (input, output) = (dir.path().join("in.csv"), dir.path().join("out.csv"));
        std::fs::write(&input, format!("x,y,z\n{csv}")).expect("write");
        let o = ntm(&["scene", "sdf", "--env", "stonehenge", "--points", path(&input), "--out", path(&output)]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&output).expect("output");
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("sdf"), "a header in, a header out");
        let sdf = ExactSdf::new(&Scene::builtin("stonehenge").expect("scene").mesh).expect("sdf");
        let got: Vec<f32> = lines.map(|l| l.parse().expect("number")).collect();
        assert_eq!(got.len(), points.len());
        for (p, d) in points.iter().zip(&got) {
            assert_eq!(*d, sdf.distance(&Point::from(*p)));
        }
        assert!(got[1] < 0.0, "the second point is inside a standing stone");
    }

    #[test]
    fn bad_csv_is_a_clear_error_and_writes_nothing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cases = [
            ("0,0,0.5\n0.1,0.2\n", "line 2: expected 3 fields"),
            ("0,0,0.5\n0.1,zero,0.3\n", "line 2: \"zero\" is not a number"),
            ("NaN,0,0.5\n", "line 1: \"NaN\" is not a finite number"),
            ("0,0,inf\n", "is not a finite number"),
            ("0,0,0,0\n", "expected 3 fields"),
        ];
        for (k, (content, expected)) in cases.iter().enumerate() {
            let (input, output) = (dir.path().join(format!("in{k}.csv")), dir.path().join(format!("out{k}.csv")));
            std::fs::write(&input, content).expect("write");
            let o = ntm(&["scene", "sdf", "--env", "ice_forest", "--points", path(&input), "--out", path(&output)]);
            assert_eq!(o.status.code(), Some(1), "{content:?}");
            assert!(stderr(&o).contains(expected), "{content:?}: {}", stderr(&o));
            assert!(!output.exists(), "no output on failure");
        }
        let o = ntm(&["scene", "sdf", "--env", "ice_forest", "--points", "/no/such.csv", "--out", "/tmp/x.csv"]);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("cannot open /no/such.csv"), "{}", stderr(&o));
    }

    #[test]
    fn export_then_use_the_file_as_env() {
        let dir = tempfile::tempdir().expect("tempdir");
        let obj = dir.path().join("bf.obj");
        let o = ntm(&["scene", "export", "--env", "building_forest", "--out", path(&obj)]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = ntm(&["scene", "info", "--env", path(&obj), "--json"]);
        assert!(o.status.success(), "{}", stderr(&o));
        let info: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        assert_eq!(info["obstacles"], 60);
        assert_eq!(info["source"]["kind"], "imported");
        assert!(info["source"]["normalization"]["scale"].as_f64().expect("scale") > 0.0);
    }

    #[test]
    fn an_open_y_up_mesh_in_centimetres_reads_the_same_through_its_manifest() {
        let dir = tempfile::tempdir().expect("tempdir");
        let obj = dir.path().join("site.obj");
        std::fs::write(&obj, y_up_obj_cm(&[floorless_box_cm([0.0, 0.0], 400.0, 300.0)])).expect("write");
        let info = |args: &[&str]| -> serde_json::Value {
            let o = ntm(&[&["scene", "info", "--json"], args].concat());
            assert!(o.status.success(), "{}", stderr(&o));
            serde_json::from_slice(&o.stdout).expect("json")
        };
        let flagged = info(&["--env", path(&obj), "--up-axis", "+y", "--units", "cm", "--maps"]);
        assert_eq!(flagged["sign"], "generalized winding number");
        assert_eq!(flagged["source"]["options"]["up_axis"], "+y");
        assert_eq!(flagged["source"]["options"]["units"], "cm");
        // 4 m across → 1.8 nu; 3 m high → 1.35 nu, the ceiling 1.25 × that.
        let m_per_nu = flagged["metres_per_unit"].as_f64().expect("scale");
        assert!((m_per_nu - 4.0 / 1.8).abs() < 1e-4, "{m_per_nu}");
        let top = flagged["flyable_volume_nu"]["max"][2].as_f64().expect("ceiling");
        assert!((top - 1.25 * 1.35).abs() < 1e-4, "{top}");
        let free = flagged["maps"]["free_fraction"].as_f64().expect("maps");
        assert!(free > 0.1 && free < 0.9, "the box's inside is no free space: {free}");
        // Read z-up in metres, the same file is another scene: another fingerprint.
        let plain = info(&["--env", path(&obj)]);
        assert_ne!(plain["fingerprint"], flagged["fingerprint"]);
        let manifest = dir.path().join("scene.json");
        let o = ntm(&[
            "scene",
            "manifest",
            "--env",
            path(&obj),
            "--up-axis",
            "y",
            "--units",
            "cm",
            "--out",
            path(&manifest),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&manifest).expect("manifest");
        assert!(text.contains("\"mesh\": \"site.obj\""), "the mesh is named relative to the manifest: {text}");
        let through = info(&["--env", path(&manifest)]);
        assert_eq!(through["fingerprint"], flagged["fingerprint"]);
    }

    #[test]
    fn render_writes_a_png() {
        let dir = tempfile::tempdir().expect("tempdir");
        let png = dir.path().join("scene.png");
        let o = ntm(&["scene", "render", "--env", "ice_forest", "--out", path(&png)]);
        assert!(o.status.success(), "{}", stderr(&o));
        let bytes = std::fs::read(&png).expect("png");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(bytes.len() > 20_000, "a real picture, not a blank: {} bytes", bytes.len());
    }

    #[test]
    fn unknown_scenes_and_bad_meshes_are_clear_errors() {
        let o = ntm(&["scene", "info", "--env", "atlantis"]);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("unknown scene 'atlantis'"), "{}", stderr(&o));
        let dir = tempfile::tempdir().expect("tempdir");
        // A pole: every triangle on one vertical line, no horizontal extent.
        let bad = dir.path().join("pole.obj");
        std::fs::write(&bad, "v 0 0 0\nv 0 0 1\nv 0 0 2\nf 1 2 3\n").expect("write");
        let o = ntm(&["scene", "render", "--env", path(&bad), "--out", path(&dir.path().join("x.png"))]);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("no horizontal extent") && stderr(&o).contains("--up-axis"), "{}", stderr(&o));
        let o = ntm(&["scene", "info"]);
        assert_eq!(o.status.code(), Some(2), "usage errors exit 2");
        for (flag, value) in [("--up-axis", "w"), ("--units", "furlongs"), ("--units", "-3")] {
            let o = ntm(&["scene", "info", "--env", path(&bad), flag, value]);
            assert_eq!(o.status.code(), Some(2), "{flag} {value}: {}", stderr(&o));
            assert!(stderr(&o).contains(value), "the error names the value: {}", stderr(&o));
        }
    }
}

/// `ntm generate`, `ntm train`, `ntm eval`, `ntm plan`
mod pipeline {
    use super::*;

    #[test]
    fn generate_train_eval_plan_end_to_end() {
        let dir = tempfile::tempdir().expect("tempdir");
        let data = dir.path().join("data");
        let o = ntm(&[
            "generate",
            "--env",
            "stonehenge",
            "--agents",
            "2",
            "--count",
            "40",
            "--split",
            "0.5,0.25,0.25",
            "--seed",
            "3",
            "--out",
            path(&data),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let meta: serde_json::Value =
            serde_json::from_slice(&std::fs::read(data.join("meta.json")).expect("meta")).expect("json");
        assert_eq!(
            (meta["counts"]["train"].as_u64(), meta["counts"]["val"].as_u64(), meta["counts"]["test"].as_u64()),
            (Some(20), Some(10), Some(10))
        );
        let o = ntm(&[
            "generate",
            "--env",
            "stonehenge",
            "--agents",
            "2",
            "--count",
            "40",
            "--split",
            "0.5,0.5,0.5",
            "--out",
            path(&dir.path().join("bad")),
        ]);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("sum to 1"), "{}", stderr(&o));

        let model = dir.path().join("model");
        for (flag, value, says) in [
            ("--lambdas", "1,2,3", "four finite weights"),
            ("--lambdas", "1,nan,1,1", "four finite weights"),
            ("--margin-nu", "0.9", "--margin-nu must lie"),
            ("--coordination-share", "0.8", "--coordination-share must lie"),
            ("--coordination-share", "0.5", "generated without --proposals"),
            ("--lambda-kin", "nan", "--lambda-kin must be"),
            ("--smooth-bound-nu", "0", "--smooth-bound-nu must be"),
        ] {
            let o = ntm(&["train", "--data", path(&data), "--out", path(&model), flag, value]);
            assert_eq!(o.status.code(), Some(1), "{flag} {value}: {}", stderr(&o));
            assert!(stderr(&o).contains(says), "{flag} {value}: {}", stderr(&o));
            assert!(!model.exists(), "a refused run writes nothing");
        }
        let o = ntm(&["train", "--data", path(&data), "--out", path(&model), "--env-samples", "0"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        let o = ntm(&[
            "train",
            "--data",
            path(&data),
            "--out",
            path(&model),
            "--epochs",
            "1",
            "--lambdas",
            "1,20,10,0.2",
            "--env-samples",
            "2",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let weights = model.join("model.safetensors");
        let info: serde_json::Value =
            serde_json::from_slice(&std::fs::read(model.join("model.json")).expect("json")).expect("parse");
        assert_eq!(info["env"], "stonehenge");
        assert_eq!(info["epochs_done"], 1);
        assert_eq!(info["train"]["env_samples_per_segment"], 2);
        assert!(info["command"].as_str().expect("command").contains("train"));
        assert_eq!(info["dataset_sha256"].as_str().expect("hash").len(), 64);

        let (report, out) = (dir.path().join("report.json"), dir.path().join("pred"));
        let o = ntm(&[
            "eval",
            "--env",
            "stonehenge",
            "--model",
            path(&weights),
            "--data",
            path(&data),
            "--refine",
            "3",
            "--out",
            path(&report),
            "--write-trajectories",
            path(&out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).expect("report")).expect("json");
        for part in ["raw", "refined"] {
            for mode in ["waypoints", "continuous"] {
                let ecr = r[part][mode]["ecr"].as_f64().expect("ecr");
                assert!((0.0..=1.0).contains(&ecr));
            }
        }
        assert_eq!(r["refined"]["collisions_among_valid"], 0);
        assert_eq!(r["ground_truth"]["continuous"]["ecr"], 0.0);
        let raw = ntm_models::dataset::read_split(&out, "raw").expect("raw");
        let refined = ntm_models::dataset::read_split(&out, "refined").expect("refined");
        assert_eq!((raw.instances.len(), refined.instances.len()), (10, 10));
        assert_eq!(r["inputs"], "lines");
        let o = ntm(&[
            "eval",
            "--env",
            "stonehenge",
            "--model",
            path(&weights),
            "--data",
            path(&data),
            "--inputs",
            "proposals",
            "--out",
            path(&report),
        ]);
        assert_eq!(o.status.code(), Some(1), "no proposals in this dataset");
        assert!(stderr(&o).contains("generated without --proposals"), "{}", stderr(&o));

        // Coordination mode: a mixed dataset with its independent A* paths, training on a
        // coordinator's proposals, evaluation given those paths.
        let mixed = dir.path().join("mixed");
        let o = ntm(&[
            "generate",
            "--env",
            "stonehenge",
            "--agents",
            "2",
            "--count",
            "40",
            "--split",
            "0.5,0.25,0.25",
            "--seed",
            "4",
            "--family",
            "mixed",
            "--proposals",
            "--out",
            path(&mixed),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let coordinated = dir.path().join("coordinated");
        let o = ntm(&[
            "train",
            "--data",
            path(&mixed),
            "--out",
            path(&coordinated),
            "--epochs",
            "1",
            "--coordination-share",
            "0.7",
            "--lambda-kin",
            "5",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let info: serde_json::Value =
            serde_json::from_slice(&std::fs::read(coordinated.join("model.json")).expect("json")).expect("parse");
        assert_eq!(info["train"]["coordination_share"], 0.7);
        assert_eq!(info["train"]["lambda_kin"], 5.0);
        let o = ntm(&[
            "eval",
            "--env",
            "stonehenge",
            "--model",
            path(&coordinated.join("model.safetensors")),
            "--data",
            path(&mixed),
            "--inputs",
            "proposals",
            "--out",
            path(&report),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).expect("report")).expect("json");
        assert_eq!((r["inputs"].as_str(), r["fleets"].as_u64()), (Some("proposals"), Some(10)));
        let input_icr = r["input"]["continuous"]["icr"].as_f64().expect("the inputs' ICR");
        assert!((0.0..=1.0).contains(&input_icr), "{input_icr}");

        // Trained on fleets of 2, the model plans at most 2 until measured on larger ones.
        assert_eq!(info["n_max"], 2, "n_max is the training fleets' size");
        let plan = dir.path().join("plan.safetensors");
        let plan_for = |agents: &str| {
            ntm(&[
                "plan",
                "--env",
                "stonehenge",
                "--model",
                path(&weights),
                "--agents",
                agents,
                "--seed",
                "1",
                "--refine",
                "5",
                "--out",
                path(&plan),
            ])
        };
        let o = plan_for("2");
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("passed the safety gate"), "{}", stdout(&o));
        let o = plan_for("3");
        assert_eq!(o.status.code(), Some(1), "more agents than the model's n_max");
        assert!(stderr(&o).contains("between 1 and 2"), "{}", stderr(&o));
        // Measured on fleets of 3 (`ntm eval --record`), it plans 3.
        let three = dir.path().join("three");
        let o = ntm(&[
            "generate",
            "--env",
            "stonehenge",
            "--agents",
            "3",
            "--count",
            "4",
            "--split",
            "0,0,1",
            "--seed",
            "5",
            "--out",
            path(&three),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = ntm(&[
            "eval",
            "--env",
            "stonehenge",
            "--model",
            path(&weights),
            "--data",
            path(&three),
            "--out",
            path(&report),
            "--record",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let info: serde_json::Value =
            serde_json::from_slice(&std::fs::read(model.join("model.json")).expect("json")).expect("parse");
        assert_eq!(info["n_max"], 3, "{info}");
        let measured = &info["measured"][0];
        assert_eq!((measured["agents"].as_u64(), measured["fleets"].as_u64()), (Some(3), Some(4)), "{measured}");
        assert_eq!(measured["dataset_sha256"].as_str().map(str::len), Some(64));
        let o = plan_for("3");
        assert!(o.status.success(), "{}", stderr(&o));
        let o = plan_for("9");
        assert_eq!(o.status.code(), Some(1), "more agents than the model was measured at");
        let o = ntm(&["plan", "--env", "ice_forest", "--model", path(&weights), "--agents", "2", "--out", path(&plan)]);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("trained on scene 'stonehenge'"), "{}", stderr(&o));
    }
}

/// The bundled weights.
mod bundled {
    use super::*;

    #[test]
    fn plan_loads_the_bundled_model_by_default_and_says_when_there_is_none() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("plan.safetensors");
        let o = ntm(&[
            "plan",
            "--env",
            "building_forest",
            "--agents",
            "8",
            "--seed",
            "2",
            "--refine",
            "10",
            "--out",
            path(&out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let data = ntm_models::dataset::read_split(dir.path(), "plan").expect("plan file");
        assert_eq!(data.instances[0].trajectories.len(), 8);
        for env in ["ice_forest", "stonehenge"] {
            let o = ntm(&["plan", "--env", env, "--agents", "8", "--seed", "3", "--out", path(&out)]);
            assert!(o.status.success(), "{env}: {}", stderr(&o));
        }
        // An imported mesh has no bundled model.
        let mesh = dir.path().join("hills.obj");
        assert!(ntm(&["scene", "export", "--env", "stonehenge", "--out", path(&mesh)]).status.success());
        let o = ntm(&["plan", "--env", path(&mesh), "--agents", "8", "--out", path(&out)]);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("no bundled weights for"), "{}", stderr(&o));
    }
}

/// `ntm coordinate`: fleets of one's own, in a file with the three tensors alone.
mod coordinate {
    use super::*;

    /// `fleets` (per fleet, per agent: start, goal) as straight lines of `waypoints` rows
    /// over `duration_s`, in a safetensors file with `starts`, `goals` and `trajectories`
    /// only (no metadata).
    fn write_lines(path: &Path, fleets: &[Vec<([f32; 3], [f32; 3])>], waypoints: usize, duration_s: f32) {
        use safetensors::tensor::{Dtype, TensorView};
        let (m, n) = (fleets.len(), fleets[0].len());
        let bytes = |v: Vec<f32>| v.into_iter().flat_map(f32::to_le_bytes).collect::<Vec<u8>>();
        let starts = bytes(fleets.iter().flatten().flat_map(|(s, _)| *s).collect());
        let goals = bytes(fleets.iter().flatten().flat_map(|(_, g)| *g).collect());
        let rows = fleets
            .iter()
            .flatten()
            .flat_map(|(s, g)| {
                (0..waypoints).flat_map(move |j| {
                    let f = j as f32 / (waypoints - 1) as f32;
                    [f * duration_s, s[0] + (g[0] - s[0]) * f, s[1] + (g[1] - s[1]) * f, s[2] + (g[2] - s[2]) * f]
                })
            })
            .collect();
        let trajectories = bytes(rows);
        let tensors = [
            ("starts", TensorView::new(Dtype::F32, vec![m, n, 3], &starts).expect("view")),
            ("goals", TensorView::new(Dtype::F32, vec![m, n, 3], &goals).expect("view")),
            ("trajectories", TensorView::new(Dtype::F32, vec![m, n, waypoints, 4], &trajectories).expect("view")),
        ];
        std::fs::write(path, safetensors::tensor::serialize(tensors, None).expect("serialize")).expect("write");
    }

    /// The number after `label` in the summary line (the first one).
    fn figure(line: &str, label: &str) -> f64 {
        let rest = &line[line.find(label).unwrap_or_else(|| panic!("{label} in {line}")) + label.len()..];
        let word = rest.split_whitespace().next().map(|x| x.trim_end_matches([',', ';']));
        word.and_then(|x| x.parse().ok()).unwrap_or_else(|| panic!("{label} in {line}"))
    }

    #[test]
    fn conflicting_fleets_of_ones_own_are_de_conflicted_and_gated() {
        let dir = tempfile::tempdir().expect("tempdir");
        let input = dir.path().join("conflicts.safetensors");
        let z = 0.4;
        // Two head-on swaps side by side, and four drones meeting at the centre at once:
        // every agent is in conflict (input ICR 1). 17 waypoints over 20 s: not the model's grid.
        let swaps = vec![
            ([-0.6, -0.3, z], [0.6, -0.3, z]),
            ([0.6, -0.3, z], [-0.6, -0.3, z]),
            ([-0.6, 0.3, z], [0.6, 0.3, z]),
            ([0.6, 0.3, z], [-0.6, 0.3, z]),
        ];
        let cross = vec![
            ([-0.5, -0.5, z], [0.5, 0.5, z]),
            ([0.5, -0.5, z], [-0.5, 0.5, z]),
            ([0.5, 0.5, z], [-0.5, -0.5, z]),
            ([-0.5, 0.5, z], [0.5, -0.5, z]),
        ];
        write_lines(&input, &[swaps, cross], 17, 20.0);
        let out = dir.path().join("coordinated.safetensors");
        let o =
            ntm(&["coordinate", "--env", "stonehenge", "--input", path(&input), "--refine", "10", "--out", path(&out)]);
        assert!(o.status.success(), "{}", stderr(&o));
        let line = stdout(&o);
        assert!(line.starts_with("2 fleets of 4 agents"), "{line}");
        assert_eq!(figure(&line, "ICR input "), 1.0, "every input agent conflicts: {line}");
        let refined_icr = figure(&line, "refined(10) ");
        assert!(refined_icr < 1.0, "the network and the optimizer resolve conflicts: {line}");
        let read = ntm_models::dataset::read_split(dir.path(), "coordinated").expect("the output reads as a split");
        assert_eq!(read.instances.len(), 2);
        assert!(read.instances.iter().all(|i| i.trajectories.len() == 4));
        assert_eq!(read.info["split"], "coordinate");
        let bytes = std::fs::read(&out).expect("out");
        let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
        let valid = st.tensor("valid").expect("valid");
        assert_eq!(valid.shape(), &[2, 4]);
        let passed =
            valid.data().chunks_exact(4).filter(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) == 1.0).count();
        assert!(line.contains(&format!("{passed}/8 passed the safety gate")), "{line}");
    }

    #[test]
    fn bad_input_is_refused_with_its_reason() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("out.safetensors");
        let run =
            |input: &Path| ntm(&["coordinate", "--env", "stonehenge", "--input", path(input), "--out", path(&out)]);
        // Not a safetensors file.
        let junk = dir.path().join("junk.safetensors");
        std::fs::write(&junk, b"not tensors").expect("write");
        let o = run(&junk);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("reading the --input fleets"), "{}", stderr(&o));
        // A fleet larger than the bundled model's n_max.
        let big = dir.path().join("big.safetensors");
        let agents: Vec<_> =
            (0..65).map(|k| ([-0.9 + 0.02 * k as f32, -0.6, 0.4], [-0.9 + 0.02 * k as f32, 0.6, 0.4])).collect();
        write_lines(&big, &[agents], 5, 10.0);
        let o = run(&big);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("n_max"), "{}", stderr(&o));
        // Time running backwards in one trajectory.
        let backwards = dir.path().join("backwards.safetensors");
        write_lines(&backwards, &[vec![([0.0, 0.0, 0.4], [0.1, 0.0, 0.4])]], 3, -5.0);
        let o = run(&backwards);
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("fleet 0"), "{}", stderr(&o));
        assert!(!out.exists(), "nothing written for bad input");
    }
}

/// `ntm bench --quick`: a smoke run (sanity of the tables, not speed).
mod bench {
    use super::*;

    #[test]
    fn quick_bench_writes_sane_tables() {
        let dir = tempfile::tempdir().expect("tempdir");
        let o = ntm(&["bench", "--quick", "--out", path(dir.path())]);
        assert!(o.status.success(), "{}", stderr(&o));
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("report.json")).expect("report.json")).expect("json");
        let md = std::fs::read_to_string(dir.path().join("report.md")).expect("report.md");
        let tables = report["table4"].as_array().expect("table 4");
        assert_eq!(tables.len(), 3, "one table per scene");
        for t in tables {
            assert!(t["fleets"].as_u64().expect("fleets") > 0);
            let rows = t["rows"].as_array().expect("rows");
            assert_eq!(rows.len(), 6, "ground truth and five methods");
            for r in rows {
                for mode in ["waypoints", "continuous"] {
                    for metric in ["ecr", "icr"] {
                        let v = r[mode][metric].as_f64().expect("metric");
                        assert!((0.0..=1.0).contains(&v), "{} {mode} {metric} = {v}", r["method"]);
                    }
                }
            }
            // The ground truth is clean by construction. (The NTM rows count every agent,
            // the gate's failures too; that the agents the gate passes are clean is the
            // eval test's independent recount.)
            assert_eq!(rows[0]["continuous"]["ecr"].as_f64(), Some(0.0));
            assert_eq!(rows[0]["continuous"]["icr"].as_f64(), Some(0.0));
            assert!(rows[5]["method"].as_str().expect("name").starts_with("NTM + 10"));
            assert!(rows[5]["ct_s"]["p50"].as_f64().expect("ct") > 0.0);
        }
        let table5 = report["table5"].as_array().expect("table 5");
        assert_eq!(table5.len(), 3);
        // Quality at every size (1, 8, 64: the bundled model was measured at 64, its
        // `.json` says so), on ground truth of that size: clean by construction; the raw
        // network's rates are rates.
        for row in table5 {
            let quality = row["quality"].as_array().expect("quality");
            assert_eq!(quality.len(), 3, "{row}");
            assert_eq!(quality[0]["method"], "ground truth");
            assert_eq!(quality[0]["continuous"]["icr"].as_f64(), Some(0.0));
            assert_eq!(quality[0]["continuous"]["ecr"].as_f64(), Some(0.0));
            let icr = quality[1]["continuous"]["icr"].as_f64().expect("raw icr");
            assert!((0.0..=1.0).contains(&icr) && row["fleets"].as_u64() > Some(0), "{row}");
        }
        assert!(md.contains("| 64 | 3 |"), "the 64-agent row with its fleets:\n{md}");
        let single = report["table3"]["rows"].as_array().expect("table 3");
        assert_eq!(single.len(), 5, "ground truth, A*, NeRF-Nav-like, NTM raw and refined");
        let ablation = report["table7"]["rows"].as_array().expect("table 7");
        let names: Vec<&str> = ablation.iter().map(|r| r["method"].as_str().expect("name")).collect();
        assert_eq!(
            names[..4],
            ["ground truth", "NTM + 0 refinement steps", "NTM + 5 refinement steps", "NTM + 10 refinement steps"]
        );
        // The paper-faithful network's rows follow: its checkpoint is bundled
        // (models/weights/building_forest-agents8-full_attention.*), so they must be there.
        assert!(names.len() > 4, "the full-attention rows are missing: {names:?}");
        assert!(names[4..].iter().all(|n| n.starts_with("full attention")), "{names:?}");
        let coordination = report["table6"]["rows"].as_array().expect("table 6");
        // The coordination model is bundled (models/weights/building_forest-agents8-coordination.*),
        // so its two rows follow the default model's.
        assert_eq!(coordination.len(), 6, "ground truth, before, after raw and refined for each model");
        assert!(report["table6"]["fleets"].as_u64() > Some(0), "conflicting fleets were found");
        assert!(coordination[1]["continuous"]["icr"].as_f64().expect("icr") > 0.0, "the inputs conflict");
        let clearing = report["clearing"].as_array().expect("the clearing rows");
        assert_eq!(clearing.len(), 3, "the optimizer alone, each network first");
        for row in clearing {
            assert_eq!(row["fleets"], report["table6"]["fleets"], "the same inputs");
            let steps = &row["steps"];
            assert!(steps["p50"].as_f64() <= Some(600.0) && steps["n"] == row["fleets"], "{row}");
        }
        for png in ["trajectories-building_forest.png", "metrics-stonehenge.png", "ct_vs_agents.png"] {
            let bytes = std::fs::read(dir.path().join(png)).expect(png);
            assert!(bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"), "{png} is a picture");
        }
        for heading in [
            "## Table 3",
            "## Table 4 — building_forest",
            "## Table 5",
            "## Table 6",
            "### Beside Table 6",
            "## Table 7",
        ] {
            assert!(md.contains(heading), "{heading} in report.md");
        }
    }
}

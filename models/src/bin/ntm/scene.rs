//! `ntm scene …`: list, info, export, sdf, render. `--env` takes a built-in scene name
//! or a mesh file path (OBJ, STL, PLY) everywhere.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Subcommand;
use ntm_common::scene::{BUILTIN_SCENES, SceneSource};
use ntm_common::{ExactSdf, Point, Scene};

#[derive(Debug, Subcommand)]
pub enum SceneCommand {
    /// List the built-in scenes.
    List,
    /// Describe a scene: obstacles, vertices, flyable volume, fingerprint.
    Info {
        /// A built-in scene name or a mesh file.
        #[arg(long)]
        env: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Write a scene's obstacles as a Wavefront OBJ (scene frame, normalized units).
    Export {
        /// A built-in scene name or a mesh file.
        #[arg(long)]
        env: String,
        /// The OBJ file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Exact signed distance (nu, negative inside) of the points of a CSV file.
    Sdf {
        /// A built-in scene name or a mesh file.
        #[arg(long)]
        env: String,
        /// Input: one `x,y,z` per line (scene frame, nu); an `x,y,z` header line is allowed.
        #[arg(long)]
        points: PathBuf,
        /// Output: one signed distance per input point, in order.
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw a scene (top and perspective views) to a PNG, optionally with a fleet from a dataset.
    Render {
        /// A built-in scene name or a mesh file.
        #[arg(long)]
        env: String,
        /// The PNG file to write.
        #[arg(long)]
        out: PathBuf,
        /// A dataset split (`DIR/test.safetensors`, ...) whose fleets to draw over the scene.
        #[arg(long)]
        trajectories: Option<PathBuf>,
        /// Which fleet of `--trajectories` to draw.
        #[arg(long, default_value_t = 0, requires = "trajectories")]
        index: usize,
    },
}

pub fn run(cmd: SceneCommand) -> anyhow::Result<()> {
    match cmd {
        SceneCommand::List => {
            for name in BUILTIN_SCENES {
                let s = load(name)?;
                println!("{name:<16} {:>3} obstacles {:>6} vertices", s.obstacle_count(), s.mesh.vertices.len());
            }
            Ok(())
        }
        SceneCommand::Info { env, json } => info(&load(&env)?, json),
        SceneCommand::Export { env, out } => {
            load(&env)?.export_obj(&out)?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
        SceneCommand::Sdf { env, points, out } => sdf(&load(&env)?, &points, &out),
        SceneCommand::Render { env, out, trajectories, index } => {
            let fleet = match trajectories {
                None => Vec::new(),
                Some(path) => fleet_from_split(&path, index)?,
            };
            ntm_render::render_png(&load(&env)?, &fleet, &out)?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
    }
}

/// Fleet `index` of a dataset split file.
fn fleet_from_split(path: &Path, index: usize) -> anyhow::Result<Vec<ntm_common::Trajectory>> {
    let (dir, split) = match (path.parent(), path.file_stem().and_then(|s| s.to_str())) {
        (Some(dir), Some(split)) => (dir, split),
        _ => bail!("{}: expected DIR/<split>.safetensors", path.display()),
    };
    let data = ntm_models::dataset::read_split(dir, split)?;
    let Some(instance) = data.instances.get(index) else {
        bail!("{} holds {} fleets; --index {index} is out of range", path.display(), data.instances.len());
    };
    Ok(instance.ground_truth().context("a stored trajectory is invalid")?.trajectories)
}

fn load(env: &str) -> anyhow::Result<Scene> {
    Scene::load(env).with_context(|| format!("cannot load scene '{env}'"))
}

fn info(scene: &Scene, json: bool) -> anyhow::Result<()> {
    let b = &scene.bounds;
    let normalization = match &scene.source {
        SceneSource::Builtin => None,
        SceneSource::Imported { normalization, .. } => Some(*normalization),
    };
    if json {
        let report = serde_json::json!({
            "name": scene.name,
            "source": scene.source,
            "obstacles": scene.obstacle_count(),
            "vertices": scene.mesh.vertices.len(),
            "triangles": scene.mesh.triangles.len(),
            "flyable_volume_nu": { "min": [b.min.x, b.min.y, b.min.z], "max": [b.max.x, b.max.y, b.max.z] },
            "metres_per_unit": scene.metres_per_unit,
            "fingerprint": scene.fingerprint(),
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let kind = if normalization.is_some() { "imported" } else { "built-in" };
    println!("scene        {} ({kind})", scene.name);
    println!("obstacles    {}", scene.obstacle_count());
    println!("vertices     {}", scene.mesh.vertices.len());
    println!("triangles    {}", scene.mesh.triangles.len());
    println!(
        "flyable      x [{}, {}]  y [{}, {}]  z [{}, {}] nu (scene frame: z up, ground at z = 0)",
        b.min.x, b.max.x, b.min.y, b.max.y, b.min.z, b.max.z
    );
    println!("scale        {} m per nu", scene.metres_per_unit);
    if let Some(n) = normalization {
        println!("normalized   p_scene = {} * p_file + {:?}", n.scale, n.translation);
    }
    println!("fingerprint  {}", scene.fingerprint());
    Ok(())
}

/// Reads `x,y,z` rows; returns the points and whether the file had a header line.
fn read_points(path: &Path) -> anyhow::Result<(Vec<Point>, bool)> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut reader = csv::ReaderBuilder::new().has_headers(false).flexible(true).trim(csv::Trim::All).from_reader(file);
    let mut points = Vec::new();
    let mut header = false;
    for (k, record) in reader.records().enumerate() {
        let record = record.with_context(|| format!("{}: not readable as CSV", path.display()))?;
        let line = record.position().map_or(k as u64 + 1, csv::Position::line);
        let fields: Vec<&str> = record.iter().collect();
        if k == 0 && fields.iter().map(|f| f.to_ascii_lowercase()).eq(["x", "y", "z"]) {
            header = true;
            continue;
        }
        if fields.len() != 3 {
            bail!("{} line {line}: expected 3 fields x,y,z, found {}: {:?}", path.display(), fields.len(), fields);
        }
        let mut xyz = [0f32; 3];
        for (i, f) in fields.iter().enumerate() {
            let v: f32 = f.parse().with_context(|| format!("{} line {line}: {f:?} is not a number", path.display()))?;
            if !v.is_finite() {
                bail!("{} line {line}: {f:?} is not a finite number", path.display());
            }
            xyz[i] = v;
        }
        points.push(Point::from(xyz));
    }
    Ok((points, header))
}

fn sdf(scene: &Scene, points_path: &Path, out: &Path) -> anyhow::Result<()> {
    let (points, header) = read_points(points_path)?;
    let sdf = ExactSdf::new(&scene.mesh).with_context(|| format!("scene '{}' has no signed distance", scene.name))?;
    let distances = sdf.distance_batch(&points);
    // Written beside the target and renamed, so that a failure leaves no half file.
    let tmp = out.with_extension("partial");
    let write = || -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        if header {
            writeln!(w, "sdf")?;
        }
        for d in &distances {
            writeln!(w, "{d:?}")?;
        }
        w.flush()?;
        std::fs::rename(&tmp, out)
    };
    write().with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!("wrote {} signed distances to {}", distances.len(), out.display());
    Ok(())
}

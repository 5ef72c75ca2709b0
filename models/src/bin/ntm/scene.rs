//! `ntm scene …`: list, info, export, sdf, render, manifest. `--env` takes a built-in
//! scene name, a scene manifest (`.json`) or a mesh file path (OBJ, STL, PLY) everywhere;
//! here a mesh file is read with `--up-axis` and `--units`.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use ntm_common::scene::{BUILTIN_SCENES, ImportOptions, SceneSource, Units, UpAxis};
use ntm_common::site::Wgs84;
use ntm_common::{ExactSdf, Point, Scene};

/// A scene and, for a mesh file, how to read it.
#[derive(Debug, Args)]
pub struct EnvArgs {
    /// A built-in scene name, a scene manifest (.json) or a mesh file (OBJ, STL, PLY).
    #[arg(long)]
    pub env: String,
    /// The mesh file's up axis: x, y or z, optionally signed (+y for most CAD and game
    /// exports). Ignored for built-in scenes and manifests (a manifest has its own).
    #[arg(long, default_value = "+z")]
    pub up_axis: UpAxis,
    /// The mesh file's units: m, cm, mm, a number of metres per file unit, or nu (the
    /// file is already in the scene frame and is taken as it is).
    #[arg(long, default_value = "m")]
    pub units: Units,
    /// Where the site frame's origin lies on Earth: LAT,LON,ALT (degrees, degrees, metres
    /// above the WGS84 ellipsoid); overrides a manifest's `geo_origin`.
    #[arg(long, value_name = "LAT,LON,ALT", allow_hyphen_values = true)]
    pub geo_origin: Option<Wgs84>,
}

impl EnvArgs {
    /// The options a mesh file is read with.
    pub fn options(&self) -> ImportOptions {
        ImportOptions { up_axis: self.up_axis, units: self.units }
    }

    /// Loads the scene, anchored at `--geo-origin` when given.
    pub fn load(&self) -> anyhow::Result<Scene> {
        let scene = Scene::load_with(&self.env, &self.options())
            .with_context(|| format!("cannot load scene '{}'", self.env))?;
        Ok(Scene { geo_origin: self.geo_origin.or(scene.geo_origin), ..scene })
    }
}

#[derive(Debug, Subcommand)]
pub enum SceneCommand {
    /// List the built-in scenes.
    List,
    /// Describe a scene: obstacles, vertices, flyable volume, fingerprint.
    Info {
        #[command(flatten)]
        env: EnvArgs,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Also build the maps planning uses (the grid SDF and the occupancy grid) and
        /// state their size, build times and the process's peak memory.
        #[arg(long)]
        maps: bool,
    },
    /// Write a scene's obstacles as a Wavefront OBJ (scene frame, normalized units).
    Export {
        #[command(flatten)]
        env: EnvArgs,
        /// The OBJ file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Exact signed distance (nu, negative inside) of the points of a CSV file.
    Sdf {
        #[command(flatten)]
        env: EnvArgs,
        /// Input: one `x,y,z` per line (scene frame, nu); an `x,y,z` header line is allowed.
        #[arg(long)]
        points: PathBuf,
        /// Output: one signed distance per input point, in order.
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw a scene (top and perspective views) to a PNG, optionally with a fleet from a dataset.
    Render {
        #[command(flatten)]
        env: EnvArgs,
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
    /// From a mesh to a model in one command: import, ground truth (Alg. 3), training,
    /// evaluation on a held-out split; the checkpoint, its record and its report in the
    /// layout of models/weights/, beside a scene manifest.
    Prepare(crate::prepare::PrepareArgs),
    /// Write a scene manifest: a .json naming a mesh file with its up axis and units, which
    /// every `--env` (ntm, coordinator, agent-sim) then reads the same way.
    Manifest {
        #[command(flatten)]
        env: EnvArgs,
        /// The manifest to write (.json).
        #[arg(long)]
        out: PathBuf,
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
        SceneCommand::Info { env, json, maps } => info(&env, json, maps),
        SceneCommand::Export { env, out } => {
            env.load()?.export_obj(&out)?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
        SceneCommand::Sdf { env, points, out } => sdf(&env.load()?, &points, &out),
        SceneCommand::Render { env, out, trajectories, index } => {
            let fleet = match trajectories {
                None => Vec::new(),
                Some(path) => fleet_from_split(&path, index)?,
            };
            ntm_render::render_png(&env.load()?, &fleet, &out)?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
        SceneCommand::Manifest { env, out } => manifest(&env, &out),
        SceneCommand::Prepare(args) => crate::prepare::run(args),
    }
}

fn manifest(env: &EnvArgs, out: &Path) -> anyhow::Result<()> {
    if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) {
        bail!("--out {}: a scene manifest is a .json file", out.display());
    }
    let scene = env.load()?;
    let SceneSource::Imported { path, options, .. } = &scene.source else {
        bail!("--env {}: a built-in scene needs no manifest", env.env);
    };
    let mesh = std::path::absolute(path).with_context(|| format!("cannot resolve {path}"))?;
    let out_abs = std::path::absolute(out).with_context(|| format!("cannot resolve {}", out.display()))?;
    Scene::write_manifest(&out_abs, &mesh, options, scene.geo_origin)?;
    eprintln!("wrote {} (fingerprint {})", out.display(), scene.fingerprint());
    Ok(())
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

fn info(env: &EnvArgs, json: bool, maps: bool) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let scene = &env.load()?;
    let load_s = started.elapsed().as_secs_f64();
    let started = std::time::Instant::now();
    let sdf = ExactSdf::new(&scene.mesh).with_context(|| format!("scene '{}' has no signed distance", scene.name))?;
    let sdf_s = started.elapsed().as_secs_f64();
    let maps = if maps { Some(MapsInfo::build(scene, &sdf)?) } else { None };
    let b = &scene.bounds;
    let site = scene.site_frame();
    let corner = |p: Point| [p.x, p.y, p.z].map(f64::from);
    let (normalization, options) = match &scene.source {
        SceneSource::Builtin => (None, None),
        SceneSource::Imported { normalization, options, .. } => (Some(*normalization), Some(*options)),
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
            "site_frame": site,
            "flyable_volume_site_m": { "min": site.site_m_from_nu(corner(b.min)), "max": site.site_m_from_nu(corner(b.max)) },
            "sign": sdf.sign_source().to_string(),
            "load_s": load_s,
            "sdf_build_s": sdf_s,
            "maps": maps,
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
    let [lo, hi] = [b.min, b.max].map(|p| site.site_m_from_nu(corner(p)).map(|c| format!("{c:.2}")));
    println!(
        "site frame   x [{}, {}]  y [{}, {}]  z [{}, {}] m (x east, y north, z up; origin at nu {:?})",
        lo[0], hi[0], lo[1], hi[1], lo[2], hi[2], site.origin_nu
    );
    match site.geo_origin {
        Some(o) => println!(
            "geo origin   latitude {} deg, longitude {} deg, {} m above the WGS84 ellipsoid",
            o.latitude_deg, o.longitude_deg, o.altitude_m
        ),
        None => println!("geo origin   none (--geo-origin LAT,LON,ALT, or geo_origin in a manifest)"),
    }
    if let (Some(n), Some(o)) = (normalization, options) {
        println!("file frame   {} up, units {} (turned to z up, then normalized)", o.up_axis, o.units);
        println!("normalized   p_scene = {} * p_file + {:?}", n.scale, n.translation);
        println!("ground       the mesh's lowest point (its own ground plane, if it has one)");
        println!("ceiling      1.25 x the mesh's top, at least 0.1 nu above it");
    }
    println!("sign         {}", sdf.sign_source());
    println!("timing       loaded in {load_s:.2} s, exact SDF built in {sdf_s:.2} s");
    if let Some(m) = &maps {
        let [x, y, z] = m.grid_sdf_samples;
        println!(
            "grid SDF     {x} x {y} x {z} samples at {} nu ({:.3} m) in {:.2} s",
            m.grid_sdf_nu,
            m.grid_sdf_nu * scene.metres_per_unit,
            m.grid_sdf_s
        );
        let [x, y, z] = m.occupancy_cells;
        println!(
            "occupancy    {x} x {y} x {z} cells of {} nu, {:.1} % free, in {:.2} s",
            m.search_cell_nu,
            100.0 * m.free_fraction,
            m.occupancy_s
        );
        if let Some(mib) = m.peak_memory_mib {
            println!("memory       {mib:.0} MiB peak (resident)");
        }
    }
    println!("fingerprint  {}", scene.fingerprint());
    Ok(())
}

/// The maps planning builds for a scene (the grid SDF and occupancy grid every tool uses,
/// at the default safety distance), their sizes and build times.
#[derive(Debug, serde::Serialize)]
struct MapsInfo {
    /// Spacing of the grid SDF (nu).
    grid_sdf_nu: f32,
    /// Grid SDF samples along x, y, z.
    grid_sdf_samples: [usize; 3],
    /// Seconds to sample the grid SDF.
    grid_sdf_s: f64,
    /// Edge of an occupancy cell (nu).
    search_cell_nu: f32,
    /// Occupancy cells along x, y, z.
    occupancy_cells: [u32; 3],
    /// Fraction of the occupancy cells that are free.
    free_fraction: f64,
    /// Seconds to build the occupancy grid.
    occupancy_s: f64,
    /// The process's peak resident memory so far (MiB), where the OS reports it.
    peak_memory_mib: Option<f64>,
}

impl MapsInfo {
    fn build(scene: &Scene, sdf: &ExactSdf) -> anyhow::Result<Self> {
        use ntm_planning::maps::{MapSpec, grid_sdf, occupancy_grid};
        let spec = MapSpec::with_safety(ntm_common::metrics::Thresholds::default().safety_distance_nu);
        let started = std::time::Instant::now();
        let grid = grid_sdf(scene, &spec, sdf)?;
        let grid_sdf_s = started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        let occupancy = occupancy_grid(scene, &spec, sdf)?;
        let occupancy_s = started.elapsed().as_secs_f64();
        Ok(Self {
            grid_sdf_nu: spec.grid_sdf_nu,
            grid_sdf_samples: grid.dims(),
            grid_sdf_s,
            search_cell_nu: spec.search_cell_nu,
            occupancy_cells: occupancy.dims(),
            free_fraction: (0..occupancy.len() as u32).filter(|&c| occupancy.is_free(c)).count() as f64
                / occupancy.len().max(1) as f64,
            occupancy_s,
            peak_memory_mib: peak_memory_mib(),
        })
    }
}

/// The process's peak resident set (MiB): `VmHWM` of `/proc/self/status` (Linux).
fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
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

//! Scenes: a static obstacle mesh in the scene frame plus its flyable volume.
//!
//! A [`Scene`] is either one of the three built-in procedural scenes (modelled on the
//! paper's Table 1) or a triangle-mesh file normalized into the scene frame, given
//! directly (with [`ImportOptions`]) or through a scene manifest (a `.json` naming the
//! mesh, its up axis and units: FORMATS.md). The built-in obstacles are closed,
//! outward-oriented, pairwise disjoint triangle meshes; an imported mesh may be open,
//! overlapping or inconsistently wound (the signed distance's sign is then the winding
//! number's, as libigl's `fast_winding_number` computes it from the exported OBJ).

mod import;
mod mesh;
mod options;
mod procedural;

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use import::{ImportError, MAX_MESH_FILE_BYTES, MAX_MESH_TRIANGLES};
pub use mesh::{MeshBuilder, Placement, TriangleMesh};
pub use options::{ImportOptions, OptionError, Units, UpAxis};

use crate::frame::Bounds;
use crate::site::{GeoOrigin, SiteFrame, Wgs84};

/// The names of the built-in scenes, in the order `ntm scene list` prints them.
pub const BUILTIN_SCENES: [&str; 3] = ["stonehenge", "ice_forest", "building_forest"];

/// Errors of loading or exporting a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The name is no built-in scene and no file exists at that path.
    #[error("unknown scene '{0}': not a built-in scene ({builtins}) and no such file", builtins = BUILTIN_SCENES.join(", "))]
    Unknown(String),
    /// The mesh file could not be imported.
    #[error(transparent)]
    Import(#[from] ImportError),
    /// A scene manifest cannot be read or names no usable mesh.
    #[error("scene manifest {path}: {reason}")]
    Manifest {
        /// The manifest file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// Writing an export failed.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file being written.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// How an imported mesh was mapped into the scene frame: `p_scene = scale * p_file + translation`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Uniform scale factor (nu per file unit).
    pub scale: f32,
    /// Translation applied after scaling (nu).
    pub translation: [f32; 3],
}

/// Where a scene came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SceneSource {
    /// A built-in procedural scene.
    Builtin,
    /// A mesh file, and the transform that normalized it.
    Imported {
        /// The file as given.
        path: String,
        /// File frame → scene frame.
        normalization: Normalization,
        /// The up axis and units the file was read with.
        #[serde(default)]
        options: ImportOptions,
    },
}

/// A static scene: obstacles and the flyable volume, in the scene frame.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Built-in name, or the file stem of an imported mesh.
    pub name: String,
    /// The obstacle surfaces (nu).
    pub mesh: TriangleMesh,
    /// The flyable volume: ground (`z = 0`) to ceiling.
    pub bounds: Bounds,
    /// How many metres one normalized unit stands for.
    pub metres_per_unit: f32,
    /// Built-in, or imported with its normalization.
    pub source: SceneSource,
    /// Where the site frame's origin lies on Earth (a manifest's `geo_origin`, or
    /// `--geo-origin`); not part of the fingerprint: it moves no obstacle.
    pub geo_origin: Option<GeoOrigin>,
}

impl Scene {
    /// A built-in scene by name, or `None` if the name is not one of [`BUILTIN_SCENES`].
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "stonehenge" => Some(procedural::stonehenge()),
            "ice_forest" => Some(procedural::ice_forest()),
            "building_forest" => Some(procedural::building_forest()),
            _ => None,
        }
    }

    /// What `--env` means everywhere: a built-in scene name, a scene manifest (`.json`),
    /// else a mesh file path read with the default [`ImportOptions`] (`+z` up, metres).
    pub fn load(env: &str) -> Result<Self, SceneError> {
        Self::load_with(env, &ImportOptions::default())
    }

    /// [`Self::load`], reading a mesh file given directly with `options` (a manifest
    /// carries its own).
    pub fn load_with(env: &str, options: &ImportOptions) -> Result<Self, SceneError> {
        if let Some(scene) = Self::builtin(env) {
            return Ok(scene);
        }
        let path = Path::new(env);
        if !path.exists() {
            return Err(SceneError::Unknown(env.to_owned()));
        }
        if path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json")) {
            let (mesh, options, geo_origin) = Manifest::read(path)?;
            return Ok(Scene { geo_origin, ..import::import_mesh_file(&mesh, &options)? });
        }
        Ok(import::import_mesh_file(path, options)?)
    }

    /// Writes a scene manifest at `path` naming `mesh` (stored relative to the manifest's
    /// folder when it lies under it), `options` and the site's geo origin, if any.
    pub fn write_manifest(
        path: &Path,
        mesh: &Path,
        options: &ImportOptions,
        geo_origin: Option<GeoOrigin>,
    ) -> Result<(), SceneError> {
        let write = |reason: String| SceneError::Manifest { path: path.display().to_string(), reason };
        let folder = path.parent().unwrap_or(Path::new(""));
        let mesh = mesh.strip_prefix(folder).unwrap_or(mesh);
        let manifest =
            Manifest { mesh: mesh.display().to_string(), up_axis: options.up_axis, units: options.units, geo_origin };
        let text = serde_json::to_string_pretty(&manifest).map_err(|e| write(e.to_string()))?;
        crate::file::write_atomic(path, text.as_bytes()).map_err(|e| write(e.to_string()))
    }

    /// The site frame (metres, east-north-up) of this scene: its origin is the mesh
    /// file's origin (the scene frame's for a built-in or a file read in nu), see
    /// [`crate::site`].
    pub fn site_frame(&self) -> SiteFrame {
        let origin_nu = match &self.source {
            SceneSource::Imported { normalization, .. } => normalization.translation.map(f64::from),
            SceneSource::Builtin => [0.0; 3],
        };
        SiteFrame { metres_per_unit: f64::from(self.metres_per_unit), origin_nu, geo_origin: self.geo_origin }
    }

    /// Number of obstacles (the mesh's closed components).
    pub fn obstacle_count(&self) -> usize {
        self.mesh.obstacles.len()
    }

    /// Hash of the geometry and the frame: vertices, triangles, bounds and scale, as
    /// little-endian bytes under SHA-256, in lowercase hex. Datasets and checkpoints
    /// record it so that they are never used with another scene.
    pub fn fingerprint(&self) -> String {
        let mut h = Sha256::new();
        h.update(b"ntm-scene-v1\0");
        for v in self.bounds.to_array() {
            h.update(v.to_le_bytes());
        }
        h.update(self.metres_per_unit.to_le_bytes());
        h.update((self.mesh.vertices.len() as u64).to_le_bytes());
        for v in &self.mesh.vertices {
            for c in v {
                h.update(c.to_le_bytes());
            }
        }
        h.update((self.mesh.triangles.len() as u64).to_le_bytes());
        for t in &self.mesh.triangles {
            for i in t {
                h.update(i.to_le_bytes());
            }
        }
        // The frame and units an imported file was read with (built-in scenes hash as before).
        if let SceneSource::Imported { options, .. } = &self.source {
            h.update(format!("up {} units {}\0", options.up_axis, options.units).as_bytes());
        }
        hex::encode(h.finalize())
    }

    /// Writes the obstacles as a Wavefront OBJ (one `o` group per obstacle, scene frame,
    /// nu), with every coordinate printed so that it reads back to the same `f32`.
    pub fn write_obj(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(out, "# ntm scene '{}' (scene frame: z up, normalized units)", self.name)?;
        writeln!(out, "# fingerprint {}", self.fingerprint())?;
        writeln!(out, "# flyable volume {:?}", self.bounds.to_array())?;
        for v in &self.mesh.vertices {
            writeln!(out, "v {:?} {:?} {:?}", v[0], v[1], v[2])?;
        }
        for (k, range) in self.mesh.obstacles.iter().enumerate() {
            writeln!(out, "o obstacle_{k}")?;
            for t in &self.mesh.triangles[range.start as usize..range.end as usize] {
                writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
        }
        Ok(())
    }

    /// [`Self::write_obj`] to a file.
    pub fn export_obj(&self, path: &Path) -> Result<(), SceneError> {
        let write = || -> std::io::Result<()> {
            let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
            self.write_obj(&mut f)?;
            f.flush()
        };
        write().map_err(|source| SceneError::Write { path: path.display().to_string(), source })
    }
}

/// A scene manifest: a mesh file and how to read it (FORMATS.md, *Scene manifest*).
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    /// The mesh file, relative to the manifest's folder (or absolute).
    mesh: String,
    /// The file's up axis (default `+z`).
    #[serde(default)]
    up_axis: UpAxis,
    /// The file's units (default metres).
    #[serde(default)]
    units: Units,
    /// Where the file's origin lies on Earth (WGS84), if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    geo_origin: Option<Wgs84>,
}

/// Files larger than this are no manifest (bytes).
const MAX_MANIFEST_BYTES: u64 = 64 * 1024;

impl Manifest {
    /// The mesh path (resolved against the manifest's folder), the options and the geo
    /// origin (checked).
    fn read(path: &Path) -> Result<(std::path::PathBuf, ImportOptions, Option<GeoOrigin>), SceneError> {
        let bad = |reason: String| SceneError::Manifest { path: path.display().to_string(), reason };
        let size = std::fs::metadata(path).map_err(|e| bad(e.to_string()))?.len();
        if size > MAX_MANIFEST_BYTES {
            return Err(bad(format!("{size} bytes: a manifest is at most {MAX_MANIFEST_BYTES}")));
        }
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let mesh = path.parent().unwrap_or(Path::new("")).join(&manifest.mesh);
        if mesh.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json")) {
            return Err(bad("the mesh is another manifest".into()));
        }
        let geo_origin = match manifest.geo_origin {
            Some(o) => Some(
                Wgs84::new(o.latitude_deg, o.longitude_deg, o.altitude_m, "geo_origin")
                    .map_err(|e| bad(e.to_string()))?,
            ),
            None => None,
        };
        Ok((mesh, ImportOptions { up_axis: manifest.up_axis, units: manifest.units }, geo_origin))
    }
}

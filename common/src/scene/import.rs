//! Import of triangle-mesh files (OBJ, STL, PLY) and their normalization into the scene frame.
//!
//! The file is first rotated so that its up axis (`--up-axis`, default `+z`) is the
//! scene's `z`. Then it is scaled uniformly so that its larger horizontal extent spans
//! 1.8 nu, centred on the `z` axis, and translated so that its lowest point is on the
//! ground (`z = 0`): a mesh with a ground plane of its own stands on it, one without
//! stands on its lowest vertex. The ceiling is set at 1.25 × its top (at least 0.1 nu
//! above it). The file's units (`--units`) give the metres one nu stands for; `--units
//! nu` takes a file already in the scene frame as it is. The rotation, the transform and
//! the units are recorded in [`super::SceneSource::Imported`] and the fingerprint.
//!
//! No watertightness is needed: the surfaces may be open, overlapping or wound
//! inconsistently (the signed distance takes its sign from the winding number). The
//! obstacles are the mesh's connected components (triangles sharing a vertex).

use std::io::{BufReader, Read};
use std::path::Path;

use super::mesh::TriangleMesh;
use super::options::{ImportOptions, Units};
use super::{Normalization, Scene, SceneSource};
use crate::frame::{Bounds, Point};
use crate::sdf::TopologyError;

/// Files larger than this are refused before reading (bytes).
pub const MAX_MESH_FILE_BYTES: u64 = 512 * 1024 * 1024;
/// Meshes with more triangles than this are refused.
pub const MAX_MESH_TRIANGLES: usize = 5_000_000;
/// Coordinates beyond this magnitude are refused (file units).
const MAX_ABS_COORDINATE: f32 = 1.0e12;
/// Horizontal extent of a normalized mesh (nu).
const NORMALIZED_EXTENT_NU: f32 = 1.8;

/// Why a mesh file could not be imported. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file cannot be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The extension is not `.obj`, `.stl` or `.ply`.
    #[error("{path}: unsupported mesh format (expected .obj, .stl or .ply)")]
    UnsupportedFormat {
        /// The file.
        path: String,
    },
    /// The file is larger than [`MAX_MESH_FILE_BYTES`] or has more than [`MAX_MESH_TRIANGLES`] triangles.
    #[error(
        "{path}: too large ({what}): decimate the mesh first (e.g. Blender's Decimate modifier or MeshLab's quadric edge collapse)"
    )]
    TooLarge {
        /// The file.
        path: String,
        /// What exceeded which limit.
        what: String,
    },
    /// The parser of the format refused the file.
    #[error("{path}: not a valid {format} file: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// OBJ, STL or PLY.
        format: &'static str,
        /// The parser's words.
        reason: String,
    },
    /// The file holds no triangles.
    #[error("{path}: the mesh is empty (no triangles)")]
    Empty {
        /// The file.
        path: String,
    },
    /// A coordinate is NaN, infinite or absurdly large.
    #[error("{path}: vertex {vertex} has a non-finite or absurd coordinate {value}")]
    NonFinite {
        /// The file.
        path: String,
        /// The vertex index.
        vertex: usize,
        /// The offending value.
        value: f32,
    },
    /// The mesh has no volume to normalize (zero extent on an axis, or only degenerate triangles).
    #[error("{path}: degenerate mesh: {reason}")]
    Degenerate {
        /// The file.
        path: String,
        /// What is degenerate.
        reason: String,
    },
    /// A triangle refers to a vertex that is not in the file.
    #[error("{path}: {source}")]
    Topology {
        /// The file.
        path: String,
        /// What is wrong with the surface.
        source: TopologyError,
    },
    /// Taken as it is (`--units nu`), the mesh lies outside the flyable volume.
    #[error(
        "{path}: no triangle lies in the flyable volume x, y in [-1, 1], z >= 0 (the mesh spans {lo:?} to {hi:?}): with --units nu the file must already be in the scene frame; give its real units (m, cm, mm) to have it normalized"
    )]
    OutsideFlyable {
        /// The file.
        path: String,
        /// The mesh's smallest corner (nu).
        lo: [f32; 3],
        /// The mesh's largest corner (nu).
        hi: [f32; 3],
    },
}

/// Reads a mesh file (format by extension), validates it and maps it into the scene frame
/// as `options` say.
pub fn import_mesh_file(path: &Path, options: &ImportOptions) -> Result<Scene, ImportError> {
    let name = path.display().to_string();
    let io = |source| ImportError::Io { path: name.clone(), source };
    let size = std::fs::metadata(path).map_err(io)?.len();
    if size > MAX_MESH_FILE_BYTES {
        return Err(ImportError::TooLarge { path: name, what: format!("{size} bytes > {MAX_MESH_FILE_BYTES}") });
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let mut raw = match ext.as_deref() {
        Some("obj") => read_obj(path, &name)?,
        Some("stl") => read_stl(path, &name)?,
        Some("ply") => read_ply(path, &name)?,
        _ => return Err(ImportError::UnsupportedFormat { path: name }),
    };
    if raw.triangles.is_empty() {
        return Err(ImportError::Empty { path: name });
    }
    if raw.triangles.len() > MAX_MESH_TRIANGLES {
        let what = format!("{} triangles > {MAX_MESH_TRIANGLES}", raw.triangles.len());
        return Err(ImportError::TooLarge { path: name, what });
    }
    for (vertex, v) in raw.vertices.iter().enumerate() {
        if let Some(&value) = v.iter().find(|c| !c.is_finite() || c.abs() > MAX_ABS_COORDINATE) {
            return Err(ImportError::NonFinite { path: name, vertex, value });
        }
    }
    let vertices = raw.vertices.len();
    for (triangle, t) in raw.triangles.iter().enumerate() {
        if let Some(&index) = t.iter().find(|&&i| i as usize >= vertices) {
            let source = TopologyError::IndexOutOfRange { triangle, index, vertices };
            return Err(ImportError::Topology { path: name, source });
        }
    }
    merge_duplicate_vertices(&mut raw);
    raw.triangles.retain(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
    if raw.triangles.is_empty() {
        return Err(ImportError::Degenerate { path: name, reason: "every triangle repeats a vertex".into() });
    }
    for v in &mut raw.vertices {
        *v = options.up_axis.to_z_up(*v);
    }
    let normalization = match options.units {
        Units::Normalized => Normalization { scale: 1.0, translation: [0.0; 3] },
        Units::Metres(_) => normalize(&mut raw, &name)?,
    };
    finish(raw, path, name, normalization, options)
}

/// Maps the mesh into the scene frame in place and returns the transform.
fn normalize(mesh: &mut TriangleMesh, name: &str) -> Result<Normalization, ImportError> {
    let (lo, hi) = mesh.vertex_bounds().ok_or_else(|| ImportError::Empty { path: name.to_owned() })?;
    let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    // A flat mesh (a ground plate: no height) or a single wall (no depth) is a scene; a
    // mesh with no horizontal extent at all (a vertical line) gives no scale.
    let horizontal = extent[0].max(extent[1]);
    if !(horizontal > 0.0 && horizontal.is_finite() && extent[2].is_finite()) {
        let reason = "no horizontal extent (after turning the up axis to z): check --up-axis".to_owned();
        return Err(ImportError::Degenerate { path: name.to_owned(), reason });
    }
    let scale = NORMALIZED_EXTENT_NU / horizontal;
    let translation = [-scale * (lo[0] + hi[0]) / 2.0, -scale * (lo[1] + hi[1]) / 2.0, -scale * lo[2]];
    for v in &mut mesh.vertices {
        for i in 0..3 {
            v[i] = scale * v[i] + translation[i];
        }
    }
    Ok(Normalization { scale, translation })
}

fn finish(
    mut mesh: TriangleMesh,
    path: &Path,
    name: String,
    normalization: Normalization,
    options: &ImportOptions,
) -> Result<Scene, ImportError> {
    // A whole mesh wound inside-out (common in exporters) is turned outward; nested shells
    // (a hollow solid's inner wall, with negative volume of its own) are left as they are,
    // and so are single parts wound the other way (the winding number's `|w|` takes them).
    let all = 0..mesh.triangles.len() as u32;
    if mesh.signed_volume(all) < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    let components = mesh.connected_components();
    mesh.triangles = components.iter().flatten().map(|&f| mesh.triangles[f as usize]).collect();
    let mut start = 0u32;
    mesh.obstacles = components
        .iter()
        .map(|faces| {
            let range = start..start + faces.len() as u32;
            start = range.end;
            range
        })
        .collect();
    let (lo, hi) = mesh.vertex_bounds().ok_or_else(|| ImportError::Empty { path: name.clone() })?;
    let flyable_xy = |i: usize| lo[i] <= 1.0 && hi[i] >= -1.0;
    if !(flyable_xy(0) && flyable_xy(1) && hi[2] >= 0.0) {
        return Err(ImportError::OutsideFlyable { path: name, lo, hi });
    }
    let top = hi[2];
    let ceiling = (1.25 * top).max(top + 0.1);
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("mesh").to_owned();
    let metres_per_file_unit = match options.units {
        Units::Metres(m) => m as f32,
        Units::Normalized => 1.0,
    };
    Ok(Scene {
        name: stem,
        mesh,
        bounds: Bounds::new(Point::new(-1.0, -1.0, 0.0), Point::new(1.0, 1.0, ceiling)),
        metres_per_unit: metres_per_file_unit / normalization.scale,
        source: SceneSource::Imported { path: name, normalization, options: *options },
        geo_origin: None,
    })
}

/// Makes vertices with bit-identical coordinates one vertex (STL and multi-object OBJ
/// files repeat them) and drops vertices no triangle uses, numbering vertices in order
/// of first use.
/// Indices must be in range (checked before).
fn merge_duplicate_vertices(mesh: &mut TriangleMesh) {
    let mut first: std::collections::HashMap<[u32; 3], u32> = std::collections::HashMap::new();
    let mut vertices = Vec::new();
    for t in &mut mesh.triangles {
        for i in t.iter_mut() {
            let Some(v) = mesh.vertices.get(*i as usize) else { continue };
            // +0.0 and -0.0 are the same point.
            let key = v.map(|c| (c + 0.0).to_bits());
            *i = *first.entry(key).or_insert_with(|| {
                vertices.push(*v);
                (vertices.len() - 1) as u32
            });
        }
    }
    mesh.vertices = vertices;
}

fn open(path: &Path, name: &str) -> Result<BufReader<std::fs::File>, ImportError> {
    std::fs::File::open(path).map(BufReader::new).map_err(|source| ImportError::Io { path: name.to_owned(), source })
}

fn parse_error(name: &str, format: &'static str, reason: impl std::fmt::Display) -> ImportError {
    ImportError::Parse { path: name.to_owned(), format, reason: reason.to_string() }
}

fn read_obj(path: &Path, name: &str) -> Result<TriangleMesh, ImportError> {
    let options =
        tobj::LoadOptions { triangulate: true, ignore_points: true, ignore_lines: true, ..Default::default() };
    let mut reader = open(path, name)?;
    // Materials are irrelevant to geometry: a missing .mtl is no error.
    let (models, _) = tobj::load_obj_buf(&mut reader, &options, |_| Err(tobj::LoadError::GenericFailure))
        .map_err(|e| parse_error(name, "OBJ", e))?;
    let mut mesh = TriangleMesh::default();
    for model in models {
        let base = mesh.vertices.len() as u32;
        mesh.vertices.extend(model.mesh.positions.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        for t in model.mesh.indices.chunks_exact(3) {
            mesh.triangles.push([base + t[0], base + t[1], base + t[2]]);
        }
    }
    Ok(mesh)
}

fn read_stl(path: &Path, name: &str) -> Result<TriangleMesh, ImportError> {
    let mut file = std::fs::File::open(path).map_err(|source| ImportError::Io { path: name.to_owned(), source })?;
    let stl = stl_io::read_stl(&mut file).map_err(|e| parse_error(name, "STL", e))?;
    let index = |i: usize| u32::try_from(i).unwrap_or(u32::MAX);
    Ok(TriangleMesh {
        vertices: stl.vertices.iter().map(|v| v.0).collect(),
        triangles: stl.faces.iter().map(|f| f.vertices.map(index)).collect(),
        obstacles: Vec::new(),
    })
}

fn read_ply(path: &Path, name: &str) -> Result<TriangleMesh, ImportError> {
    use ply_rs_bw::ply::Property;
    let mut reader = open(path, name)?;
    let mut bytes = Vec::new();
    reader.read_to_end(&mut bytes).map_err(|source| ImportError::Io { path: name.to_owned(), source })?;
    let parser = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new();
    let ply = parser.read_ply(&mut bytes.as_slice()).map_err(|e| parse_error(name, "PLY", e))?;
    let scalar = |p: Option<&Property>| -> Option<f32> {
        match p? {
            Property::Float(v) => Some(*v),
            Property::Double(v) => Some(*v as f32),
            Property::Char(v) => Some(*v as f32),
            Property::UChar(v) => Some(*v as f32),
            Property::Short(v) => Some(*v as f32),
            Property::UShort(v) => Some(*v as f32),
            Property::Int(v) => Some(*v as f32),
            Property::UInt(v) => Some(*v as f32),
            _ => None,
        }
    };
    let list = |p: Option<&Property>| -> Option<Vec<u32>> {
        let as_u32 = |v: i64| u32::try_from(v).unwrap_or(u32::MAX);
        Some(match p? {
            Property::ListUChar(v) => v.iter().map(|&i| i as u32).collect(),
            Property::ListChar(v) => v.iter().map(|&i| as_u32(i as i64)).collect(),
            Property::ListUShort(v) => v.iter().map(|&i| i as u32).collect(),
            Property::ListShort(v) => v.iter().map(|&i| as_u32(i as i64)).collect(),
            Property::ListUInt(v) => v.clone(),
            Property::ListInt(v) => v.iter().map(|&i| as_u32(i as i64)).collect(),
            _ => return None,
        })
    };
    let mut mesh = TriangleMesh::default();
    for (k, v) in ply.payload.get("vertex").into_iter().flatten().enumerate() {
        let coords = [scalar(v.get("x")), scalar(v.get("y")), scalar(v.get("z"))];
        let [Some(x), Some(y), Some(z)] = coords else {
            return Err(parse_error(name, "PLY", format!("vertex {k} lacks numeric x, y, z")));
        };
        mesh.vertices.push([x, y, z]);
    }
    for (k, f) in ply.payload.get("face").into_iter().flatten().enumerate() {
        let Some(polygon) = list(f.get("vertex_indices").or_else(|| f.get("vertex_index"))) else {
            return Err(parse_error(name, "PLY", format!("face {k} lacks a vertex_indices list")));
        };
        if polygon.len() < 3 {
            return Err(parse_error(name, "PLY", format!("face {k} has {} vertices", polygon.len())));
        }
        // Fan triangulation: exact for the convex polygons PLY files hold.
        for i in 1..polygon.len() - 1 {
            mesh.triangles.push([polygon[0], polygon[i], polygon[i + 1]]);
        }
        if mesh.triangles.len() > MAX_MESH_TRIANGLES {
            return Err(ImportError::TooLarge {
                path: name.to_owned(),
                what: format!("more than {MAX_MESH_TRIANGLES} triangles"),
            });
        }
    }
    Ok(mesh)
}

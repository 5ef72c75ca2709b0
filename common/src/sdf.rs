//! The exact signed distance of a scene's obstacle mesh, via parry3d.
//!
//! Negative inside an obstacle, positive outside, zero on its surface, in normalized
//! units. The magnitude is the distance to the closest triangle (parry3d's BVH). The sign
//! is the generalized winding number's ([`crate::winding`]), which needs no watertight
//! surface: holes, overlapping parts, single-sided walls and parts wound inside-out all get
//! a sign. Where the mesh is closed, consistently oriented and made of outward parts whose
//! boxes are pairwise disjoint, the winding number is exactly the angle-weighted
//! pseudo-normal's answer (Bærentzen & Aanæs 2005), which parry computes with the same
//! query at no extra cost: that mesh takes the pseudo-normal ([`SignSource`]).

use parry3d::math::Vector as PVector;
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh, TriMeshFlags};
use rayon::prelude::*;

use crate::frame::Point;
use crate::scene::TriangleMesh;
use crate::winding::WindingNumber;

/// Why a mesh cannot carry a signed distance.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TopologyError {
    /// The mesh has no triangles.
    #[error("the mesh has no triangles")]
    Empty,
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {index}, but there are only {vertices} vertices")]
    IndexOutOfRange {
        /// The triangle's position in the file's triangle list.
        triangle: usize,
        /// The bad index.
        index: u32,
        /// How many vertices there are.
        vertices: usize,
    },
}

/// Builds parry's mesh (its BVH) after checking that `mesh` has triangles and that every
/// index is in range.
fn parry_mesh(mesh: &TriangleMesh) -> Result<TriMesh, TopologyError> {
    if mesh.triangles.is_empty() {
        return Err(TopologyError::Empty);
    }
    let vertices = mesh.vertices.len();
    for (triangle, t) in mesh.triangles.iter().enumerate() {
        if let Some(&index) = t.iter().find(|&&i| i as usize >= vertices) {
            return Err(TopologyError::IndexOutOfRange { triangle, index, vertices });
        }
    }
    let points = mesh.vertices.iter().map(|v| PVector::new(v[0], v[1], v[2])).collect();
    TriMesh::new(points, mesh.triangles.clone()).map_err(|_| TopologyError::Empty)
}

/// `trimesh` with half-edge topology and pseudo-normals, and the triangles of each
/// connected component (parry's order), if it is a closed, consistently oriented
/// manifold; `None` otherwise (holes, an edge shared by more than two triangles, or
/// neighbours that disagree on orientation).
fn closed_and_oriented(mut trimesh: TriMesh) -> Option<(TriMesh, Vec<Vec<u32>>)> {
    let flags = TriMeshFlags::ORIENTED | TriMeshFlags::HALF_EDGE_TOPOLOGY | TriMeshFlags::CONNECTED_COMPONENTS;
    trimesh.set_flags(flags).ok()?;
    if trimesh.topology()?.half_edges.iter().any(|e| e.twin == u32::MAX) {
        return None;
    }
    let cc = trimesh.connected_components()?;
    let components = cc.ranges.windows(2).map(|w| cc.grouped_faces[w[0]..w[1]].to_vec()).collect();
    Some((trimesh, components))
}

/// How an [`ExactSdf`] decides inside from outside.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SignSource {
    /// The closest feature's angle-weighted pseudo-normal: exact for closed, consistently
    /// oriented, outward parts with pairwise disjoint boxes.
    PseudoNormal,
    /// The generalized winding number (`|w| > 1/2`): any triangle soup.
    WindingNumber,
}

impl std::fmt::Display for SignSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::PseudoNormal => "pseudo-normal (closed, disjoint, outward parts)",
            Self::WindingNumber => "generalized winding number",
        })
    }
}

/// The exact signed distance of an obstacle mesh.
#[derive(Debug)]
pub struct ExactSdf {
    mesh: TriMesh,
    /// The winding number, for meshes the pseudo-normal cannot sign; `None` = pseudo-normal.
    winding: Option<WindingNumber>,
    /// An optional grid of this same SDF, used only for certified lower bounds
    /// ([`Self::lower_bound`]): it never changes an exact answer.
    bound_grid: Option<std::sync::Arc<crate::grid_sdf::GridSdf>>,
}

impl ExactSdf {
    /// Builds the BVH of `mesh` and what signs its distance ([`SignSource`]): the
    /// pseudo-normals where they are exact, else the winding number's tree.
    ///
    /// Errors: no triangles, or an index past the vertices. Open or non-manifold meshes
    /// are no error.
    ///
    /// Performance: O(n log n) in the triangle count; ~20k triangles take milliseconds.
    pub fn new(mesh: &TriangleMesh) -> Result<Self, TopologyError> {
        let plain = parry_mesh(mesh)?;
        match closed_and_oriented(plain.clone()) {
            Some((oriented, components)) if outward_and_disjoint(mesh, &components) => {
                Ok(Self { mesh: oriented, winding: None, bound_grid: None })
            }
            _ => {
                let winding = WindingNumber::new(&mesh.vertices, &mesh.triangles);
                Ok(Self { mesh: plain, winding: Some(winding), bound_grid: None })
            }
        }
    }

    /// Which test decides the sign.
    pub fn sign_source(&self) -> SignSource {
        if self.winding.is_some() { SignSource::WindingNumber } else { SignSource::PseudoNormal }
    }

    /// Attaches `grid` (built from this SDF, [`crate::grid_sdf::GridSdf::build`]) so that
    /// [`Self::lower_bound`] can answer without a BVH query where the grid is far from
    /// the surface. The continuous checks then skip most exact queries; their answers
    /// stay certified.
    pub fn with_bound_grid(mut self, grid: std::sync::Arc<crate::grid_sdf::GridSdf>) -> Self {
        self.bound_grid = Some(grid);
        self
    }

    /// A value `≤` [`Self::distance`] at `p`: the attached grid's value minus its proven
    /// error bound when `p` lies in the grid, else the exact distance.
    ///
    /// Performance: a trilinear lookup (tens of nanoseconds) with a grid; a BVH query without.
    pub fn lower_bound(&self, p: &Point) -> f32 {
        match &self.bound_grid {
            Some(g) if g.region().contains(p) => g.distance(p) - g.error_bound_nu(),
            _ => self.distance(p),
        }
    }

    /// Signed distance at `p` (scene frame, nu): negative inside an obstacle.
    ///
    /// Performance: a best-first BVH descent, a few microseconds per query.
    pub fn distance(&self, p: &Point) -> f32 {
        let q = PVector::new(p.x, p.y, p.z);
        let (proj, _) = self.mesh.project_local_point_and_get_location(q, false);
        let d = (q - proj.point).length();
        let inside = match &self.winding {
            None => proj.is_inside,
            Some(w) => w.contains([p.x, p.y, p.z]),
        };
        if inside { -d } else { d }
    }

    /// [`Self::distance`] at every point, in parallel (rayon); output order = input order.
    pub fn distance_batch(&self, points: &[Point]) -> Vec<f32> {
        points.par_iter().map(|p| self.distance(p)).collect()
    }
}

/// Whether every component of a closed, oriented `mesh` encloses positive volume and no two
/// components' boxes overlap (boxes that only touch, as a lintel on its pillars, count as
/// apart): then the solids' interiors are disjoint and outward, and the pseudo-normal sign
/// is the winding number's.
fn outward_and_disjoint(mesh: &TriangleMesh, components: &[Vec<u32>]) -> bool {
    let mut boxes = Vec::with_capacity(components.len());
    for faces in components {
        let corners = faces.iter().flat_map(|&f| mesh.triangles[f as usize]).map(|i| mesh.vertices[i as usize]);
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for v in corners {
            for i in 0..3 {
                lo[i] = lo[i].min(v[i]);
                hi[i] = hi[i].max(v[i]);
            }
        }
        let volume: f64 = faces.iter().map(|&f| mesh.signed_volume_of(&mesh.triangles[f as usize])).sum();
        if volume <= 0.0 {
            return false;
        }
        boxes.push((lo, hi));
    }
    // Sweep along x: only boxes whose x ranges overlap are compared.
    boxes.sort_by(|a, b| a.0[0].total_cmp(&b.0[0]));
    for (k, (lo, hi)) in boxes.iter().enumerate() {
        for (lo2, hi2) in boxes[k + 1..].iter().take_while(|(lo2, _)| lo2[0] < hi[0]) {
            if (0..3).all(|i| lo2[i] < hi[i] && lo[i] < hi2[i]) {
                return false;
            }
        }
    }
    true
}

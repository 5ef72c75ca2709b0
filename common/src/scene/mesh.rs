//! Triangle meshes of obstacles and the builder of the procedural primitives.
//!
//! Every primitive is a closed, outward-oriented (counter-clockwise seen from outside)
//! manifold surface, so its signed distance is well defined. Trigonometry goes through
//! `libm` so that the same parameters give the same bytes on every machine.

use std::collections::BTreeMap;
use std::ops::Range;

/// Obstacle surfaces: a shared vertex buffer, triangles, and which triangles form each
/// obstacle (scene frame, nu).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions `[x, y, z]` (nu).
    pub vertices: Vec<[f32; 3]>,
    /// Vertex indices of each triangle, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Triangle index range of each obstacle, in order; together they cover `triangles`.
    pub obstacles: Vec<Range<u32>>,
}

impl TriangleMesh {
    /// Signed volume enclosed by the triangles in `range` (nu³): positive for a closed,
    /// outward-oriented surface.
    pub fn signed_volume(&self, range: Range<u32>) -> f64 {
        self.triangles[range.start as usize..range.end as usize].iter().map(|t| self.signed_volume_of(t)).sum()
    }

    /// Signed volume of the tetrahedron from the origin to triangle `t` (nu³); indices
    /// must be in range.
    pub fn signed_volume_of(&self, t: &[u32; 3]) -> f64 {
        let v = |i: u32| self.vertices[i as usize].map(f64::from);
        let (a, b, c) = (v(t[0]), v(t[1]), v(t[2]));
        let cross = [b[1] * c[2] - b[2] * c[1], b[2] * c[0] - b[0] * c[2], b[0] * c[1] - b[1] * c[0]];
        (a[0] * cross[0] + a[1] * cross[1] + a[2] * cross[2]) / 6.0
    }

    /// The triangles of each connected component (triangles that share a vertex are
    /// connected), components in order of their first triangle, triangles in order.
    /// Indices must be in range.
    pub fn connected_components(&self) -> Vec<Vec<u32>> {
        // Union-find over vertices, with path halving.
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn root(parent: &mut [u32], mut v: u32) -> u32 {
            while parent[v as usize] != v {
                parent[v as usize] = parent[parent[v as usize] as usize];
                v = parent[v as usize];
            }
            v
        }
        for t in &self.triangles {
            let a = root(&mut parent, t[0]);
            for &i in &t[1..] {
                let b = root(&mut parent, i);
                if a != b {
                    parent[b as usize] = a;
                }
            }
        }
        let mut index_of_root = std::collections::HashMap::new();
        let mut components: Vec<Vec<u32>> = Vec::new();
        for (f, t) in self.triangles.iter().enumerate() {
            let r = root(&mut parent, t[0]);
            let k = *index_of_root.entry(r).or_insert_with(|| {
                components.push(Vec::new());
                components.len() - 1
            });
            components[k].push(f as u32);
        }
        components
    }

    /// Axis-aligned bounds `(min, max)` of the vertices; `None` without vertices.
    pub fn vertex_bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.vertices.first()?;
        Some(self.vertices.iter().fold((first, first), |(mut lo, mut hi), v| {
            for i in 0..3 {
                lo[i] = lo[i].min(v[i]);
                hi[i] = hi[i].max(v[i]);
            }
            (lo, hi)
        }))
    }
}

/// Builds a [`TriangleMesh`] one obstacle at a time.
#[derive(Debug, Default)]
pub struct MeshBuilder {
    mesh: TriangleMesh,
}

/// Horizontal placement of a primitive: centre of its footprint on the ground and yaw.
#[derive(Clone, Copy, Debug)]
pub struct Placement {
    /// Footprint centre `x` (nu).
    pub x: f32,
    /// Footprint centre `y` (nu).
    pub y: f32,
    /// Height of the primitive's lowest point (nu); 0 stands it on the ground.
    pub base_z: f32,
    /// Rotation about `z` (rad).
    pub yaw_rad: f32,
}

impl Placement {
    fn apply(&self, local: [f32; 3]) -> [f32; 3] {
        let (s, c) = (libm::sinf(self.yaw_rad), libm::cosf(self.yaw_rad));
        [self.x + c * local[0] - s * local[1], self.y + s * local[0] + c * local[1], self.base_z + local[2]]
    }
}

/// `sign(x) * |x|^e`, the superquadric's signed power.
fn signed_pow(x: f32, e: f32) -> f32 {
    libm::copysignf(libm::powf(x.abs(), e), x)
}

impl MeshBuilder {
    /// The mesh built so far.
    pub fn finish(self) -> TriangleMesh {
        self.mesh
    }

    fn push_vertex(&mut self, p: [f32; 3]) -> u32 {
        self.mesh.vertices.push(p);
        (self.mesh.vertices.len() - 1) as u32
    }

    fn close_obstacle(&mut self, first_triangle: usize) {
        let end = self.mesh.triangles.len() as u32;
        self.mesh.obstacles.push(first_triangle as u32..end);
    }

    /// Adds the triangles between a ring of vertices and a pole (`upward`: the pole is
    /// above the ring), or between two stacked rings of the same length.
    fn fan(&mut self, pole: u32, ring: &[u32], upward: bool) {
        let n = ring.len();
        for j in 0..n {
            let (a, b) = (ring[j], ring[(j + 1) % n]);
            self.mesh.triangles.push(if upward { [pole, a, b] } else { [pole, b, a] });
        }
    }

    fn band(&mut self, lower: &[u32], upper: &[u32]) {
        let n = lower.len();
        for j in 0..n {
            let (a, b) = (lower[j], lower[(j + 1) % n]);
            let (c, d) = (upper[(j + 1) % n], upper[j]);
            self.mesh.triangles.push([a, b, c]);
            self.mesh.triangles.push([a, c, d]);
        }
    }

    /// Closes stacked rings (bottom to top) into one obstacle: a fan to `bottom`, bands
    /// between neighbouring rings, a fan to `top`.
    fn close_rings(&mut self, first_triangle: usize, bottom: u32, rings: &[Vec<u32>], top: u32) {
        self.fan(bottom, &rings[0], false);
        for pair in rings.windows(2) {
            self.band(&pair[0], &pair[1]);
        }
        self.fan(top, &rings[rings.len() - 1], true);
        self.close_obstacle(first_triangle);
    }

    /// A superellipsoid ("rounded box" for small `exponent`) with half extents
    /// `half_nu` standing at `at`: `n_lon` vertices per ring, `n_lat - 1` rings and two
    /// poles, so `n_lon * (n_lat - 1) + 2` vertices.
    pub fn superellipsoid(&mut self, at: Placement, half_nu: [f32; 3], exponent: f32, n_lon: usize, n_lat: usize) {
        let first = self.mesh.triangles.len();
        let local = |lat: f32, lon: f32| {
            let cl = signed_pow(libm::cosf(lat), exponent);
            [
                half_nu[0] * cl * signed_pow(libm::cosf(lon), exponent),
                half_nu[1] * cl * signed_pow(libm::sinf(lon), exponent),
                half_nu[2] + half_nu[2] * signed_pow(libm::sinf(lat), exponent),
            ]
        };
        let south = self.push_vertex(at.apply([0.0, 0.0, 0.0]));
        let mut rings: Vec<Vec<u32>> = Vec::with_capacity(n_lat - 1);
        for k in 1..n_lat {
            let lat = -std::f32::consts::FRAC_PI_2 + std::f32::consts::PI * k as f32 / n_lat as f32;
            let ring = (0..n_lon)
                .map(|j| {
                    let lon = std::f32::consts::TAU * j as f32 / n_lon as f32;
                    self.push_vertex(at.apply(local(lat, lon)))
                })
                .collect();
            rings.push(ring);
        }
        let north = self.push_vertex(at.apply([0.0, 0.0, 2.0 * half_nu[2]]));
        self.close_rings(first, south, &rings, north);
    }

    /// A solid of revolution about the vertical axis through `at`: `profile_nu` lists
    /// `(radius, height)` pairs from bottom to top, all radii positive but possibly the
    /// last (an apex). The bottom is closed by a flat cap.
    pub fn revolution(&mut self, at: Placement, profile_nu: &[(f32, f32)], n_seg: usize) {
        let first = self.mesh.triangles.len();
        let bottom = self.push_vertex(at.apply([0.0, 0.0, profile_nu[0].1]));
        let mut rings: Vec<Vec<u32>> = Vec::new();
        let mut apex = None;
        for &(r, z) in profile_nu {
            if r <= 0.0 {
                apex = Some(self.push_vertex(at.apply([0.0, 0.0, z])));
                break;
            }
            let ring = (0..n_seg)
                .map(|j| {
                    let lon = std::f32::consts::TAU * j as f32 / n_seg as f32;
                    self.push_vertex(at.apply([r * libm::cosf(lon), r * libm::sinf(lon), z]))
                })
                .collect();
            rings.push(ring);
        }
        let top = match apex {
            Some(v) => v,
            None => {
                let z = profile_nu[profile_nu.len() - 1].1;
                self.push_vertex(at.apply([0.0, 0.0, z]))
            }
        };
        self.close_rings(first, bottom, &rings, top);
    }

    /// A box standing at `at` with half extents `half_nu` (x, y) and height
    /// `half_nu[2] * 2`, each face subdivided into a lattice of `cells` (x, y, z), so
    /// `2 (nx ny + ny nz + nz nx) + 2` vertices: a building with a window grid.
    pub fn lattice_box(&mut self, at: Placement, half_nu: [f32; 3], cells: [usize; 3]) {
        let first = self.mesh.triangles.len();
        let mut index: BTreeMap<[usize; 3], u32> = BTreeMap::new();
        let mut vertex = |b: &mut Self, ijk: [usize; 3]| -> u32 {
            *index.entry(ijk).or_insert_with(|| {
                let local = [
                    half_nu[0] * (2.0 * ijk[0] as f32 / cells[0] as f32 - 1.0),
                    half_nu[1] * (2.0 * ijk[1] as f32 / cells[1] as f32 - 1.0),
                    2.0 * half_nu[2] * ijk[2] as f32 / cells[2] as f32,
                ];
                b.push_vertex(at.apply(local))
            })
        };
        for axis in 0..3 {
            // (u, v, axis) is a right-handed cycle, so u × v points along +axis.
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in [0, cells[axis]] {
                for i in 0..cells[u] {
                    for j in 0..cells[v] {
                        let mut corner = |di: usize, dj: usize| {
                            let mut ijk = [0; 3];
                            ijk[axis] = side;
                            ijk[u] = i + di;
                            ijk[v] = j + dj;
                            vertex(self, ijk)
                        };
                        let (p00, p10, p11, p01) = (corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1));
                        if side == 0 {
                            self.mesh.triangles.push([p00, p11, p10]);
                            self.mesh.triangles.push([p00, p01, p11]);
                        } else {
                            self.mesh.triangles.push([p00, p10, p11]);
                            self.mesh.triangles.push([p00, p11, p01]);
                        }
                    }
                }
            }
        }
        self.close_obstacle(first);
    }
}

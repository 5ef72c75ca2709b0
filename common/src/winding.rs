//! The generalized winding number of a triangle soup: inside and outside without
//! watertightness.
//!
//! For a closed, outward-oriented surface the winding number `w(q)` is 1 inside and 0
//! outside; for an open, overlapping or self-intersecting one it is a smooth field that
//! still jumps by 1 across each sheet and tends to the closed answer as the holes shrink
//! (Jacobson, Kavan & Sorkine-Hornung 2013). A point is inside when `|w| > 1/2`: the
//! absolute value also accepts parts wound inside-out, and two overlapping parts (`w = 2`)
//! stay inside; a hollow solid's cavity (outer shell `+1`, inner shell `-1`) is outside.
//!
//! Evaluation is hierarchical (Barill et al. 2018): a bounding-volume tree over the
//! triangles stores, per node, the area-weighted normal sum and centroid; a node whose
//! triangles all lie within `radius` of its centroid and that is farther than
//! [`ACCURACY_BETA`] radii from the query counts as one dipole (the first-order term of
//! its far field), nearer nodes are opened down to leaves, whose triangles add their exact
//! solid angles (Van Oosterom & Strackee 1983). Arithmetic is in `f64`.
//!
//! Performance: building is O(n log n); a query costs O(log n) far-field terms plus the
//! exact triangles near it: microseconds for the built-in scenes.

/// A node is approximated as a dipole when the query is farther from its centroid than
/// this many times the node's radius (Barill et al. use 2 with a second-order term; the
/// first order alone needs more room: 3 keeps the error under 0.01 in the tests).
pub const ACCURACY_BETA: f64 = 3.0;

/// At most this many triangles in a leaf.
const LEAF_TRIANGLES: usize = 8;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// One node of the tree: a contiguous run of the reordered triangles.
#[derive(Clone, Debug)]
struct Node {
    /// Area-weighted centroid of the node's triangles: the dipole's position.
    centre: V3,
    /// Sum of the triangles' area vectors (half the cross product of two edges, along the
    /// outward normal): the dipole's moment.
    area_normal: V3,
    /// Largest distance from `centre` to a vertex of the node's triangles.
    radius: f64,
    /// First triangle (index into the reordered triangles).
    start: u32,
    /// One past the last triangle.
    end: u32,
    /// Index of the first child; the second follows it. `u32::MAX` for a leaf.
    left: u32,
}

/// The hierarchical generalized winding number of a fixed triangle soup.
#[derive(Clone, Debug)]
pub struct WindingNumber {
    /// The triangles' corners, reordered so that every node's triangles are contiguous.
    triangles: Vec<[V3; 3]>,
    /// The tree, root first (empty without triangles).
    nodes: Vec<Node>,
}

impl WindingNumber {
    /// Builds the tree over `triangles` of `vertices` (any frame; the queries use the same).
    /// Indices out of range and degenerate triangles are skipped: they enclose nothing.
    pub fn new(vertices: &[[f32; 3]], triangles: &[[u32; 3]]) -> Self {
        let corner = |i: u32| vertices.get(i as usize).map(|v| v.map(f64::from));
        let mut tris: Vec<[V3; 3]> = triangles
            .iter()
            .filter_map(|t| Some([corner(t[0])?, corner(t[1])?, corner(t[2])?]))
            .filter(|[a, b, c]| norm(cross(sub(*b, *a), sub(*c, *a))) > 0.0)
            .collect();
        let mut nodes = Vec::new();
        if !tris.is_empty() {
            let n = tris.len();
            nodes.push(EMPTY);
            build(&mut tris, 0, n, &mut nodes, 0);
        }
        Self { triangles: tris, nodes }
    }

    /// The winding number at `q`: 1 inside a closed outward surface, 0 outside.
    pub fn at(&self, q: [f32; 3]) -> f64 {
        let q = q.map(f64::from);
        let mut total = 0.0;
        let mut stack = Vec::with_capacity(64);
        if !self.nodes.is_empty() {
            stack.push(0u32);
        }
        while let Some(k) = stack.pop() {
            let node = &self.nodes[k as usize];
            let r = sub(node.centre, q);
            let d = norm(r);
            if d > ACCURACY_BETA * node.radius {
                total += dot(r, node.area_normal) / (d * d * d);
            } else if node.left == u32::MAX {
                total += self.triangles[node.start as usize..node.end as usize]
                    .iter()
                    .map(|t| solid_angle(t, q))
                    .sum::<f64>();
            } else {
                stack.push(node.left);
                stack.push(node.left + 1);
            }
        }
        total / (4.0 * std::f64::consts::PI)
    }

    /// Whether `q` is inside: `|w(q)| > 1/2` (see the module doc).
    pub fn contains(&self, q: [f32; 3]) -> bool {
        self.at(q).abs() > 0.5
    }
}

/// The signed solid angle that triangle `t` subtends at `q` (Van Oosterom & Strackee):
/// positive when `q` sees its counter-clockwise (back) side, i.e. lies behind its normal.
fn solid_angle(t: &[V3; 3], q: V3) -> f64 {
    let (a, b, c) = (sub(t[0], q), sub(t[1], q), sub(t[2], q));
    let (la, lb, lc) = (norm(a), norm(b), norm(c));
    let numerator = dot(a, cross(b, c));
    let denominator = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
    2.0 * numerator.atan2(denominator)
}

/// Fills the reserved slot `slot` with the node of `tris[start..end]` (reordering them)
/// and builds its subtree; children take two adjacent new slots.
fn build(tris: &mut [[V3; 3]], start: usize, end: usize, nodes: &mut Vec<Node>, slot: usize) {
    let run = &tris[start..end];
    let mut area_normal = [0.0; 3];
    let mut weighted = [0.0; 3];
    let mut area_sum = 0.0;
    for [a, b, c] in run {
        let n = cross(sub(*b, *a), sub(*c, *a)).map(|x| 0.5 * x);
        let area = norm(n);
        for i in 0..3 {
            area_normal[i] += n[i];
            weighted[i] += area * (a[i] + b[i] + c[i]) / 3.0;
        }
        area_sum += area;
    }
    let centre = weighted.map(|x| x / area_sum);
    let radius = run.iter().flatten().map(|v| norm(sub(*v, centre))).fold(0.0, f64::max);
    nodes[slot] = Node { centre, area_normal, radius, start: start as u32, end: end as u32, left: u32::MAX };
    if end - start <= LEAF_TRIANGLES {
        return;
    }
    // Split at the median centroid along the axis where the centroids spread most.
    let centroid = |t: &[V3; 3]| -> V3 { [0, 1, 2].map(|i| (t[0][i] + t[1][i] + t[2][i]) / 3.0) };
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for t in &tris[start..end] {
        let c = centroid(t);
        for i in 0..3 {
            lo[i] = lo[i].min(c[i]);
            hi[i] = hi[i].max(c[i]);
        }
    }
    let axis = (0..3).max_by(|&i, &j| (hi[i] - lo[i]).total_cmp(&(hi[j] - lo[j]))).unwrap_or(0);
    let mid = start + (end - start) / 2;
    tris[start..end].select_nth_unstable_by(mid - start, |a, b| centroid(a)[axis].total_cmp(&centroid(b)[axis]));
    let left = nodes.len();
    nodes[slot].left = left as u32;
    nodes.extend([EMPTY, EMPTY]);
    build(tris, start, mid, nodes, left);
    build(tris, mid, end, nodes, left + 1);
}

/// A reserved slot before [`build`] fills it.
const EMPTY: Node = Node { centre: [0.0; 3], area_normal: [0.0; 3], radius: 0.0, start: 0, end: 0, left: u32::MAX };

//! An independent signed distance for checking parry3d's: brute force over every
//! triangle (closest point per Ericson, *Real-Time Collision Detection* §5.1.5) with the
//! sign from the generalized winding number (sum of solid angles, Van Oosterom &
//! Strackee 1983). Slow and simple on purpose; f64 throughout.

pub type P = [f64; 3];

fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: P, b: P) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: P, b: P) -> P {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: P) -> f64 {
    dot(a, a).sqrt()
}
fn lerp(a: P, d: P, t: f64) -> P {
    [a[0] + d[0] * t, a[1] + d[1] * t, a[2] + d[2] * t]
}

/// Closest point to `p` on triangle `abc`.
pub fn closest_on_triangle(p: P, a: P, b: P, c: P) -> P {
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return lerp(a, ab, d1 / (d1 - d3));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return lerp(a, ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return lerp(b, sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [a[0] + ab[0] * v + ac[0] * w, a[1] + ab[1] * v + ac[1] * w, a[2] + ab[2] * v + ac[2] * w]
}

/// Solid angle of triangle `abc` seen from `p` (signed by orientation).
fn solid_angle(p: P, a: P, b: P, c: P) -> f64 {
    let (a, b, c) = (sub(a, p), sub(b, p), sub(c, p));
    let (la, lb, lc) = (norm(a), norm(b), norm(c));
    let num = dot(a, cross(b, c));
    let den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la;
    2.0 * num.atan2(den)
}

/// Signed distance of `p` to the closed mesh: negative inside.
pub fn signed_distance(p: P, vertices: &[[f32; 3]], triangles: &[[u32; 3]]) -> f64 {
    let d = unsigned_distance(p, vertices, triangles);
    if winding_number(p, vertices, triangles) > 0.5 { -d } else { d }
}

/// The distance from `p` to the nearest triangle, by visiting every triangle.
pub fn unsigned_distance(p: P, vertices: &[[f32; 3]], triangles: &[[u32; 3]]) -> f64 {
    let v = |i: u32| vertices[i as usize].map(f64::from);
    triangles
        .iter()
        .map(|t| norm(sub(p, closest_on_triangle(p, v(t[0]), v(t[1]), v(t[2])))))
        .fold(f64::INFINITY, f64::min)
}

/// The generalized winding number at `p`: the sum of every triangle's solid angle over 4π.
pub fn winding_number(p: P, vertices: &[[f32; 3]], triangles: &[[u32; 3]]) -> f64 {
    let v = |i: u32| vertices[i as usize].map(f64::from);
    let total: f64 = triangles.iter().map(|t| solid_angle(p, v(t[0]), v(t[1]), v(t[2]))).sum();
    total / (4.0 * std::f64::consts::PI)
}

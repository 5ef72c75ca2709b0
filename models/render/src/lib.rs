//! Pictures of a scene a person can read: a top view with height colours and axes in
//! normalized units, and a shaded perspective view, side by side in one PNG;
//! trajectories, if given, are drawn over both; and charts. Every picture is written
//! atomically (a failed drawing leaves the file as it was).

use std::path::Path;

use nalgebra::Vector3;
use ntm_common::{Scene, Trajectory};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The drawing backend failed (font, encoding, or writing the file).
    #[error("cannot render {path}: {detail}")]
    Draw {
        /// The output file.
        path: String,
        /// The backend's words.
        detail: String,
    },
}

/// Width and height of one view (pixels); the picture is two views wide.
const VIEW_PX: u32 = 800;

/// Registers the bundled font once; plotters looks fonts up by family name.
fn register_font() -> Result<(), String> {
    static ONCE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    ONCE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| "the bundled DejaVu font did not load".to_owned())
    })
    .clone()
}

fn trajectory_colour(i: usize) -> RGBColor {
    const PALETTE: [RGBColor; 8] = [
        RGBColor(228, 26, 28),
        RGBColor(55, 126, 184),
        RGBColor(77, 175, 74),
        RGBColor(152, 78, 163),
        RGBColor(255, 127, 0),
        RGBColor(166, 86, 40),
        RGBColor(247, 129, 191),
        RGBColor(20, 20, 20),
    ];
    PALETTE[i % PALETTE.len()]
}

/// Renders `scene` (and `trajectories`, if any) to a PNG at `path`.
pub fn render_png(scene: &Scene, trajectories: &[Trajectory], path: &Path) -> Result<(), RenderError> {
    png(path, (2 * VIEW_PX, VIEW_PX + 40), |root| draw(scene, trajectories, root))
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw_error(path: &Path, detail: String) -> RenderError {
    RenderError::Draw { path: path.display().to_string(), detail }
}

/// Draws a `size` (pixels) picture with `paint` and writes it to `path` atomically: the
/// backend writes the file itself, so it draws into `<path>.tmp.png` beside it (the
/// extension picks the format), which is synced and renamed over `path`; a failed drawing
/// leaves `path` as it was.
fn png(path: &Path, size: (u32, u32), paint: impl FnOnce(&Area) -> DrawResult) -> Result<(), RenderError> {
    register_font().map_err(|d| draw_error(path, d))?;
    let tmp = path.with_extension("tmp.png");
    let drawn = (|| -> DrawResult {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        paint(&root)?;
        root.present()?;
        drop(root);
        std::fs::File::open(&tmp)?.sync_all()?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    })();
    if drawn.is_err() {
        // Best effort: a leftover temporary picture is harmless but untidy.
        let _ = std::fs::remove_file(&tmp);
    }
    drawn.map_err(|e| draw_error(path, e.to_string()))
}

fn draw(scene: &Scene, trajectories: &[Trajectory], root: &Area) -> DrawResult {
    root.fill(&WHITE)?;
    let title = format!(
        "{}: {} obstacles, {} vertices, flyable z in [0, {:.2}] nu, {} m/nu, fingerprint {}",
        scene.name,
        scene.obstacle_count(),
        scene.mesh.vertices.len(),
        scene.bounds.max.z,
        scene.metres_per_unit,
        &scene.fingerprint()[..12]
    );
    let (head, body) = root.split_vertically(40);
    head.draw(&Text::new(title, (12, 10), ("sans-serif", 20).into_font()))?;
    let (left, right) = body.split_horizontally(VIEW_PX);
    top_view(scene, trajectories, &left)?;
    perspective_view(scene, trajectories, &right)?;
    Ok(())
}

fn vertex(scene: &Scene, i: u32) -> Vector3<f32> {
    Vector3::from(scene.mesh.vertices[i as usize])
}

fn normal(a: &Vector3<f32>, b: &Vector3<f32>, c: &Vector3<f32>) -> Vector3<f32> {
    (b - a).cross(&(c - a)).try_normalize(1e-12).unwrap_or_else(Vector3::z)
}

fn top_view(scene: &Scene, trajectories: &[Trajectory], area: &Area) -> DrawResult {
    let (b, ceiling) = (&scene.bounds, scene.bounds.max.z.max(1e-6));
    let mut chart = ChartBuilder::on(area)
        .caption("top view (colour = height)", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(b.min.x..b.max.x, b.min.y..b.max.y)?;
    chart.configure_mesh().x_desc("x (nu)").y_desc("y (nu)").light_line_style(RGBColor(235, 235, 235)).draw()?;
    // Upward faces, lowest first, so that roofs cover what lies under them.
    let mut faces: Vec<(f32, [Vector3<f32>; 3])> = scene
        .mesh
        .triangles
        .iter()
        .map(|t| [vertex(scene, t[0]), vertex(scene, t[1]), vertex(scene, t[2])])
        .filter(|[a, b, c]| normal(a, b, c).z > 1e-3)
        .map(|v| (v.iter().map(|p| p.z).fold(f32::MIN, f32::max), v))
        .collect();
    faces.sort_by(|a, b| a.0.total_cmp(&b.0));
    chart.draw_series(faces.iter().map(|(z, v)| {
        let colour = ViridisRGB::get_color(0.15 + 0.85 * (z / ceiling).clamp(0.0, 1.0));
        Polygon::new(v.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>(), colour.filled())
    }))?;
    for (i, t) in trajectories.iter().enumerate() {
        let c = trajectory_colour(i);
        let points: Vec<(f32, f32)> = t.waypoints().iter().map(|w| (w.position.x, w.position.y)).collect();
        chart.draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))?;
        chart.draw_series([
            Circle::new(points[0], 4, c.filled()),
            Circle::new(points[points.len() - 1], 4, c.stroke_width(2)),
        ])?;
    }
    Ok(())
}

/// A pinhole camera looking at the scene from a raised corner.
struct Camera {
    eye: Vector3<f32>,
    right: Vector3<f32>,
    up: Vector3<f32>,
    forward: Vector3<f32>,
    scale: f32,
    offset: (f32, f32),
}

impl Camera {
    fn looking_at(scene: &Scene, size: (u32, u32)) -> Self {
        let (lo, hi) = (scene.bounds.min.coords, scene.bounds.max.coords);
        let centre = (lo + hi) / 2.0;
        let extent = (hi - lo).norm();
        let eye = centre + Vector3::new(-0.75, -1.05, 0.8).normalize() * (1.6 * extent);
        let forward = (centre - eye).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let up = right.cross(&forward);
        let mut cam = Self { eye, right, up, forward, scale: 1.0, offset: (0.0, 0.0) };
        // Fit the flyable volume's corners into the view with a margin.
        let corners: Vec<(f32, f32)> = (0..8)
            .map(|k| {
                Vector3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                )
            })
            .filter_map(|p| cam.project_unit(&p))
            .collect();
        let (min_x, max_x) = corners.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (min_y, max_y) = corners.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let (w, h) = (size.0 as f32, size.1 as f32 - 30.0);
        cam.scale = 0.9 * (w / (max_x - min_x)).min(h / (max_y - min_y));
        cam.offset = (w / 2.0 - cam.scale * (min_x + max_x) / 2.0, 30.0 + h / 2.0 + cam.scale * (min_y + max_y) / 2.0);
        cam
    }

    /// Perspective-divided camera coordinates, or `None` behind the camera.
    fn project_unit(&self, p: &Vector3<f32>) -> Option<(f32, f32)> {
        let d = p - self.eye;
        let z = d.dot(&self.forward);
        (z > 1e-3).then(|| (d.dot(&self.right) / z, d.dot(&self.up) / z))
    }

    fn project(&self, p: &Vector3<f32>) -> Option<(i32, i32)> {
        let (x, y) = self.project_unit(p)?;
        Some(((self.offset.0 + self.scale * x) as i32, (self.offset.1 - self.scale * y) as i32))
    }

    fn depth(&self, p: &Vector3<f32>) -> f32 {
        (p - self.eye).dot(&self.forward)
    }
}

fn perspective_view(scene: &Scene, trajectories: &[Trajectory], area: &Area) -> DrawResult {
    area.draw(&Text::new("perspective view", (VIEW_PX as i32 / 2 - 70, 14), ("sans-serif", 18).into_font()))?;
    let cam = Camera::looking_at(scene, area.dim_in_pixel());
    let (lo, hi) = (scene.bounds.min.coords, scene.bounds.max.coords);
    let line = |a: Vector3<f32>, b: Vector3<f32>, style: ShapeStyle| -> DrawResult {
        if let (Some(p), Some(q)) = (cam.project(&a), cam.project(&b)) {
            area.draw(&PathElement::new(vec![p, q], style))?;
        }
        Ok(())
    };
    // Ground grid every 0.25 nu, then the flyable volume's ceiling outline.
    let grid = RGBColor(210, 210, 210).stroke_width(1);
    let steps = ((hi.x - lo.x) / 0.25).round() as i32;
    for k in 0..=steps {
        let f = lo.x + 0.25 * k as f32;
        line(Vector3::new(f, lo.y, 0.0), Vector3::new(f, hi.y, 0.0), grid)?;
        line(Vector3::new(lo.x, lo.y + 0.25 * k as f32, 0.0), Vector3::new(hi.x, lo.y + 0.25 * k as f32, 0.0), grid)?;
    }
    let ceiling = RGBColor(150, 170, 200).stroke_width(1);
    let c = [(lo.x, lo.y), (hi.x, lo.y), (hi.x, hi.y), (lo.x, hi.y)];
    for k in 0..4 {
        let (a, b) = (c[k], c[(k + 1) % 4]);
        line(Vector3::new(a.0, a.1, hi.z), Vector3::new(b.0, b.1, hi.z), ceiling)?;
        line(Vector3::new(a.0, a.1, 0.0), Vector3::new(a.0, a.1, hi.z), ceiling)?;
    }
    // Front faces, farthest first, Lambert-shaded, coloured by height.
    let light = Vector3::new(0.35, 0.25, 0.9).normalize();
    // (depth from the camera, corners in pixels, shaded colour)
    type ScreenFace = (f32, [(i32, i32); 3], RGBColor);
    let mut faces: Vec<ScreenFace> = Vec::with_capacity(scene.mesh.triangles.len());
    for t in &scene.mesh.triangles {
        let v = [vertex(scene, t[0]), vertex(scene, t[1]), vertex(scene, t[2])];
        let n = normal(&v[0], &v[1], &v[2]);
        let centroid = (v[0] + v[1] + v[2]) / 3.0;
        if n.dot(&(cam.eye - centroid)) <= 0.0 {
            continue;
        }
        let (Some(a), Some(b), Some(c)) = (cam.project(&v[0]), cam.project(&v[1]), cam.project(&v[2])) else {
            continue;
        };
        let base = ViridisRGB::get_color(0.15 + 0.85 * (centroid.z / hi.z.max(1e-6)).clamp(0.0, 1.0));
        let shade = 0.45 + 0.55 * n.dot(&light).max(0.0);
        let lit = RGBColor((base.0 as f32 * shade) as u8, (base.1 as f32 * shade) as u8, (base.2 as f32 * shade) as u8);
        faces.push((cam.depth(&centroid), [a, b, c], lit));
    }
    faces.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, p, colour) in &faces {
        area.draw(&Polygon::new(p.to_vec(), colour.filled()))?;
    }
    for (i, t) in trajectories.iter().enumerate() {
        let colour = trajectory_colour(i);
        let points: Vec<(i32, i32)> = t.waypoints().iter().filter_map(|w| cam.project(&w.position.coords)).collect();
        area.draw(&PathElement::new(points.clone(), colour.stroke_width(2)))?;
        if let (Some(first), Some(last)) = (points.first(), points.last()) {
            area.draw(&Circle::new(*first, 4, colour.filled()))?;
            area.draw(&Circle::new(*last, 4, colour.stroke_width(2)))?;
        }
    }
    Ok(())
}

/// One named series of `(x, y)` points for [`line_chart_png`].
pub type Series = (String, Vec<(f64, f64)>);

/// A line chart of `series` on log–log axes (both must be positive), e.g. time against
/// agent count.
pub fn line_chart_png(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series],
) -> Result<(), RenderError> {
    let pts = || series.iter().flat_map(|(_, p)| p.iter()).filter(|(x, y)| *x > 0.0 && *y > 0.0);
    let (x0, x1) = pts().fold((f64::MAX, f64::MIN), |(a, b), (x, _)| (a.min(*x), b.max(*x)));
    let (y0, y1) = pts().fold((f64::MAX, f64::MIN), |(a, b), (_, y)| (a.min(*y), b.max(*y)));
    if x0 > x1 || y0 > y1 {
        return Err(draw_error(path, "no positive points to draw".into()));
    }
    png(path, (900, 600), |root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(20)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((x0 * 0.8..x1 * 1.25).log_scale(), (y0 * 0.5..y1 * 2.0).log_scale())?;
        chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).draw()?;
        for (k, (name, p)) in series.iter().enumerate() {
            let colour = trajectory_colour(k);
            let p: Vec<(f64, f64)> = p.iter().copied().filter(|(x, y)| *x > 0.0 && *y > 0.0).collect();
            chart.draw_series(p.iter().map(|&c| Circle::new(c, 4, colour.filled())))?;
            chart
                .draw_series(LineSeries::new(p, colour.stroke_width(2)))?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
        Ok(())
    })
}

/// Grouped bars: one group per category, one bar per series (values in [0, 1]).
pub fn bar_chart_png(
    path: &Path,
    title: &str,
    categories: &[String],
    series: &[(String, Vec<f64>)],
) -> Result<(), RenderError> {
    let top = series.iter().flat_map(|(_, v)| v.iter().copied()).fold(0.0f64, f64::max).max(0.05) * 1.15;
    let (groups, bars) = (categories.len(), series.len().max(1));
    png(path, (1100, 600), |root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..groups as f64, 0.0..top)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - x.floor() - 0.5).abs() < 0.01 && i < groups { categories[i].clone() } else { String::new() }
            })
            .y_desc("rate")
            .draw()?;
        let width = 0.8 / bars as f64;
        for (k, (name, values)) in series.iter().enumerate() {
            let colour = trajectory_colour(k);
            chart
                .draw_series(values.iter().enumerate().map(|(g, v)| {
                    let x = g as f64 + 0.1 + width * k as f64;
                    Rectangle::new([(x, 0.0), (x + width * 0.9, *v)], colour.filled())
                }))?
                .label(name.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], colour.filled()));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
        Ok(())
    })
}

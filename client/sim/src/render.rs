//! Drawing the scene: wrist, the eight springs, gripper, peg, surface with its hole, the
//! hole axis and goal point, and the peg's path. tiny-skia rasterises (and encodes PNG);
//! `gif` encodes animations.

use std::io::Write;

use thiserror::Error;
use tiny_skia::{Color, FillRule, Paint, PathBuilder, PixmapPaint, Stroke, StrokeDash, Transform};

use crate::sim::{HoleFrame, SceneGeometry};

pub use tiny_skia::Pixmap;

#[derive(Debug, Error)]
pub enum RenderError {
    #[error("image size {0}x{1} is not drawable")]
    Size(u32, u32),
    #[error("PNG encoding failed: {0}")]
    Png(String),
    #[error("GIF encoding failed: {0}")]
    Gif(String),
}

/// The window of the world that is drawn, and its resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// World point at the image centre (su).
    pub center: [f32; 2],
    /// Pixels per scene unit.
    pub pixels_per_unit: f32,
    pub width: u32,
    pub height: u32,
}

impl Default for View {
    /// The hole at the lower middle, room for the arm's start positions above it.
    fn default() -> Self {
        View {
            center: [0.0, 0.8],
            pixels_per_unit: 120.0,
            width: 600,
            height: 540,
        }
    }
}

impl View {
    fn px(&self, p: [f32; 2]) -> (f32, f32) {
        (
            0.5 * self.width as f32 + (p[0] - self.center[0]) * self.pixels_per_unit,
            0.5 * self.height as f32 - (p[1] - self.center[1]) * self.pixels_per_unit,
        )
    }
}

fn rgb(r: u8, g: u8, b: u8) -> Paint<'static> {
    let mut paint = Paint::default();
    paint.set_color_rgba8(r, g, b, 255);
    paint.anti_alias = true;
    paint
}

fn polygon_path(view: &View, pts: &[[f32; 2]]) -> Option<tiny_skia::Path> {
    let mut pb = PathBuilder::new();
    let mut it = pts.iter();
    let first = it.next()?;
    let (x, y) = view.px(*first);
    pb.move_to(x, y);
    for p in it {
        let (x, y) = view.px(*p);
        pb.line_to(x, y);
    }
    pb.close();
    pb.finish()
}

fn polyline_path(view: &View, pts: &[[f32; 2]]) -> Option<tiny_skia::Path> {
    if pts.len() < 2 {
        return None;
    }
    let mut pb = PathBuilder::new();
    let (x, y) = view.px(pts[0]);
    pb.move_to(x, y);
    for p in &pts[1..] {
        let (x, y) = view.px(*p);
        pb.line_to(x, y);
    }
    pb.finish()
}

fn fill_outline(pixmap: &mut Pixmap, view: &View, pts: &[[f32; 2]], fill: &Paint, edge: &Paint) {
    if let Some(path) = polygon_path(view, pts) {
        pixmap.fill_path(&path, fill, FillRule::Winding, Transform::identity(), None);
        let stroke = Stroke {
            width: 1.5,
            ..Stroke::default()
        };
        pixmap.stroke_path(&path, edge, &stroke, Transform::identity(), None);
    }
}

/// Draws one frame: the scene `geometry`, the hole axis and goal of `frame`, and the peg's
/// `path` so far (one point per control step).
pub fn draw_scene(
    view: &View,
    geometry: &SceneGeometry,
    frame: &HoleFrame,
    path: &[[f32; 2]],
) -> Result<Pixmap, RenderError> {
    let mut pixmap =
        Pixmap::new(view.width, view.height).ok_or(RenderError::Size(view.width, view.height))?;
    pixmap.fill(Color::from_rgba8(247, 246, 240, 255));
    let id = Transform::identity();

    // Surface blocks (grey) — the hole is the gap between them.
    let surface_fill = rgb(120, 120, 118);
    let surface_edge = rgb(60, 60, 58);
    for poly in &geometry.surface {
        fill_outline(&mut pixmap, view, poly, &surface_fill, &surface_edge);
    }

    // Hole axis (dashed) and goal point.
    let axis_top = [
        frame.goal[0] + 2.5 * frame.n[0],
        frame.goal[1] + 2.5 * frame.n[1],
    ];
    if let Some(path) = polyline_path(view, &[frame.goal, axis_top]) {
        let stroke = Stroke {
            width: 1.0,
            dash: StrokeDash::new(vec![6.0, 5.0], 0.0),
            ..Stroke::default()
        };
        pixmap.stroke_path(&path, &rgb(90, 140, 90), &stroke, id, None);
    }
    let (gx, gy) = view.px(frame.goal);
    if let Some(circle) = PathBuilder::from_circle(gx, gy, 5.0) {
        pixmap.fill_path(&circle, &rgb(40, 160, 60), FillRule::Winding, id, None);
    }

    // Arm: gripper and peg, springs, wrist on top.
    let edge = rgb(30, 30, 30);
    let peg_fill = if geometry.contact {
        rgb(200, 60, 50)
    } else {
        rgb(70, 70, 80)
    };
    fill_outline(&mut pixmap, view, &geometry.peg, &peg_fill, &edge);
    fill_outline(
        &mut pixmap,
        view,
        &geometry.gripper,
        &rgb(230, 159, 0),
        &edge,
    );
    let spring_stroke = Stroke {
        width: 2.0,
        ..Stroke::default()
    };
    let spring_paint = rgb(0, 114, 178);
    for (a, b) in &geometry.springs {
        if let Some(line) = polyline_path(view, &[*a, *b]) {
            pixmap.stroke_path(&line, &spring_paint, &spring_stroke, id, None);
        }
    }
    fill_outline(
        &mut pixmap,
        view,
        &geometry.wrist,
        &rgb(86, 180, 233),
        &edge,
    );
    // Peg path on top, so it stays visible through the arm; a ring marks the start.
    let path_paint = rgb(214, 39, 40);
    if let Some(line) = polyline_path(view, path) {
        let stroke = Stroke {
            width: 2.0,
            ..Stroke::default()
        };
        pixmap.stroke_path(&line, &path_paint, &stroke, id, None);
    }
    for p in path {
        let (x, y) = view.px(*p);
        if let Some(dot) = PathBuilder::from_circle(x, y, 2.5) {
            pixmap.fill_path(&dot, &path_paint, FillRule::Winding, id, None);
        }
    }

    if let Some(first) = path.first() {
        let (x, y) = view.px(*first);
        if let Some(ring) = PathBuilder::from_circle(x, y, 6.0) {
            let stroke = Stroke {
                width: 2.0,
                ..Stroke::default()
            };
            pixmap.stroke_path(&ring, &path_paint, &stroke, id, None);
        }
    }
    Ok(pixmap)
}

/// Places panels side by side (for several φ in one picture).
pub fn side_by_side(panels: &[Pixmap]) -> Result<Pixmap, RenderError> {
    let width: u32 = panels.iter().map(Pixmap::width).sum();
    let height = panels.iter().map(Pixmap::height).max().unwrap_or(0);
    let mut out = Pixmap::new(width, height).ok_or(RenderError::Size(width, height))?;
    out.fill(Color::WHITE);
    let mut x = 0i32;
    for p in panels {
        out.draw_pixmap(
            x,
            0,
            p.as_ref(),
            &PixmapPaint::default(),
            Transform::identity(),
            None,
        );
        // A thin separator between panels.
        x += p.width() as i32;
    }
    Ok(out)
}

/// PNG bytes of a pixmap.
pub fn encode_png(pixmap: &Pixmap) -> Result<Vec<u8>, RenderError> {
    pixmap
        .encode_png()
        .map_err(|e| RenderError::Png(e.to_string()))
}

/// Writes an animated GIF, one frame per pixmap, `delay_cs` hundredths of a second each.
pub fn write_gif<W: Write>(out: W, frames: &[Pixmap], delay_cs: u16) -> Result<(), RenderError> {
    let Some(first) = frames.first() else {
        return Err(RenderError::Gif("no frames".into()));
    };
    let (w, h) = (first.width(), first.height());
    let (w16, h16) = match (u16::try_from(w), u16::try_from(h)) {
        (Ok(a), Ok(b)) => (a, b),
        _ => return Err(RenderError::Size(w, h)),
    };
    let gif_err = |e: gif::EncodingError| RenderError::Gif(e.to_string());
    let mut encoder = gif::Encoder::new(out, w16, h16, &[]).map_err(gif_err)?;
    encoder.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
    for pixmap in frames {
        if pixmap.width() != w || pixmap.height() != h {
            return Err(RenderError::Gif("frames differ in size".into()));
        }
        // Opaque background: premultiplied RGBA equals straight RGBA.
        let mut rgba = pixmap.data().to_vec();
        let mut frame = gif::Frame::from_rgba_speed(w16, h16, &mut rgba, 10);
        frame.delay = delay_cs;
        encoder.write_frame(&frame).map_err(gif_err)?;
    }
    Ok(())
}

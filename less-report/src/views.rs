//! Pictures of point clouds for the benchmark report: a range image (beams x azimuth columns, the sensor's
//! own view) and close-ups of single objects from the side and from above. Both are pixel buffers blitted
//! into a PNG with a title, like the bird's-eye view.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::chart::{text_style, write_png_with};
use crate::font::register_fonts;
use crate::ReportError;

/// Height of the title strip above a picture, pixels.
const TITLE_PX: u32 = 28;

fn check_png(png: &Path) -> Result<(), ReportError> {
    if png.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        Ok(())
    } else {
        Err(ReportError::input(png, "the picture is written as PNG: the file name needs the extension .png"))
    }
}

/// Writes a range image: `rows` beams (top beam first) x `cols` azimuth columns, row-major `cells`, each the
/// colour of the return in that cell or `None` where none came back (drawn black). Each beam is `row_px`
/// pixels high, so 64 beams stay readable beside 2000 columns.
pub fn range_image(
    rows: usize,
    cols: usize,
    cells: &[Option<[u8; 3]>],
    row_px: u32,
    title: &str,
    png: &Path,
) -> Result<(), ReportError> {
    check_png(png)?;
    if rows == 0 || cols == 0 || cells.len() != rows * cols {
        return Err(ReportError::input(png, format!("{} cells for {rows} beams x {cols} columns", cells.len())));
    }
    if !(1..=16).contains(&row_px) || cols > 16384 {
        return Err(ReportError::input(png, format!("{cols} columns of {row_px} px rows do not fit a picture")));
    }
    register_fonts();
    let (w, h) = (cols as u32, TITLE_PX + rows as u32 * row_px);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    for r in 0..rows {
        for c in 0..cols {
            let Some(rgb) = cells[r * cols + c] else { continue };
            for k in 0..row_px {
                let y = TITLE_PX + r as u32 * row_px + k;
                let i = 3 * (y * w + c as u32) as usize;
                buf[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }
    write_png_with(
        png,
        (w, h),
        |backend| backend.blit_bitmap((0, 0), (w, h), &buf).map_err(|e| e.to_string()),
        |root| {
            root.draw_text(
                title,
                &text_style(16.0).color(&WHITE).pos(Pos::new(HPos::Left, VPos::Center)),
                (8, TITLE_PX as i32 / 2),
            )?;
            Ok(())
        },
    )
}

/// Writes a close-up of one object: its points (metres, any frame with z up) seen from the side (x right,
/// z up) and from above (x right, y up), in two square panels of `panel_px` at one common scale, with a 1 m
/// bar. The views are centred on the points' bounding box.
pub fn closeup_views(
    points: &[[f32; 3]],
    colors: &[[u8; 3]],
    panel_px: u32,
    title: &str,
    png: &Path,
) -> Result<(), ReportError> {
    check_png(png)?;
    if points.is_empty() || points.len() != colors.len() {
        return Err(ReportError::input(
            png,
            format!("{} points and {} colours: a close-up needs points, one colour each", points.len(), colors.len()),
        ));
    }
    if !(64..=4096).contains(&panel_px) {
        return Err(ReportError::input(png, format!("panel size must be 64..=4096 px, got {panel_px}")));
    }
    if points.iter().flatten().any(|v| !v.is_finite()) {
        return Err(ReportError::input(png, "a point has a coordinate that is not a finite number"));
    }
    register_fonts();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let centre: Vec<f32> = (0..3).map(|a| (lo[a] + hi[a]) / 2.0).collect();
    // One scale for both panels: the largest extent fills 80% of a panel (at least 1 m across).
    let span = (0..3).map(|a| hi[a] - lo[a]).fold(1.0f32, f32::max);
    let px_per_m = 0.8 * panel_px as f32 / span;
    let (w, h) = (2 * panel_px, TITLE_PX + panel_px);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let dot = (panel_px / 200).max(2) as i64;
    let half = panel_px as f32 / 2.0;
    // Points nearer the viewer are drawn last, so they cover the ones behind (side view: smaller y is
    // nearer; top view: larger z).
    let mut order: Vec<usize> = (0..points.len()).collect();
    for (panel, (ax_u, ax_v, depth, nearer_larger)) in
        [(0usize, 2usize, 1usize, false), (0, 1, 2, true)].into_iter().enumerate()
    {
        order.sort_by(|&a, &b| {
            let (da, db) = (points[a][depth], points[b][depth]);
            if nearer_larger {
                da.total_cmp(&db)
            } else {
                db.total_cmp(&da)
            }
        });
        for &i in &order {
            let p = points[i];
            let x = half + (p[ax_u] - centre[ax_u]) * px_per_m;
            let y = half - (p[ax_v] - centre[ax_v]) * px_per_m;
            let (x0, y0) = (x as i64 - dot / 2, y as i64 - dot / 2);
            for yy in y0..y0 + dot {
                for xx in x0..x0 + dot {
                    if !(0..panel_px as i64).contains(&xx) || !(0..panel_px as i64).contains(&yy) {
                        continue;
                    }
                    let (gx, gy) = (panel as u32 * panel_px + xx as u32, TITLE_PX + yy as u32);
                    let k = 3 * (gy * w + gx) as usize;
                    buf[k..k + 3].copy_from_slice(&colors[i]);
                }
            }
        }
    }
    write_png_with(
        png,
        (w, h),
        |backend| backend.blit_bitmap((0, 0), (w, h), &buf).map_err(|e| e.to_string()),
        |root| {
            let white = text_style(16.0).color(&WHITE);
            root.draw_text(title, &white.pos(Pos::new(HPos::Left, VPos::Center)), (8, TITLE_PX as i32 / 2))?;
            for (panel, name) in ["side", "top"].into_iter().enumerate() {
                let x0 = (panel as u32 * panel_px) as i32 + 8;
                root.draw_text(
                    name,
                    &text_style(14.0).color(&WHITE).pos(Pos::new(HPos::Left, VPos::Top)),
                    (x0, TITLE_PX as i32 + 6),
                )?;
                // 1 m scale bar at the panel's bottom left.
                let y = h as i32 - 12;
                let len = px_per_m.round() as i32;
                root.draw(&Rectangle::new([(x0, y - 3), (x0 + len, y)], WHITE.filled()))?;
                root.draw_text(
                    "1 m",
                    &text_style(13.0).color(&WHITE).pos(Pos::new(HPos::Left, VPos::Bottom)),
                    (x0, y - 6),
                )?;
            }
            // A thin divider between the panels.
            root.draw(&Rectangle::new(
                [(panel_px as i32, TITLE_PX as i32), (panel_px as i32 + 1, h as i32)],
                RGBColor(90, 90, 90).filled(),
            ))?;
            Ok(())
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(png: &Path) -> image::RgbImage {
        image::open(png).unwrap().to_rgb8()
    }

    #[test]
    fn a_range_image_puts_each_return_in_its_beam_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("range.png");
        let (rows, cols) = (3, 40);
        let mut cells = vec![None; rows * cols];
        cells[cols + 30] = Some([200, 10, 10]);
        range_image(rows, cols, &cells, 4, "", &png).unwrap();
        let img = decode(&png);
        assert_eq!(img.dimensions(), (40, TITLE_PX + 12));
        for k in 0..4 {
            assert_eq!(img.get_pixel(30, TITLE_PX + 4 + k).0, [200, 10, 10]);
        }
        // Beams without a return stay black, the row above and below too.
        assert_eq!(img.get_pixel(30, TITLE_PX + 3).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(30, TITLE_PX + 8).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(29, TITLE_PX + 5).0, [0, 0, 0]);
    }

    #[test]
    fn a_close_up_shows_the_object_from_the_side_and_from_above() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("car.png");
        // A tall thin post at the centre (green) and a red point 1 m ahead of it on the ground.
        let mut pts: Vec<[f32; 3]> = (0..20).map(|k| [0.0, 0.0, k as f32 * 0.1]).collect();
        let mut col = vec![[0, 200, 0]; 20];
        pts.push([1.0, 0.0, 0.0]);
        col.push([220, 0, 0]);
        closeup_views(&pts, &col, 200, "", &png).unwrap();
        let img = decode(&png);
        assert_eq!(img.dimensions(), (400, TITLE_PX + 200));
        // Span 1.9 m fills 80% of 200 px: 84.2 px per metre. Side view: the red point lies 0.5 m right of the
        // box centre and 0.95 m below it; top view: 0.5 m right, at the centre line.
        let ppm = 0.8 * 200.0 / 1.9;
        let side = (100.0 + 0.5 * ppm, 100.0 + 0.95 * ppm);
        assert_eq!(img.get_pixel(side.0 as u32, TITLE_PX + side.1 as u32 - 1).0, [220, 0, 0]);
        let top = (200.0 + 100.0 + 0.5 * ppm, 100.0);
        assert_eq!(img.get_pixel(top.0 as u32, TITLE_PX + top.1 as u32).0, [220, 0, 0]);
        // From above the post is one spot of green at the left of the red point.
        assert_eq!(img.get_pixel((300.0 - 0.5 * ppm) as u32, TITLE_PX + 100).0, [0, 200, 0]);
    }

    #[test]
    fn bad_input_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("r.png");
        let err = range_image(2, 3, &[None; 5], 4, "t", &png).unwrap_err().to_string();
        assert!(err.contains("r.png") && err.contains("5 cells for 2 beams x 3 columns"), "{err}");
        let err = closeup_views(&[[0.0, 0.0, f32::NAN]], &[[1, 2, 3]], 200, "t", &png).unwrap_err().to_string();
        assert!(err.contains("finite"), "{err}");
        let err = closeup_views(&[], &[], 200, "t", &dir.path().join("c.svg")).unwrap_err().to_string();
        assert!(err.contains("c.svg") && err.contains(".png"), "{err}");
    }
}

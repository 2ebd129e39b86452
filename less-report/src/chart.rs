//! Charts for reports: grouped bar charts (PNG + SVG from one drawing routine), bird's-eye views
//! of point clouds, and palette legends.

use std::path::Path;

use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontTransform;
use serde::{Deserialize, Serialize};

use crate::font::{register_fonts, FONT_FAMILY};
use crate::fsutil::{commit, tmp_path_keep_ext, write_bytes_atomic};
use crate::ReportError;

/// Pixel size of every bar chart (PNG) and its SVG viewport.
pub const BAR_CHART_SIZE: (u32, u32) = (1000, 600);

/// A grouped bar chart: one group per category, one bar per series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BarChart {
    pub title: String,
    pub categories: Vec<String>,
    /// `(series name, one value per category)`; `None` (or <= 0 on a log axis) draws no bar.
    pub series: Vec<(String, Vec<Option<f64>>)>,
    pub y_label: String,
    pub log_y: bool,
    /// Error bars: per series (in `series` order), per category, a `[low, high]` interval drawn as a whisker
    /// over the bar (the 95% interval of a mean over seeds); empty (for all series or one), or `None` for a
    /// bar, draws none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<Vec<Option<[f64; 2]>>>,
}

type DrawResult<T, DB> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Tableau 10: distinct, colour-blind-friendlier than plotters' default palette for the first ten
/// series; beyond that plotters' 99-colour palette takes over.
const SERIES_COLORS: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

fn series_color(i: usize) -> RGBColor {
    match SERIES_COLORS.get(i) {
        Some(&(r, g, b)) => RGBColor(r, g, b),
        None => {
            let (r, g, b) = Palette99::pick(i).rgb();
            RGBColor(r, g, b)
        }
    }
}

pub(crate) fn text_style(px: f64) -> TextStyle<'static> {
    (FONT_FAMILY, px).into_font().color(&BLACK)
}

/// Writes the chart as `png` (raster, [`BAR_CHART_SIZE`]) and `svg` (vector, same layout).
pub fn bar_chart(chart: &BarChart, png: &Path, svg: &Path) -> Result<(), ReportError> {
    for (name, values) in &chart.series {
        if values.len() != chart.categories.len() {
            return Err(ReportError::input(
                png,
                format!("series `{name}` has {} values for {} categories", values.len(), chart.categories.len()),
            ));
        }
    }
    check_errors(
        png,
        chart.series.iter().map(|(n, _)| (n.as_str(), chart.categories.len(), "categories")),
        &chart.errors,
    )?;
    write_png_and_svg(chart, png, svg)
}

/// Error bars fit their chart: none at all, or one list per series, each empty or one entry per value
/// (`of` names the values), every interval from low to high.
fn check_errors<'a>(
    path: &Path,
    series: impl ExactSizeIterator<Item = (&'a str, usize, &'a str)>,
    errors: &[Vec<Option<[f64; 2]>>],
) -> Result<(), ReportError> {
    if errors.is_empty() {
        return Ok(());
    }
    if errors.len() != series.len() {
        return Err(ReportError::input(path, format!("{} error-bar series for {} series", errors.len(), series.len())));
    }
    for ((name, n, of), e) in series.zip(errors) {
        if !e.is_empty() && e.len() != n {
            return Err(ReportError::input(path, format!("series `{name}` has {} error bars for {n} {of}", e.len())));
        }
        if let Some([lo, hi]) = e
            .iter()
            .flatten()
            .find(|[lo, hi]| !matches!(lo.partial_cmp(hi), Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)))
        {
            return Err(ReportError::input(path, format!("series `{name}` has an error bar from {lo} to {hi}")));
        }
    }
    Ok(())
}

/// A chart drawn by one routine onto any backend (the PNG's and the SVG's).
trait Chart {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<(), DB>;
}

impl Chart for BarChart {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<(), DB> {
        draw_bar_chart(root, self)
    }
}

impl Chart for LineChart {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<(), DB> {
        draw_line_chart(root, self)
    }
}

/// Writes `chart` as `png` (raster, [`BAR_CHART_SIZE`]) and `svg` (vector, same layout).
fn write_png_and_svg(chart: &impl Chart, png: &Path, svg: &Path) -> Result<(), ReportError> {
    register_fonts();
    write_png(png, BAR_CHART_SIZE, |root| chart.draw(root))?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, BAR_CHART_SIZE).into_drawing_area();
        chart.draw(&root).map_err(|e| ReportError::draw(svg, e))?;
        root.present().map_err(|e| ReportError::draw(svg, e))?;
    }
    write_bytes_atomic(svg, text.as_bytes())
}

/// The title and the legend rows at the top of a chart; returns the height they take.
fn draw_header<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, title: &str, names: &[&str]) -> DrawResult<i32, DB> {
    let (w, _) = root.dim_in_pixel();
    let mut top = 10;
    if !title.is_empty() {
        let style = text_style(22.0).pos(Pos::new(HPos::Center, VPos::Top));
        root.draw_text(title, &style, (w as i32 / 2, top))?;
        top += 34;
    }
    Ok(top + draw_legend_rows(root, names, top)?)
}

/// Draws with `draw` onto a bitmap of `size` and saves it atomically as `path`.
fn write_png(
    path: &Path,
    size: (u32, u32),
    draw: impl for<'a> FnOnce(&DrawingArea<BitMapBackend<'a>, Shift>) -> DrawResult<(), BitMapBackend<'a>>,
) -> Result<(), ReportError> {
    write_png_with(path, size, |_| Ok(()), draw)
}

/// Like [`write_png`], with `prepare` running on the raw backend first (to blit a pixel buffer).
pub(crate) fn write_png_with(
    path: &Path,
    size: (u32, u32),
    prepare: impl for<'a> FnOnce(&mut BitMapBackend<'a>) -> Result<(), String>,
    draw: impl for<'a> FnOnce(&DrawingArea<BitMapBackend<'a>, Shift>) -> DrawResult<(), BitMapBackend<'a>>,
) -> Result<(), ReportError> {
    // The temporary name keeps the extension: the bitmap backend picks the encoder from it.
    let tmp = tmp_path_keep_ext(path);
    let result = (|| {
        let mut backend = BitMapBackend::new(&tmp, size);
        prepare(&mut backend)?;
        let root = backend.into_drawing_area();
        draw(&root).map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    })();
    // The backend saves on drop even after an error, so a failed drawing can leave the temporary
    // file behind; remove it rather than leave a half-drawn chart next to the real ones.
    match result {
        Ok(()) => commit(&tmp, path),
        Err(message) => {
            let _ = std::fs::remove_file(&tmp);
            Err(ReportError::draw(path, message))
        }
    }
}

/// Category labels: horizontal while they fit under their group, else rotated to read bottom-up,
/// shrunk if even that would take more than `MAX_LABEL_SHARE` of the height.
struct LabelLayout {
    font_px: f64,
    rotated: bool,
    area_px: u32,
}

const MAX_LABEL_SHARE: f64 = 0.3;
const Y_LABEL_AREA_PX: u32 = 75;
const SIDE_MARGIN_PX: u32 = 20;

impl LabelLayout {
    fn new<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, categories: &[String]) -> DrawResult<Self, DB> {
        let (w, h) = root.dim_in_pixel();
        let plot_w = w.saturating_sub(Y_LABEL_AREA_PX + 2 * SIDE_MARGIN_PX).max(1) as f64;
        let slot = plot_w / categories.len().max(1) as f64;
        let widest = |font_px: f64| -> DrawResult<f64, DB> {
            let mut max = 0u32;
            for c in categories {
                max = max.max(root.estimate_text_size(c, &text_style(font_px))?.0);
            }
            Ok(max as f64)
        };
        let mut font_px = 14.0;
        let max_w = widest(font_px)?;
        if max_w + 8.0 <= slot {
            return Ok(Self { font_px, rotated: false, area_px: (font_px * 1.5) as u32 + 12 });
        }
        // Rotated, the line height must fit the slot and the length the label area.
        let max_len = h as f64 * MAX_LABEL_SHARE;
        font_px = font_px.min(slot * 0.8);
        if max_w * font_px / 14.0 > max_len {
            font_px *= max_len / (max_w * font_px / 14.0);
        }
        font_px = font_px.max(7.0);
        let len = widest(font_px)?;
        Ok(Self { font_px, rotated: true, area_px: len as u32 + 16 })
    }
}

fn draw_bar_chart<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &BarChart) -> DrawResult<(), DB> {
    root.fill(&WHITE)?;
    let names: Vec<&str> = c.series.iter().map(|(n, _)| n.as_str()).collect();
    let top = draw_header(root, &c.title, &names)?;
    let area = root.margin(top as u32, 10, 10, SIDE_MARGIN_PX);
    let labels = LabelLayout::new(&area, &c.categories)?;

    // Values that can be drawn decide the y range; a log axis cannot show <= 0.
    let values: Vec<f64> = c
        .series
        .iter()
        .flat_map(|(_, v)| v.iter().flatten().copied())
        .chain(c.errors.iter().flatten().flatten().map(|[_, hi]| *hi))
        .filter(|v| v.is_finite() && (!c.log_y || *v > 0.0))
        .collect();
    let (min, max) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));

    if c.log_y {
        // The base is the decade strictly below the smallest value, so that value still shows as
        // a bar (a minimum of exactly 0.1 would otherwise get a zero-height bar at a base of 0.1).
        // The top gets a fifth of a decade of headroom rather than a whole decade.
        let (lo, hi) = if values.is_empty() { (1.0, 10.0) } else { (10f64.powf(min.log10().ceil() - 1.0), max * 1.6) };
        draw_bars(&area, c, &labels, (lo..hi).log_scale(), lo)
    } else {
        // Bars grow from zero, so zero is always in range; 5% headroom keeps the top bar off the frame.
        let (lo, hi) = if values.is_empty() { (0.0, 1.0) } else { (min.min(0.0), max.max(0.0)) };
        let pad = if hi > lo { 0.05 * (hi - lo) } else { 1.0 };
        let lo = if lo < 0.0 { lo - pad } else { lo };
        draw_bars(&area, c, &labels, lo..hi + pad, 0.0)
    }
}

/// The plotting part of the bar chart, generic over the y axis (linear or log) because plotters
/// gives them different coordinate types. `base` is where bars start.
fn draw_bars<DB, Y>(
    area: &DrawingArea<DB, Shift>,
    c: &BarChart,
    labels: &LabelLayout,
    y_spec: Y,
    base: f64,
) -> DrawResult<(), DB>
where
    DB: DrawingBackend,
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let n = c.categories.len().max(1);
    let mut ctx = ChartBuilder::on(area)
        .x_label_area_size(labels.area_px)
        .y_label_area_size(Y_LABEL_AREA_PX)
        .build_cartesian_2d(0f64..n as f64, y_spec)?;
    ctx.configure_mesh()
        .disable_x_mesh()
        // No numeric x ticks: the category names are drawn below, one per group centre.
        .x_labels(0)
        .y_label_formatter(&|v| fmt_tick(*v))
        .label_style(text_style(13.0))
        .axis_desc_style(text_style(15.0))
        .light_line_style(BLACK.mix(0.04))
        .bold_line_style(BLACK.mix(0.12))
        .draw()?;

    let k = c.series.len().max(1) as f64;
    let slot = 0.8 / k;
    for (j, (_, values)) in c.series.iter().enumerate() {
        let style = series_color(j).filled();
        ctx.draw_series(values.iter().enumerate().filter_map(|(i, v)| {
            let v = v.filter(|v| v.is_finite() && (!c.log_y || *v > 0.0))?;
            let x0 = i as f64 + 0.1 + j as f64 * slot;
            // A thin gap between neighbouring bars keeps same-height bars apart.
            Some(Rectangle::new([(x0, base), (x0 + slot * 0.9, v)], style))
        }))?;
    }
    // Whiskers over the bars they belong to: a vertical line from low to high with caps two thirds of a bar wide.
    let whisker = BLACK.stroke_width(2);
    for (j, errors) in c.errors.iter().enumerate() {
        for (i, e) in errors.iter().enumerate() {
            let Some([lo, hi]) = *e else { continue };
            let drawn = c.series.get(j).and_then(|(_, v)| v.get(i).copied().flatten()).is_some_and(|v| v.is_finite());
            if !drawn || !lo.is_finite() || !hi.is_finite() || (c.log_y && hi <= 0.0) {
                continue;
            }
            let lo = if c.log_y { lo.max(hi * 1e-3) } else { lo };
            let xc = i as f64 + 0.1 + j as f64 * slot + slot * 0.45;
            let cap = slot * 0.3;
            ctx.draw_series([
                PathElement::new(vec![(xc, lo), (xc, hi)], whisker),
                PathElement::new(vec![(xc - cap, lo), (xc + cap, lo)], whisker),
                PathElement::new(vec![(xc - cap, hi), (xc + cap, hi)], whisker),
            ])?;
        }
    }

    let (_, y_px) = ctx.plotting_area().get_pixel_range();
    let (ox, oy) = area.get_base_pixel();
    if !c.y_label.is_empty() {
        // Drawn here rather than with the mesh's `y_desc`, which plotters 0.3.7 leaves unrotated
        // in bitmaps (the SVG is fine).
        let style = text_style(15.0).transform(FontTransform::Rotate270).pos(Pos::new(HPos::Center, VPos::Top));
        area.draw_text(&c.y_label, &style, (2, (y_px.start + y_px.end) / 2 - oy))?;
    }
    let style = if labels.rotated {
        text_style(labels.font_px).transform(FontTransform::Rotate270).pos(Pos::new(HPos::Right, VPos::Center))
    } else {
        text_style(labels.font_px).pos(Pos::new(HPos::Center, VPos::Top))
    };
    for (i, name) in c.categories.iter().enumerate() {
        let (px, _) = ctx.backend_coord(&(i as f64 + 0.5, base));
        area.draw_text(name, &style, (px - ox, y_px.end - oy + 6))?;
    }
    Ok(())
}

/// One swatch and name per series, centred in rows under the title; returns the height used.
/// Drawn outside the plot so it can never hide a bar.
fn draw_legend_rows<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    series: &[&str],
    top: i32,
) -> DrawResult<i32, DB> {
    const ROW_PX: i32 = 22;
    const SWATCH_PX: i32 = 14;
    if series.is_empty() {
        return Ok(0);
    }
    let style = text_style(14.0);
    let (w, _) = root.dim_in_pixel();
    let max_row = w as i32 - 2 * SIDE_MARGIN_PX as i32;
    // Greedy rows of (series index, item width).
    let mut rows: Vec<Vec<(usize, i32)>> = vec![vec![]];
    let mut row_w = 0;
    for (i, name) in series.iter().enumerate() {
        let item = SWATCH_PX + 6 + root.estimate_text_size(name, &style)?.0 as i32 + 20;
        if row_w + item > max_row && !rows.last().unwrap().is_empty() {
            rows.push(vec![]);
            row_w = 0;
        }
        rows.last_mut().unwrap().push((i, item));
        row_w += item;
    }
    let label_style = style.pos(Pos::new(HPos::Left, VPos::Center));
    for (r, row) in rows.iter().enumerate() {
        let total: i32 = row.iter().map(|(_, w)| w).sum::<i32>() - 20;
        let mut x = (w as i32 - total) / 2;
        let y = top + r as i32 * ROW_PX;
        for &(i, item) in row {
            root.draw(&Rectangle::new([(x, y + 2), (x + SWATCH_PX, y + 2 + SWATCH_PX)], series_color(i).filled()))?;
            root.draw_text(series[i], &label_style, (x + SWATCH_PX + 6, y + 2 + SWATCH_PX / 2))?;
            x += item;
        }
    }
    Ok(rows.len() as i32 * ROW_PX + 6)
}

/// A line chart: one polyline with markers per series over a shared numeric x axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineChart {
    pub title: String,
    /// `(series name, points (x, y))`, drawn in the order given; non-finite points (and x <= 0 on a log
    /// axis) are skipped.
    pub series: Vec<(String, Vec<(f64, f64)>)>,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    /// Error bars: per series, per point (in `series` order), a `[low, high]` interval of y drawn as a
    /// vertical whisker in the series' colour; empty (for all series or one), or `None` for a point, draws none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<Vec<Option<[f64; 2]>>>,
}

/// Writes the line chart as `png` and `svg` ([`BAR_CHART_SIZE`]).
pub fn line_chart(chart: &LineChart, png: &Path, svg: &Path) -> Result<(), ReportError> {
    let drawable = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite() && (!chart.log_x || x > 0.0);
    if !chart.series.iter().any(|(_, p)| p.iter().any(drawable)) {
        return Err(ReportError::input(png, "a line chart needs at least one finite point".to_string()));
    }
    check_errors(png, chart.series.iter().map(|(n, p)| (n.as_str(), p.len(), "points")), &chart.errors)?;
    write_png_and_svg(chart, png, svg)
}

fn draw_line_chart<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &LineChart) -> DrawResult<(), DB> {
    root.fill(&WHITE)?;
    let names: Vec<&str> = c.series.iter().map(|(n, _)| n.as_str()).collect();
    let top = draw_header(root, &c.title, &names)?;
    let area = root.margin(top as u32, 10, 10, SIDE_MARGIN_PX);
    let whisker_ends = c.series.iter().zip(&c.errors).flat_map(|((_, p), e)| {
        p.iter().zip(e).filter_map(|(&(x, _), e)| e.map(|[lo, hi]| [(x, lo), (x, hi)])).flatten()
    });
    let pts: Vec<(f64, f64)> = c
        .series
        .iter()
        .flat_map(|(_, p)| p.iter().copied())
        .chain(whisker_ends)
        .filter(|&(x, y)| x.is_finite() && y.is_finite() && (!c.log_x || x > 0.0))
        .collect();
    let fold = |f: fn(&(f64, f64)) -> f64| {
        pts.iter().map(f).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
    };
    let ((x0, x1), (y0, y1)) = (fold(|p| p.0), fold(|p| p.1));
    // mIoU-like values start at zero; 8% headroom keeps the top marker off the frame.
    let (y0, y1) = (y0.min(0.0), if y1 > y0.min(0.0) { y1 * 1.08 } else { y0.min(0.0) + 1.0 });
    if c.log_x {
        let (lo, hi) = if x1 > x0 { (x0 / 1.25, x1 * 1.25) } else { (x0 / 2.0, x0 * 2.0) };
        // plotters ticks a log axis at powers of ten only, often one or none over a curve's range: tick
        // 1, 2 and 5 of every decade instead.
        let mut ticks = Vec::new();
        let mut decade = 10f64.powf(lo.log10().floor());
        while decade <= hi {
            ticks.extend([decade, 2.0 * decade, 5.0 * decade].into_iter().filter(|t| (lo..=hi).contains(t)));
            decade *= 10.0;
        }
        draw_lines(&area, c, (lo..hi).log_scale().with_key_points(ticks), y0..y1)
    } else {
        let pad = if x1 > x0 { 0.05 * (x1 - x0) } else { 1.0 };
        draw_lines(&area, c, (x0 - pad)..(x1 + pad), y0..y1)
    }
}

fn draw_lines<DB, X>(
    area: &DrawingArea<DB, Shift>,
    c: &LineChart,
    x_spec: X,
    y: std::ops::Range<f64>,
) -> DrawResult<(), DB>
where
    DB: DrawingBackend,
    X: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
{
    let mut ctx = ChartBuilder::on(area)
        .x_label_area_size(50)
        .y_label_area_size(Y_LABEL_AREA_PX)
        .build_cartesian_2d(x_spec, y)?;
    ctx.configure_mesh()
        .x_label_formatter(&|v| fmt_tick(*v))
        .y_label_formatter(&|v| fmt_tick(*v))
        .x_desc(c.x_label.as_str())
        .label_style(text_style(13.0))
        .axis_desc_style(text_style(15.0))
        .light_line_style(BLACK.mix(0.04))
        .bold_line_style(BLACK.mix(0.12))
        .draw()?;
    for (j, (_, points)) in c.series.iter().enumerate() {
        let color = series_color(j);
        let p: Vec<(f64, f64)> =
            points.iter().copied().filter(|&(x, y)| x.is_finite() && y.is_finite() && (!c.log_x || x > 0.0)).collect();
        ctx.draw_series(LineSeries::new(p.clone(), color.stroke_width(2)))?;
        ctx.draw_series(p.into_iter().map(|q| Circle::new(q, 4, color.filled())))?;
        // Its whiskers: a vertical line from low to high with 5-pixel caps.
        let errors = c.errors.get(j).map_or(&[][..], |e| e.as_slice());
        for (&(x, y), e) in points.iter().zip(errors) {
            let Some([lo, hi]) = *e else { continue };
            if !(x.is_finite() && y.is_finite() && lo.is_finite() && hi.is_finite()) || (c.log_x && x <= 0.0) {
                continue;
            }
            let style = color.stroke_width(2);
            ctx.draw_series([PathElement::new(vec![(x, lo), (x, hi)], style)])?;
            for end in [lo, hi] {
                ctx.draw_series([EmptyElement::at((x, end)) + PathElement::new(vec![(-5, 0), (5, 0)], style)])?;
            }
        }
    }
    let (_, y_px) = ctx.plotting_area().get_pixel_range();
    let (_, oy) = area.get_base_pixel();
    if !c.y_label.is_empty() {
        // As for the bar chart: plotters leaves `y_desc` unrotated in bitmaps.
        let style = text_style(15.0).transform(FontTransform::Rotate270).pos(Pos::new(HPos::Center, VPos::Top));
        area.draw_text(&c.y_label, &style, (2, (y_px.start + y_px.end) / 2 - oy))?;
    }
    Ok(())
}

/// Tick labels without float noise; scientific outside [1e-3, 1e5).
fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// Writes a bird's-eye view of `points_xy` (metres, sensor frame: x forward, y left) as a square
/// PNG of `size_px`: black background, sensor at the centre, forward up, left left, `extent_m`
/// from the centre to each edge, one pixel per point (2x2 from 1500 px on, so points stay
/// visible), a title and a scale bar. Points outside the square or not finite are skipped.
///
/// Points go straight into an RGB buffer rather than through plotters' per-element drawing,
/// which keeps 600k points in the milliseconds.
pub fn bev_image(
    points_xy: &[[f32; 2]],
    colors: &[[u8; 3]],
    extent_m: f32,
    size_px: u32,
    title: &str,
    png: &Path,
) -> Result<(), ReportError> {
    if points_xy.len() != colors.len() {
        return Err(ReportError::input(png, format!("{} points but {} colours", points_xy.len(), colors.len())));
    }
    // Checked first: the encoder is chosen from the extension, and without `.png` it fails only after
    // drawing, naming the temporary file's extension instead of the one given.
    if !png.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
        let got = png.extension().map_or_else(|| "none".to_string(), |e| format!(".{}", e.to_string_lossy()));
        return Err(ReportError::input(
            png,
            format!("a bird's-eye view is written as PNG: the file name needs the extension .png (got {got})"),
        ));
    }
    if !(extent_m.is_finite() && extent_m > 0.0) {
        return Err(ReportError::input(png, format!("extent must be positive, got {extent_m} m")));
    }
    if !(16..=16384).contains(&size_px) {
        return Err(ReportError::input(png, format!("size must be 16..=16384 px, got {size_px}")));
    }
    register_fonts();

    let s = size_px as usize;
    let mut buf = vec![0u8; s * s * 3];
    let half = size_px as f32 / 2.0;
    let px_per_m = size_px as f32 / (2.0 * extent_m);
    let dot = if size_px >= 1500 { 2 } else { 1 };
    for (p, rgb) in points_xy.iter().zip(colors) {
        let col = half - p[1] * px_per_m;
        let row = half - p[0] * px_per_m;
        // Written as a positive range test so NaN coordinates fail it too.
        if !(col >= 0.0 && col < size_px as f32 && row >= 0.0 && row < size_px as f32) {
            continue;
        }
        let (c0, r0) = (col as usize, row as usize);
        for r in r0..(r0 + dot).min(s) {
            for c in c0..(c0 + dot).min(s) {
                let i = 3 * (r * s + c);
                buf[i..i + 3].copy_from_slice(rgb);
            }
        }
    }

    write_png_with(
        png,
        (size_px, size_px),
        |backend| backend.blit_bitmap((0, 0), (size_px, size_px), &buf).map_err(|e| e.to_string()),
        |root| draw_bev_overlay(root, title, extent_m, px_per_m),
    )
}

/// Title (top left) and scale bar (bottom left) over the blitted points.
fn draw_bev_overlay<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    extent_m: f32,
    px_per_m: f32,
) -> DrawResult<(), DB> {
    let (size, _) = root.dim_in_pixel();
    let font_px = (size as f64 / 40.0).clamp(10.0, 36.0);
    let margin = (size as i32 / 40).max(4);
    let white = text_style(font_px).color(&WHITE);
    if !title.is_empty() {
        root.draw_text(title, &white.pos(Pos::new(HPos::Left, VPos::Top)), (margin, margin))?;
    }
    // The longest 1-2-5 length that fits a fifth of the image width (e.g. 20 m at 50 m extent).
    let target = 0.4 * extent_m;
    let bar_m = [0.1f32, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0]
        .into_iter()
        .rev()
        .find(|&m| m <= target)
        .unwrap_or(0.1);
    let bar_px = (bar_m * px_per_m).round() as i32;
    let thick = (size as i32 / 250).max(2);
    let (x0, y1) = (margin, size as i32 - margin);
    root.draw(&Rectangle::new([(x0, y1 - thick), (x0 + bar_px, y1)], WHITE.filled()))?;
    // End ticks make the bar read as a measured length, not a decoration.
    for x in [x0, x0 + bar_px - thick] {
        root.draw(&Rectangle::new([(x, y1 - 3 * thick), (x + thick, y1)], WHITE.filled()))?;
    }
    let label = if bar_m >= 1.0 { format!("{bar_m} m") } else { format!("{} cm", bar_m * 100.0) };
    root.draw_text(&label, &white.pos(Pos::new(HPos::Center, VPos::Bottom)), (x0 + bar_px / 2, y1 - 3 * thick - 4))?;
    Ok(())
}

/// Writes a small legend for a colour palette: one swatch and name per row, white background.
pub fn legend_image(entries: &[(String, [u8; 3])], png: &Path) -> Result<(), ReportError> {
    const ROW_PX: u32 = 24;
    const SWATCH_PX: i32 = 16;
    const PAD: u32 = 10;
    register_fonts();
    let style = text_style(15.0);
    let mut text_w = 0;
    for (name, _) in entries {
        let (w, _) = style.font.box_size(name).map_err(|e| ReportError::draw(png, e))?;
        text_w = text_w.max(w);
    }
    let size = (2 * PAD + SWATCH_PX as u32 + 8 + text_w, 2 * PAD + ROW_PX * entries.len().max(1) as u32);
    write_png(png, size, |root| {
        root.fill(&WHITE)?;
        let label_style = style.pos(Pos::new(HPos::Left, VPos::Center));
        for (i, (name, [r, g, b])) in entries.iter().enumerate() {
            let y = (PAD + ROW_PX * i as u32 + (ROW_PX - SWATCH_PX as u32) / 2) as i32;
            let x = PAD as i32;
            let swatch = [(x, y), (x + SWATCH_PX, y + SWATCH_PX)];
            root.draw(&Rectangle::new(swatch, RGBColor(*r, *g, *b).filled()))?;
            // A thin frame keeps white or very light swatches visible.
            root.draw(&Rectangle::new(swatch, BLACK.mix(0.5)))?;
            root.draw_text(name, &label_style, (x + SWATCH_PX + 8, y + SWATCH_PX / 2))?;
        }
        Ok(())
    })
}

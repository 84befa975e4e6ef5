//! Pictures: the sweep heat map. One style for every plot kpde draws.
//!
//! Text needs a font: plotters is built without system font discovery (which would need
//! fontconfig), so a TrueType font is looked up in the usual places (DejaVu Sans, Liberation
//! Sans, or the file named by `KPDE_FONT`). Without one, the pictures are drawn without text.

use crate::metrics::power_of_two;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use std::path::Path;
use std::sync::OnceLock;

const FONT: &str = "kpde-sans";

/// Run `$body` with `root` bound to a bitmap (PNG) or SVG drawing area, by the extension.
macro_rules! with_backend {
    ($p:expr, $size:expr, |$root:ident| $body:block) => {{
        if $p.extension().is_some_and(|e| e == "svg") {
            let $root = SVGBackend::new($p, $size).into_drawing_area();
            $body
        } else {
            let $root = BitMapBackend::new($p, $size).into_drawing_area();
            $body
        }
    }};
}

/// Register a font once; true if one was found.
pub fn font_available() -> bool {
    static FOUND: OnceLock<bool> = OnceLock::new();
    *FOUND.get_or_init(|| {
        let mut candidates: Vec<String> = std::env::var("KPDE_FONT").into_iter().collect();
        candidates.extend(
            [
                "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/TTF/DejaVuSans.ttf",
                "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
                "/Library/Fonts/Arial.ttf",
                "C:\\Windows\\Fonts\\arial.ttf",
            ]
            .map(String::from),
        );
        for c in candidates {
            if let Ok(bytes) = std::fs::read(&c) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// A picture could not be drawn or written (plotters' or the file system's message).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct PlotError(pub String);

impl From<&str> for PlotError {
    fn from(s: &str) -> Self {
        PlotError(s.to_string())
    }
}

fn err(e: impl std::fmt::Display) -> PlotError {
    PlotError(e.to_string())
}

/// A heat map of log10(linf_error) over (ν_ε, ν_h), laid out like the paper's tables (rows
/// h from coarse to fine downwards, columns ε from large to small to the right).
/// `results` are (h, ε, error) with None for a failed entry.
pub fn heatmap_png(path: &Path, results: &[(f64, f64, Option<f64>)], title: &str) -> Result<(), PlotError> {
    let cells: Vec<(i32, i32, f64)> = results
        .iter()
        .filter_map(|&(h, eps, e)| Some((power_of_two(h)?, power_of_two(eps)?, e?.log10())))
        .filter(|c| c.2.is_finite())
        .collect();
    if cells.is_empty() {
        return Err("no entry with h and eps powers of two and a finite error".into());
    }
    let (hmin, hmax) = (
        cells.iter().map(|c| c.0).min().unwrap(),
        cells.iter().map(|c| c.0).max().unwrap(),
    );
    let (emin, emax) = (
        cells.iter().map(|c| c.1).min().unwrap(),
        cells.iter().map(|c| c.1).max().unwrap(),
    );
    let (vmin, vmax) = cells
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| (a.min(c.2), b.max(c.2)));
    // One entry (or all equal): a scale of width zero would put every colour at 0/0 (the
    // colour map panics on NaN); centre them on a scale one unit wide each way.
    let (vmin, vmax) = if vmax > vmin {
        (vmin, vmax)
    } else {
        (vmin - 1.0, vmax + 1.0)
    };
    let text = font_available();
    let ncols = (emax - emin + 1) as u32;
    let nrows = (hmax - hmin + 1) as u32;
    let cell = 90u32;
    let (left, top, right, bottom) = (110u32, 70u32, 140u32, 40u32);
    let (w, h) = (left + ncols * cell + right, top + nrows * cell + bottom);
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let font = |size: f64| (FONT, size).into_font();
    for &(nh, ne, v) in &cells {
        // Column: ε from the largest (left) to the smallest; row: h from the largest (top).
        let col = (emax - ne) as u32;
        let row = (hmax - nh) as u32;
        let (x0, y0) = ((left + col * cell) as i32, (top + row * cell) as i32);
        let color = ViridisRGB::get_color_normalized(v, vmin, vmax);
        root.draw(&Rectangle::new(
            [(x0, y0), (x0 + cell as i32, y0 + cell as i32)],
            color.filled(),
        ))
        .map_err(err)?;
        if text {
            let fg = if (v - vmin) / (vmax - vmin).max(1e-12) > 0.6 {
                BLACK
            } else {
                WHITE
            };
            root.draw(&Text::new(
                format!("{:.1e}", 10f64.powf(v)),
                (x0 + 8, y0 + cell as i32 / 2 - 8),
                font(17.0).color(&fg),
            ))
            .map_err(err)?;
        }
    }
    if text {
        root.draw(&Text::new(
            format!("{title}: log10 of the error"),
            (left as i32, 20),
            font(22.0),
        ))
        .map_err(err)?;
        for ne in emin..=emax {
            let col = (emax - ne) as u32;
            root.draw(&Text::new(
                format!("eps = 2^{ne}"),
                ((left + col * cell + 8) as i32, top as i32 - 24),
                font(16.0),
            ))
            .map_err(err)?;
        }
        for nh in hmin..=hmax {
            let row = (hmax - nh) as u32;
            root.draw(&Text::new(
                format!("h = 2^{nh}"),
                (12, (top + row * cell + cell / 2 - 8) as i32),
                font(16.0),
            ))
            .map_err(err)?;
        }
    }
    // Colour bar.
    let bx = (left + ncols * cell + 30) as i32;
    let steps = 100;
    let bar_h = (nrows * cell) as i32;
    for i in 0..steps {
        let v = vmax - (vmax - vmin) * i as f64 / steps as f64;
        let y0 = top as i32 + bar_h * i / steps;
        let y1 = top as i32 + bar_h * (i + 1) / steps;
        root.draw(&Rectangle::new(
            [(bx, y0), (bx + 24, y1)],
            ViridisRGB::get_color_normalized(v, vmin, vmax).filled(),
        ))
        .map_err(err)?;
    }
    if text {
        root.draw(&Text::new(format!("{vmax:.1}"), (bx + 30, top as i32), font(15.0)))
            .map_err(err)?;
        root.draw(&Text::new(
            format!("{vmin:.1}"),
            (bx + 30, top as i32 + bar_h - 15),
            font(15.0),
        ))
        .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// A work-precision diagram: error against wall time, both on log scales, one point per
/// run, labelled with its (h, ε).
pub fn work_precision_png(
    path: &Path,
    points: &[(f64, f64, String, String)],
    marked: Option<&(f64, f64, String)>,
    title: &str,
) -> Result<(), PlotError> {
    let marked = marked.map(|m| (m.0, m.1, m.2.clone(), String::new()));
    let marked = marked.as_ref();
    let pts: Vec<&(f64, f64, String, String)> =
        points.iter().chain(marked).filter(|p| p.0 > 0.0 && p.1 > 0.0).collect();
    if pts.is_empty() {
        return Err("no run with a positive time and error".into());
    }
    let (tmin, tmax) = pts
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (emin, emax) = pts
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let text = font_available();
    with_backend!(path, (800, 600), |root| {
        root.fill(&WHITE).map_err(err)?;
        let mut builder = ChartBuilder::on(&root);
        builder.margin(20);
        if text {
            builder
                .caption(format!("{title}: error against wall time"), (FONT, 22))
                .x_label_area_size(45)
                .y_label_area_size(70);
        }
        let mut chart = builder
            .build_cartesian_2d(
                (tmin / 2.0..tmax * 2.0).log_scale(),
                (emin / 3.0..emax * 3.0).log_scale(),
            )
            .map_err(err)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("wall time (s)")
                .y_desc("linf_error")
                .label_style((FONT, 15))
                .x_label_formatter(&|v| format!("{v:.3}"))
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .draw()
                .map_err(err)?;
        }
        let line: Vec<&&(f64, f64, String, String)> = pts
            .iter()
            .filter(|p| marked.is_none_or(|m| !std::ptr::eq(**p, m)))
            .collect();
        // One line per group (the kernel kind), in the order the groups first appear.
        let mut groups: Vec<&str> = Vec::new();
        for p in &line {
            if !groups.contains(&p.3.as_str()) {
                groups.push(&p.3);
            }
        }
        let colours = [BLUE, RGBColor(0, 140, 0), MAGENTA, RGBColor(200, 120, 0), BLACK];
        for (g, name) in groups.iter().enumerate() {
            let colour = colours[g % colours.len()];
            let mut sorted: Vec<(f64, f64)> = line.iter().filter(|p| p.3 == *name).map(|p| (p.0, p.1)).collect();
            sorted.sort_by(|a, b| a.0.partial_cmp(&b.0).expect("finite"));
            let series = chart
                .draw_series(LineSeries::new(sorted.clone(), colour.stroke_width(2)))
                .map_err(err)?;
            if text && groups.len() > 1 {
                series
                    .label(name.to_string())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
            }
            chart
                .draw_series(sorted.iter().map(|p| Circle::new(*p, 5, colour.filled())))
                .map_err(err)?;
        }
        if text && groups.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font((FONT, 15))
                .draw()
                .map_err(err)?;
        }
        if let Some(m) = marked.filter(|m| m.0 > 0.0 && m.1 > 0.0) {
            // The point `--tol` chose, at its total time (pilots included).
            chart
                .draw_series(std::iter::once(TriangleMarker::new((m.0, m.1), 9, RED.filled())))
                .map_err(err)?;
        }
        if text {
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Text::new(p.2.clone(), (p.0 * 1.08, p.1), (FONT, 14))),
                )
                .map_err(err)?;
        }
        root.present().map_err(err)?;
        Ok(())
    })
}

/// Write through a temporary file and rename (pictures are written atomically too).
fn atomic_png(path: &Path, draw: impl FnOnce(&Path) -> Result<(), PlotError>) -> Result<(), PlotError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "png".into());
    let tmp = path.with_extension(format!("tmp-{}.{ext}", std::process::id()));
    draw(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        err(e)
    })
}

/// A 1-D snapshot: \[ρ\] (over the exact solution, a wider red line) against x. PNG, or SVG for a
/// path ending in `.svg`.
pub fn curve_png(
    path: &Path,
    grid: &crate::grid::Grid,
    recon: &[f64],
    exact: Option<&[f64]>,
    title: &str,
) -> Result<(), PlotError> {
    atomic_png(path, |p| {
        let xs: Vec<f64> = (0..grid.len()).map(|i| grid.coord(0, i)).collect();
        // A bitmap has a few hundred pixel columns: only the points that draw the curve are
        // passed on ([`column_points`]). An SVG keeps every point, for zooming in.
        let thin = p.extension().is_none_or(|e| e != "svg");
        with_backend!(p, (800, 500), |root| {
            draw_curve(&root, &xs, recon, exact, title, thin)
        })
    })
}

/// Draw [`curve_png`]'s picture on `root` (`thin`: through [`column_points`]).
fn draw_curve<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    xs: &[f64],
    recon: &[f64],
    exact: Option<&[f64]>,
    title: &str,
    thin: bool,
) -> Result<(), PlotError> {
    let (lo, hi) = recon
        .iter()
        .chain(exact.unwrap_or(&[]).iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
    let pad = 0.05 * (hi - lo).max(1e-12);
    let text = font_available();
    root.fill(&WHITE).map_err(err)?;
    let mut b = ChartBuilder::on(root);
    b.margin(20);
    if text {
        b.caption(title, (FONT, 20)).x_label_area_size(35).y_label_area_size(55);
    }
    let mut chart = b
        .build_cartesian_2d(xs[0]..*xs.last().unwrap_or(&1.0), (lo - pad)..(hi + pad))
        .map_err(err)?;
    if text {
        chart
            .configure_mesh()
            .x_desc("x")
            .label_style((FONT, 14))
            .draw()
            .map_err(err)?;
    }
    let area = chart.plotting_area().clone();
    let column = |x: f64| area.map_coordinate(&(x, 0.0)).0;
    let points = |ys: &[f64]| -> Vec<(f64, f64)> {
        match thin {
            true => column_points(xs, ys, column),
            false => xs.iter().copied().zip(ys.iter().copied()).collect(),
        }
    };
    if let Some(e) = exact {
        // Three pixels wide, under [ρ]: the one-pixel line moved by each offset of a 3 × 3
        // square. (plotters' own wide strokes join segments by their directions, which
        // depend on every point; these copies are exactly what the thinned points draw.)
        let plot = area.strip_coord_spec();
        let (bx, by) = area.get_base_pixel();
        let line: Vec<(i32, i32)> = points(e)
            .iter()
            .map(|p| {
                let (a, b) = area.map_coordinate(p);
                (a - bx, b - by)
            })
            .collect();
        for dx in -1..=1 {
            for dy in -1..=1 {
                let moved = line.iter().map(|&(a, b)| (a + dx, b + dy)).collect::<Vec<_>>();
                plot.draw(&PathElement::new(moved, RED)).map_err(err)?;
            }
        }
    }
    chart
        .draw_series(LineSeries::new(points(recon), BLUE.stroke_width(1)))
        .map_err(err)?;
    root.present().map_err(err)
}

/// The points of the polyline (xs\[i\], ys\[i\]) that a raster needs to draw it: with
/// `column(x)` the pixel column of x (xs increasing), per column the first point, the lowest
/// and the highest, and the last, in their order. Between two consecutive points of one
/// column the line is vertical, so over the column it covers exactly the pixels from the
/// lowest to the highest point, which these four cover as well; the segments from one
/// column to the next are kept unchanged. So the picture is the same, from a few thousand
/// points instead of the grid's (2¹⁸ and more for a fine 1-D run, where plotters' drawing of
/// every segment cost tens of ms of one thread per snapshot). With a non-finite value the
/// points are returned unchanged (how such a point is drawn is plotters' business).
fn column_points(xs: &[f64], ys: &[f64], column: impl Fn(f64) -> i32) -> Vec<(f64, f64)> {
    let all = || xs.iter().copied().zip(ys.iter().copied()).collect();
    if xs.len() != ys.len() {
        return all();
    }
    match column_indices(&[ys], |i| column(xs[i])) {
        Some(keep) => keep.into_iter().map(|k| (xs[k], ys[k])).collect(),
        None => all(),
    }
}

/// The indices the PNG writer's 1-D curves keep, for several curves over the same points at
/// once: `column(i)` is the (non-decreasing) column of point i; per column the first point,
/// each curve's lowest and highest, and the last, in increasing order. None when a value is
/// not finite. (The playground's 1-D frames are thinned by it as well.)
pub fn column_indices(curves: &[&[f64]], column: impl Fn(usize) -> i32) -> Option<Vec<usize>> {
    let n = curves.first().map_or(0, |c| c.len());
    // An or-fold rather than `any`: without the early exit the scan is vectorised.
    if curves
        .iter()
        .any(|c| c.len() != n || c.iter().fold(false, |bad, v| bad | !v.is_finite()))
    {
        return None;
    }
    let mut keep: Vec<usize> = Vec::new();
    let mut chosen: Vec<usize> = Vec::new();
    let mut i = 0;
    // The previous column's width: columns of a uniform grid are as wide as their
    // neighbours or one point more or less, so a few calls of `column` find the end.
    let mut width = 1;
    while i < n {
        let c = column(i);
        let ends = |w: usize| i + w < n && column(i + w - 1) == c && column(i + w) != c;
        let last = match [width, width + 1, width - 1].into_iter().find(|&w| w >= 1 && ends(w)) {
            Some(w) => i + w - 1,
            None => {
                let mut last = i;
                while last + 1 < n && column(last + 1) == c {
                    last += 1;
                }
                last
            }
        };
        width = last + 1 - i;
        chosen.clear();
        chosen.extend([i, last]);
        for ys in curves {
            // The extremes' values first (a min/max fold on registers, no index chain; the
            // values are finite), then the first point holding each: the same points as a
            // scan keeping the first of equal values.
            let seg = &ys[i..=last];
            let (lv, hv) = seg.iter().fold((seg[0], seg[0]), |(l, h), &v| {
                (if v < l { v } else { l }, if v > h { v } else { h })
            });
            let low = i + seg.iter().position(|&v| v == lv).expect("the minimum is in its column");
            let high = i + seg.iter().position(|&v| v == hv).expect("the maximum is in its column");
            chosen.extend([low, high]);
        }
        chosen.sort_unstable();
        chosen.dedup();
        keep.extend_from_slice(&chosen);
        i = last + 1;
    }
    Some(keep)
}

/// A 2-D snapshot: \[ρ\] as a heat map over the box (x to the right, y up).
pub fn field_png(path: &Path, grid: &crate::grid::Grid, values: &[f64], title: &str) -> Result<(), PlotError> {
    atomic_png(path, |p| {
        let (w, h) = field_size();
        let root = BitMapBackend::new(p, (w, h)).into_drawing_area();
        draw_field(&root, grid, values, None, title)?;
        root.present().map_err(err)
    })
}

fn field_size() -> (u32, u32) {
    let text = font_available();
    (512 + 10 + 80, 512 + if text { 40 } else { 10 } + 10)
}

/// Draw a heat map of a 2-D field; `range` fixes the colour scale (for animations).
fn draw_field(
    root: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    grid: &crate::grid::Grid,
    values: &[f64],
    range: Option<(f64, f64)>,
    title: &str,
) -> Result<(), PlotError> {
    let shape = grid.shape();
    let (nx, ny) = (shape[0], shape[1]);
    let (lo, hi) = range.unwrap_or_else(|| {
        values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)))
    });
    let span = (hi - lo).max(1e-300);
    let px = 512usize;
    let text = font_available();
    let (top, left) = (if text { 40 } else { 10 }, 10);
    root.fill(&WHITE).map_err(err)?;
    for r in 0..px {
        for c in 0..px {
            let i = c * nx / px;
            let j = (px - 1 - r) * ny / px;
            let v = values[i * ny + j];
            let col = ViridisRGB::get_color_normalized(v.clamp(lo, hi), lo, lo + span);
            root.draw_pixel(((left + c) as i32, (top + r) as i32), &col)
                .map_err(err)?;
        }
    }
    let bx = (left + px + 20) as i32;
    for r in 0..px {
        let v = hi - span * r as f64 / px as f64;
        let col = ViridisRGB::get_color_normalized(v, lo, lo + span);
        root.draw(&Rectangle::new(
            [(bx, (top + r) as i32), (bx + 20, (top + r + 1) as i32)],
            col.filled(),
        ))
        .map_err(err)?;
    }
    if text {
        root.draw(&Text::new(title.to_string(), (left as i32, 10), (FONT, 18).into_font()))
            .map_err(err)?;
        root.draw(&Text::new(
            format!("{hi:.2e}"),
            (bx - 10, top as i32 - 14),
            (FONT, 12).into_font(),
        ))
        .map_err(err)?;
        root.draw(&Text::new(
            format!("{lo:.2e}"),
            (bx - 10, (top + px) as i32 - 14),
            (FONT, 12).into_font(),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// An animated GIF of 2-D fields (one frame per snapshot, one colour scale for all).
pub fn field_gif(
    path: &Path,
    grid: &crate::grid::Grid,
    frames: &[(f64, Vec<f64>)],
    title: &str,
) -> Result<(), PlotError> {
    let tmp = path.with_extension(format!("tmp-{}.gif", std::process::id()));
    let (lo, hi) = frames
        .iter()
        .flat_map(|f| f.1.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
    {
        let (w, h) = field_size();
        let root = BitMapBackend::gif(&tmp, (w, h), 400).map_err(err)?.into_drawing_area();
        for (t, v) in frames {
            draw_field(&root, grid, v, Some((lo, hi)), &format!("{title}, t = {t:.4}"))?;
            root.present().map_err(err)?;
        }
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        err(e)
    })
}

/// The error max_i |ρ − \[ρ\]| after each step, against t (log scale).
pub fn error_history_png(path: &Path, history: &[(f64, f64)], title: &str) -> Result<(), PlotError> {
    atomic_png(path, |p| {
        let pts: Vec<(f64, f64)> = history
            .iter()
            .copied()
            .filter(|(_, e)| *e > 0.0 && e.is_finite())
            .collect();
        if pts.is_empty() {
            return Err("no positive error to plot".into());
        }
        let (emin, emax) = pts
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let t1 = pts.last().map(|p| p.0).unwrap_or(1.0).max(1e-12);
        let text = font_available();
        with_backend!(p, (800, 450), |root| {
            root.fill(&WHITE).map_err(err)?;
            let mut b = ChartBuilder::on(&root);
            b.margin(20);
            if text {
                b.caption(format!("{title}: max |rho - [rho]| over time"), (FONT, 20))
                    .x_label_area_size(35)
                    .y_label_area_size(65);
            }
            let mut chart = b
                .build_cartesian_2d(0.0..t1, (emin / 2.0..emax * 2.0).log_scale())
                .map_err(err)?;
            if text {
                chart
                    .configure_mesh()
                    .x_desc("t")
                    .label_style((FONT, 14))
                    .y_label_formatter(&|v| format!("{v:.0e}"))
                    .draw()
                    .map_err(err)?;
            }
            chart
                .draw_series(LineSeries::new(pts, BLUE.stroke_width(2)))
                .map_err(err)?;
            root.present().map_err(err)
        })
    })
}

/// η and η' of a kernel against r ∈ [0, support] (like the method paper's Figure 1).
pub fn kernel_png(path: &Path, kernel: &crate::kernel::Kernel) -> Result<(), PlotError> {
    atomic_png(path, |p| {
        let r1 = kernel.support();
        let rs: Vec<f64> = (0..=400).map(|i| r1 * i as f64 / 400.0).collect();
        let eta: Vec<f64> = rs.iter().map(|&r| kernel.eta(r)).collect();
        let d: Vec<f64> = rs.iter().map(|&r| kernel.eta_prime(r)).collect();
        let (lo, hi) = eta
            .iter()
            .chain(&d)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
        let pad = 0.05 * (hi - lo);
        let text = font_available();
        with_backend!(p, (800, 500), |root| {
            root.fill(&WHITE).map_err(err)?;
            let mut b = ChartBuilder::on(&root);
            b.margin(20);
            if text {
                b.caption(
                    format!(
                        "order-{} kernel in {} D: eta (blue) and eta' (red)",
                        kernel.order(),
                        kernel.dim()
                    ),
                    (FONT, 20),
                )
                .x_label_area_size(35)
                .y_label_area_size(50);
            }
            let mut chart = b.build_cartesian_2d(0.0..r1, (lo - pad)..(hi + pad)).map_err(err)?;
            if text {
                chart
                    .configure_mesh()
                    .x_desc("r")
                    .label_style((FONT, 14))
                    .draw()
                    .map_err(err)?;
            }
            chart
                .draw_series(LineSeries::new(rs.iter().copied().zip(eta), BLUE.stroke_width(2)))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(rs.iter().copied().zip(d), RED.stroke_width(2)))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new([(0.0, 0.0), (r1, 0.0)], BLACK.stroke_width(1)))
                .map_err(err)?;
            root.present().map_err(err)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The curve drawn through [`column_points`] is pixel for pixel the curve drawn through
    /// every point (the oracle), for fine grids whose columns hold hundreds of points: a
    /// smooth bump, an oscillation faster than the pixels, a jump, and the exact solution's
    /// thick line beside the 1-pixel one.
    #[test]
    fn thinned_curves_draw_the_same_pixels() {
        let (w, h) = (800u32, 500u32);
        let n = 100_001;
        let xs: Vec<f64> = (0..n).map(|i| -1.0 + 2.0 * i as f64 / (n - 1) as f64).collect();
        let bump: Vec<f64> = xs.iter().map(|&x| (1.0 - x * x).max(0.0).powi(3)).collect();
        let wiggle: Vec<f64> = xs
            .iter()
            .map(|&x| (0.5 * x).sin() + 0.05 * (3000.0 * x).sin())
            .collect();
        let jump: Vec<f64> = xs
            .iter()
            .map(|&x| if x < 0.3 { 1.0 } else { -0.5 } + 0.01 * x)
            .collect();
        for (name, recon, exact) in [
            ("bump", &bump, Some(&wiggle)),
            ("wiggle", &wiggle, None),
            ("jump", &jump, Some(&bump)),
        ] {
            let mut pictures = Vec::new();
            for thin in [false, true] {
                let mut buf = vec![0u8; (w * h * 3) as usize];
                {
                    let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
                    draw_curve(&root, &xs, recon, exact.map(|e| &e[..]), name, thin).unwrap();
                }
                pictures.push(buf);
            }
            let differ = pictures[0]
                .chunks(3)
                .zip(pictures[1].chunks(3))
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(differ, 0, "{name}: {differ} pixels differ");
        }
    }

    /// The kept points: the first and last, every column's extremes, in order, at most four
    /// a column; a non-finite value keeps every point.
    #[test]
    fn column_points_keep_ends_and_extremes() {
        let xs: Vec<f64> = (0..1000).map(|i| i as f64).collect();
        let ys: Vec<f64> = (0..1000).map(|i| ((i * 7919) % 1000) as f64).collect();
        let column = |x: f64| (x / 100.0) as i32;
        let got = column_points(&xs, &ys, column);
        assert!(got.len() <= 40, "{}", got.len());
        assert_eq!(got.first(), Some(&(0.0, ys[0])));
        assert_eq!(got.last(), Some(&(999.0, ys[999])));
        assert!(got.windows(2).all(|p| p[0].0 < p[1].0));
        for c in 0..10 {
            let of = |v: &[(f64, f64)]| -> (f64, f64) {
                v.iter()
                    .filter(|p| column(p.0) == c)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)))
            };
            let full: Vec<(f64, f64)> = xs.iter().copied().zip(ys.iter().copied()).collect();
            assert_eq!(of(&got), of(&full), "column {c}");
        }
        let mut bad = ys.clone();
        bad[500] = f64::NAN;
        assert_eq!(column_points(&xs, &bad, column).len(), 1000);
    }

    /// The oracle: one column call per point and each curve's extremes by a scan keeping the
    /// first of equal values (the first version of `column_indices`).
    fn column_indices_by_scan(curves: &[&[f64]], column: impl Fn(usize) -> i32) -> Option<Vec<usize>> {
        let n = curves[0].len();
        if curves.iter().any(|c| c.iter().any(|v| !v.is_finite())) {
            return None;
        }
        let mut keep = Vec::new();
        let mut i = 0;
        while i < n {
            let mut last = i;
            while last + 1 < n && column(last + 1) == column(i) {
                last += 1;
            }
            let mut chosen = vec![i, last];
            for ys in curves {
                let (mut low, mut high) = (i, i);
                for k in i + 1..=last {
                    if ys[k] < ys[low] {
                        low = k;
                    }
                    if ys[k] > ys[high] {
                        high = k;
                    }
                }
                chosen.extend([low, high]);
            }
            chosen.sort_unstable();
            chosen.dedup();
            keep.extend(chosen);
            i = last + 1;
        }
        Some(keep)
    }

    proptest::proptest! {
        /// The fast path (column ends guessed from the previous width, extremes by a fold)
        /// keeps exactly the oracle's points: uniform columns as the playground uses them,
        /// columns of random widths as a non-uniform x gives, values with many ties (and
        /// signed zeros), one to three curves.
        #[test]
        fn column_indices_match_the_scan(
            n in 1usize..600,
            columns in 1usize..80,
            widths in proptest::collection::vec(1usize..9, 1..200),
            seeds in proptest::collection::vec(0u64..1000, 3),
            uniform in proptest::bool::ANY,
            curves_n in 1usize..4,
        ) {
            let curves: Vec<Vec<f64>> = seeds[..curves_n].iter().map(|&s| {
                (0..n as u64).map(|i| match (i * 2654435761 + s * 97) % 7 {
                    0 => 0.0,
                    1 => -0.0,
                    k => ((i * 31 + s) % (k + 2)) as f64 - 2.0,
                }).collect()
            }).collect();
            let refs: Vec<&[f64]> = curves.iter().map(|c| c.as_slice()).collect();
            // Random widths: the column of point i is how many cumulative widths lie at or below i.
            let mut starts = vec![0usize];
            for w in widths.iter().cycle() {
                let next = starts.last().unwrap() + w;
                if next >= n { break; }
                starts.push(next);
            }
            let by_width = |i: usize| (starts.partition_point(|&s| s <= i) - 1) as i32;
            let scale = columns as f64 / n as f64;
            let by_scale = |i: usize| (i as f64 * scale) as i32;
            if uniform {
                proptest::prop_assert_eq!(column_indices(&refs, by_scale), column_indices_by_scan(&refs, by_scale));
            } else {
                proptest::prop_assert_eq!(column_indices(&refs, by_width), column_indices_by_scan(&refs, by_width));
            }
        }
    }
}

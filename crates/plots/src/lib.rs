//! # treesph-plots
//!
//! Owns the PNG figures (plotters, bitmap backend): energy curves, radial profiles against a
//! reference, the validation suite's comparison panels, column-density images, line charts.
//! Text uses DejaVu Sans embedded in the binary, so plots render on machines without system
//! fonts. It draws what treesph-analysis measured and must not know about scenes, solvers or
//! the run loop.
#![warn(missing_docs)]

use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};
use std::sync::Once;
use treesph_analysis::diagnostics::Diagnostics;
use treesph_analysis::profiles::RadialProfiles;

static FONT: Once = Once::new();

/// Registers the embedded font under the family name `sans-serif` (once per process).
pub fn register_embedded_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .ok()
            .expect("embedded DejaVu Sans is a valid TTF");
    });
}

/// The legend box every chart here uses: framed, slightly transparent, `font_size` points.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    font_size: u32,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", font_size))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}

/// A figure could not be drawn or written.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotError {
    /// The PNG being written.
    pub path: PathBuf,
    /// plotters' message.
    pub message: String,
}

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "plot {}: {}", self.path.display(), self.message)
    }
}

impl std::error::Error for PlotError {}

/// Result with [`PlotError`].
pub type Result<T, E = PlotError> = std::result::Result<T, E>;

fn plot_error(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError { path: path.to_path_buf(), message: e.to_string() }
}

/// Range of a set of values padded by 5 %, never empty.
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = 0.05 * (hi - lo).max(1e-12 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// One named curve.
pub struct Series<'a> {
    /// Legend entry.
    pub name: &'a str,
    /// Line colour.
    pub colour: RGBColor,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// A set of named curves on one chart.
pub struct Curves<'a> {
    /// Chart title.
    pub title: &'a str,
    /// X axis label.
    pub x_label: &'a str,
    /// Y axis label.
    pub y_label: &'a str,
    /// The curves.
    pub series: Vec<Series<'a>>,
    /// Logarithmic y axis.
    pub log_y: bool,
}

/// Draws curves into a PNG of the given size.
pub fn line_chart(path: &Path, size: (u32, u32), curves: &Curves<'_>) -> Result<PathBuf> {
    register_embedded_font();
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let xs = || curves.series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = || curves.series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let (x0, x1) = padded_range(xs());
    let mut builder = ChartBuilder::on(&root);
    builder.caption(curves.title, ("sans-serif", 22)).margin(12).x_label_area_size(45).y_label_area_size(80);
    // The two axis types give different chart types, so the drawing is shared by a macro.
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart.map_err(|e| plot_error(path, e))?;
            chart
                .configure_mesh()
                .x_desc(curves.x_label)
                .y_desc(curves.y_label)
                .label_style(("sans-serif", 15))
                .draw()
                .map_err(|e| plot_error(path, e))?;
            for series in &curves.series {
                let colour = series.colour;
                let points = series.points.iter().copied().filter(|p| !curves.log_y || p.1 > 0.0);
                chart
                    .draw_series(LineSeries::new(points, colour.stroke_width(2)))
                    .map_err(|e| plot_error(path, e))?
                    .label(series.name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
            }
            draw_legend(&mut chart, 15).map_err(|e| plot_error(path, e))?;
        }};
    }
    if curves.log_y {
        let (lo, hi) = positive_range(ys());
        draw!(builder.build_cartesian_2d(x0..x1, (lo..hi).log_scale()));
    } else {
        let (y0, y1) = padded_range(ys());
        draw!(builder.build_cartesian_2d(x0..x1, y0..y1));
    }
    root.present().map_err(|e| plot_error(path, e))?;
    Ok(path.to_path_buf())
}

/// Range of the positive values, padded by a factor 1.25 each side, for log axes.
fn positive_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) =
        values.filter(|&v| v > 0.0 && v.is_finite()).fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        (1e-16, 1.0)
    } else {
        (lo / 1.25, hi * 1.25)
    }
}

/// `timestep_bins.png`: how many particles take each power-of-two step `max_step / 2^k`
/// against time (individual time steps), from rows of `(time, particles per k)`.
pub fn timestep_bins_plot(out_dir: &Path, name: &str, max_step: f64, rows: &[(f64, Vec<u64>)]) -> Result<PathBuf> {
    const COLOURS: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    let depth = rows.iter().map(|(_, c)| c.len()).max().unwrap_or(0);
    let names: Vec<String> = (0..depth).map(|k| format!("Δt = {:.2e}", max_step * 0.5f64.powi(k as i32))).collect();
    let series = (0..depth)
        .filter(|&k| rows.iter().any(|(_, c)| c.get(k).is_some_and(|&n| n > 0)))
        .map(|k| Series {
            name: &names[k],
            colour: COLOURS[k % COLOURS.len()],
            points: rows.iter().filter_map(|(t, c)| c.get(k).filter(|&&n| n > 0).map(|&n| (*t, n as f64))).collect(),
        })
        .collect();
    let title = format!("{name}: particles per time-step bin");
    let curves = Curves { title: &title, x_label: "time", y_label: "particles", series, log_y: true };
    line_chart(&out_dir.join("timestep_bins.png"), (900, 600), &curves)
}

/// `energy.png` (K, U, W, E against time) and `energy_error.png` (|E − E₀|/|E₀|).
pub fn energy_plots(out_dir: &Path, name: &str, rows: &[Diagnostics]) -> Result<Vec<PathBuf>> {
    let series = |f: fn(&Diagnostics) -> f64| rows.iter().map(|d| (d.time, f(d))).collect::<Vec<_>>();
    let title = format!("{name}: energies");
    let mut energies = Curves {
        title: &title,
        x_label: "time",
        y_label: "energy",
        series: vec![
            Series { name: "kinetic", colour: RGBColor(214, 39, 40), points: series(|d| d.kinetic) },
            Series { name: "thermal", colour: RGBColor(255, 127, 14), points: series(|d| d.thermal) },
            Series { name: "potential", colour: RGBColor(31, 119, 180), points: series(|d| d.potential) },
            Series { name: "total", colour: BLACK, points: series(|d| d.total) },
        ],
        log_y: false,
    };
    if rows.iter().any(|d| d.removed_energy != 0.0) {
        // Sinks took energy out with the gas they swallowed: the conserved sum is drawn too.
        let points = series(|d| d.conserved());
        energies.series.push(Series { name: "total + removed by sinks", colour: RGBColor(120, 120, 120), points });
    }
    let a = line_chart(&out_dir.join("energy.png"), (900, 600), &energies)?;
    // E counts the energy sinks removed, which is what stays conserved.
    let e0 = rows.first().map_or(1.0, |d| d.conserved().abs().max(f64::MIN_POSITIVE));
    let e_first = rows.first().map_or(0.0, |d| d.conserved());
    let title = format!("{name}: relative total-energy error");
    let error = Curves {
        title: &title,
        x_label: "time",
        y_label: "|E - E0| / |E0|",
        series: vec![Series {
            name: "|ΔE/E0|",
            colour: BLACK,
            points: rows.iter().skip(1).map(|d| (d.time, (d.conserved() - e_first).abs() / e0)).collect(),
        }],
        log_y: true,
    };
    let b = line_chart(&out_dir.join("energy_error.png"), (900, 600), &error)?;
    Ok(vec![a, b])
}

/// Three panels (density, radial velocity, entropy against radius, log radius) of the binned
/// particle profiles at `time`, with a reference solution's when one is given (the Evrard PPM
/// solution at t = 0.8).
pub fn profile_plot(
    out_dir: &Path,
    profiles: &RadialProfiles,
    time: f64,
    reference: Option<&RadialProfiles>,
) -> Result<PathBuf> {
    register_embedded_font();
    let path = out_dir.join(format!("profiles_t{time:.2}.png"));
    let root = BitMapBackend::new(&path, (1500, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(&path, e))?;
    let panels = root.split_evenly((1, 3));
    type Column = fn(&RadialProfiles) -> &Vec<f64>;
    let columns: [(&str, Column, bool); 3] = [
        ("density", |p| &p.density, true),
        ("radial velocity", |p| &p.radial_velocity, false),
        ("entropy P/rho^gamma", |p| &p.entropy, true),
    ];
    for (panel, (label, column, log_y)) in panels.iter().zip(columns) {
        let sim: Vec<(f64, f64)> = profiles.radius.iter().copied().zip(column(profiles).iter().copied()).collect();
        let refp: Vec<(f64, f64)> = reference
            .map(|r| r.radius.iter().copied().zip(column(r).iter().copied()).filter(|p| p.0 > 0.005).collect())
            .unwrap_or_default();
        let all = || sim.iter().chain(refp.iter()).map(|p| p.1);
        let title = format!("{} at t = {time}", label);
        let mut builder = ChartBuilder::on(panel);
        builder.caption(&title, ("sans-serif", 20)).margin(10).x_label_area_size(40).y_label_area_size(70);
        let x_range = (0.005f64..1.5f64).log_scale();
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("r")
                    .y_desc(label)
                    .label_style(("sans-serif", 14))
                    .draw()
                    .map_err(|e| plot_error(&path, e))?;
                if !refp.is_empty() {
                    chart
                        .draw_series(LineSeries::new(
                            refp.iter().copied().filter(|p| !log_y || p.1 > 0.0),
                            RED.stroke_width(2),
                        ))
                        .map_err(|e| plot_error(&path, e))?
                        .label("PPM (Steinmetz & Müller 1993)")
                        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
                }
                chart
                    .draw_series(sim.iter().filter(|p| !log_y || p.1 > 0.0).map(|&p| Circle::new(p, 3, BLUE.filled())))
                    .map_err(|e| plot_error(&path, e))?
                    .label("treesph (binned)")
                    .legend(|(x, y)| Circle::new((x + 10, y), 3, BLUE.filled()));
                draw_legend(&mut chart, 13).map_err(|e| plot_error(&path, e))?;
            }};
        }
        if log_y {
            let (lo, hi) = all().filter(|&v| v > 0.0).fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let (lo, hi) = if lo > hi { (1e-3, 1.0) } else { (lo * 0.7, hi * 1.4) };
            draw!(builder.build_cartesian_2d(x_range, (lo..hi).log_scale()).map_err(|e| plot_error(&path, e))?);
        } else {
            let (lo, hi) = padded_range(all());
            draw!(builder.build_cartesian_2d(x_range, lo..hi).map_err(|e| plot_error(&path, e))?);
        }
    }
    root.present().map_err(|e| plot_error(&path, e))?;
    drop(panels);
    drop(root);
    Ok(path)
}

/// A column-density map to draw: Σ on a square grid centred on the origin, in code units,
/// with the units to show it in and the points to mark (sinks).
pub struct ColumnImage<'a> {
    /// Title above the map.
    pub title: String,
    /// Σ per pixel, row-major, row 0 at y = −extent (code units).
    pub grid: &'a [f64],
    /// Pixels per side.
    pub pixels: usize,
    /// Half-width of the square (code units).
    pub extent: f64,
    /// Axis length per code length unit, and its name (`(1.0, "code length")`, or AU per unit).
    pub length_unit: (f64, &'a str),
    /// Σ per code surface-density unit, and its name (`(1.0, "code units")` or g cm⁻²).
    pub surface_density_unit: (f64, &'a str),
    /// Points to mark, (x, y) in code units: the sinks.
    pub markers: &'a [(f64, f64)],
}

/// Writes a column-density image as PNG: log₁₀ Σ in viridis colours over four decades below
/// the peak, axes in the image's length unit, a colour bar in its surface-density unit, and the
/// markers as white rings.
pub fn column_density_image(path: &Path, image: &ColumnImage<'_>) -> Result<PathBuf> {
    let root = BitMapBackend::new(path, column_image_size(image.pixels)).into_drawing_area();
    draw_column_density(&root, image).map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))?;
    Ok(path.to_path_buf())
}

/// Margins of a column-density image: left axis, bottom axis, title, gap, colour bar.
const COLUMN_MARGINS: (u32, u32, u32, u32, u32) = (90, 55, 45, 25, 110);

/// Size of a column-density image of `pixels` per side.
fn column_image_size(pixels: usize) -> (u32, u32) {
    let (left, bottom, top, gap, bar) = COLUMN_MARGINS;
    (left + pixels as u32 + gap + bar, top + pixels as u32 + bottom)
}

fn draw_column_density<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    image: &ColumnImage<'_>,
) -> std::result::Result<(), String> {
    register_embedded_font();
    let fail = |e: &dyn std::fmt::Display| e.to_string();
    let pixels = image.pixels;
    let (left, bottom, top, gap, _) = COLUMN_MARGINS;
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let (map_area, bar_area) = root.split_horizontally(left + pixels as u32 + gap);
    let scale = image.surface_density_unit.0;
    let positive = image.grid.iter().copied().filter(|v| *v > 0.0);
    let max = positive.clone().fold(f64::MIN, f64::max);
    let min = (max * 1e-4).max(positive.fold(f64::MAX, f64::min));
    let (lmin, lmax) = if max > 0.0 {
        let (lo, hi) = ((min * scale).log10(), (max * scale).log10());
        (lo, if hi > lo { hi } else { lo + 1.0 })
    } else {
        (0.0, 1.0)
    };
    let colour_of = |log_sigma: f64| ViridisRGB::get_color(((log_sigma - lmin) / (lmax - lmin)).clamp(0.0, 1.0));
    let half = image.extent * image.length_unit.0;
    // Tick labels with as many decimals as the axis range needs (0 for AU-sized ranges).
    let decimals = if half >= 100.0 {
        0
    } else if half >= 1.0 {
        2
    } else {
        3
    };
    // A tick at zero may arrive as −1e−17: shown as 0, not −0.000.
    let axis_label = |v: &f64| format!("{:.decimals$}", if v.abs() < 1e-9 * half { 0.0 } else { *v });
    root.draw(&Text::new(image.title.as_str(), (10, 12), ("sans-serif", 16))).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&map_area)
        .margin_top(top)
        .margin_right(gap)
        .x_label_area_size(bottom)
        .y_label_area_size(left)
        .build_cartesian_2d(-half..half, -half..half)
        .map_err(|e| fail(&e))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(5)
        .y_labels(5)
        .x_label_formatter(&axis_label)
        .y_label_formatter(&axis_label)
        .x_desc(format!("x [{}]", image.length_unit.1))
        .y_desc(format!("y [{}]", image.length_unit.1))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| fail(&e))?;
    let cell = 2.0 * half / pixels as f64;
    let cells = (0..pixels * pixels).map(|k| {
        let (ix, iy) = (k % pixels, k / pixels);
        let v = image.grid[k];
        let colour = if v > 0.0 { colour_of((v * scale).log10()) } else { colour_of(lmin) };
        let (x, y) = (-half + ix as f64 * cell, -half + iy as f64 * cell);
        Rectangle::new([(x, y), (x + cell, y + cell)], colour.filled())
    });
    chart.draw_series(cells).map_err(|e| fail(&e))?;
    let rings = image
        .markers
        .iter()
        .map(|&(x, y)| Circle::new((x * image.length_unit.0, y * image.length_unit.0), 6, WHITE.stroke_width(2)));
    chart.draw_series(rings).map_err(|e| fail(&e))?;
    let mut colour_bar = ChartBuilder::on(&bar_area)
        .margin_top(top)
        .margin_right(5)
        .x_label_area_size(bottom)
        .right_y_label_area_size(75)
        .build_cartesian_2d(0.0..1.0, lmin..lmax)
        .map_err(|e| fail(&e))?;
    colour_bar
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(8)
        .y_label_formatter(&|v| format!("{v:.1}"))
        .y_desc(format!("log10 Σ [{}]", image.surface_density_unit.1))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| fail(&e))?;
    let steps = 256;
    let bands = (0..steps).map(|k| {
        let (a, b) =
            (lmin + (lmax - lmin) * k as f64 / steps as f64, lmin + (lmax - lmin) * (k + 1) as f64 / steps as f64);
        Rectangle::new([(0.0, a), (1.0, b)], colour_of(0.5 * (a + b)).filled())
    });
    colour_bar.draw_series(bands).map_err(|e| fail(&e))?;
    Ok(())
}

/// One panel of a [`comparison_panels`] figure: simulated values against the truth.
pub struct Panel<'a> {
    /// Panel title.
    pub title: String,
    /// X axis label.
    pub x_label: &'a str,
    /// Y axis label.
    pub y_label: &'a str,
    /// Simulated points (one per particle or per bin).
    pub simulated: Vec<(f64, f64)>,
    /// Draw the simulated points as dots (particles) rather than a line (time series).
    pub dots: bool,
    /// Legend entry of the simulated points.
    pub simulated_label: String,
    /// The truth as a line (may be empty).
    pub exact: Vec<(f64, f64)>,
    /// Legend entry of the truth.
    pub exact_label: &'a str,
}

/// Side-by-side panels (one row) of simulated points against an exact line: the validation
/// suite's figures.
pub fn comparison_panels(path: &Path, panels: &[Panel<'_>]) -> Result<PathBuf> {
    register_embedded_font();
    let width = 520 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (width, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for (area, panel) in areas.iter().zip(panels) {
        let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
        let (x0, x1) = padded_range(panel.simulated.iter().chain(&panel.exact).filter(finite).map(|p| p.0));
        let (y0, y1) = padded_range(panel.simulated.iter().chain(&panel.exact).filter(finite).map(|p| p.1));
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 19))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| plot_error(path, e))?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label)
            .y_desc(panel.y_label)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_error(path, e))?;
        let sim = panel.simulated.iter().filter(finite).copied();
        let blue = BLUE.mix(0.5);
        if panel.dots {
            chart
                .draw_series(sim.map(|p| Circle::new(p, 1, blue.filled())))
                .map_err(|e| plot_error(path, e))?
                .label(panel.simulated_label.as_str())
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, BLUE.filled()));
        } else {
            chart
                .draw_series(LineSeries::new(sim, BLUE.stroke_width(2)))
                .map_err(|e| plot_error(path, e))?
                .label(panel.simulated_label.as_str())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        }
        if !panel.exact.is_empty() {
            chart
                .draw_series(LineSeries::new(panel.exact.iter().filter(finite).copied(), RED.stroke_width(2)))
                .map_err(|e| plot_error(path, e))?
                .label(panel.exact_label)
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        }
        draw_legend(&mut chart, 13).map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))?;
    drop(areas);
    drop(root);
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_image_shows_the_colour_scale_and_rings_the_markers() {
        // Σ = 1 on the left half and 10⁴ on the right, one marker at (0.5, 0.5) of a ±1 map
        // drawn in "AU" = 2 code units. The ring must be white where the map is not, and the
        // two halves must take the colour bar's bottom and top colours (four decades).
        let pixels = 64;
        let grid: Vec<f64> = (0..pixels * pixels).map(|k| if k % pixels < pixels / 2 { 1.0 } else { 1e4 }).collect();
        let image = ColumnImage {
            title: "test".into(),
            grid: &grid,
            pixels,
            extent: 1.0,
            length_unit: (2.0, "AU"),
            surface_density_unit: (1.0, "code units"),
            markers: &[(0.5, 0.5)],
        };
        let (w, h) = column_image_size(pixels);
        let mut buffer = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
            draw_column_density(&root, &image).unwrap();
            root.present().unwrap();
        }
        let at = |x: u32, y: u32| {
            let k = ((y * w + x) * 3) as usize;
            (buffer[k], buffer[k + 1], buffer[k + 2])
        };
        let (left, _, top, _, _) = COLUMN_MARGINS;
        // The map occupies [left, left + pixels) × [top, top + pixels); x = 0.5 code is 3/4
        // across, y = 0.5 is 1/4 down; the ring's radius is 6 pixels.
        let (cx, cy) = (left + 3 * pixels as u32 / 4, top + pixels as u32 / 4);
        let rgb = |c: RGBColor| (c.0, c.1, c.2);
        let ring = (0..=2).any(|d| at(cx + 6 - d, cy) == (255, 255, 255) || at(cx + 6 + d, cy) == (255, 255, 255));
        assert!(ring, "no white ring around the marker");
        let low = rgb(ViridisRGB::get_color(0.0));
        let high = rgb(ViridisRGB::get_color(1.0));
        assert_eq!(at(left + 4, top + pixels as u32 / 2), low);
        assert_eq!(at(left + pixels as u32 - 4, top + pixels as u32 / 2), high);
    }
}

//! Draws the project's figures as PNG, from CSV files:
//!
//! - `rd OUT.png TITLE [--peers PEERS.csv] LABEL=EVAL.csv...`: bits per point against D1 PSNR (LABEL may hold `=`: the last one splits).
//!   Each `EVAL.csv` is written by `pct-eval --csv` and gives one line, through its `mean` rows
//!   (one per precision); `PEERS.csv` (`method,bpp,d1_psnr`) gives other codecs' points, drawn as
//!   markers, one shape a method. `doc/rd/figures.sh` runs pct-eval and this for the README's figures.
//! - `fig4 FIG4.csv OUT.png`: the paper's Fig. 4, MSE (log scale) against compression ratio, one
//!   line a method, from `method,l,ratio,mse,mse_sd` (error bars: ± mse_sd, cut at the axis).
//!
//! cargo run --release --example plots -- fig4 doc/paper/fig4.csv doc/paper/fig4.png
//!
//! A PNG appears whole or not at all (drawn into a temporary file beside it, then renamed).

use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// Okabe–Ito colours (distinct for colour-blind readers), then greys.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(120, 120, 120),
];

const SIZE: (u32, u32) = (960, 640);

fn main() {
    if let Err(e) = run(&std::env::args().skip(1).collect::<Vec<_>>()) {
        eprintln!("plots: error: {e}");
        std::process::exit(1);
    }
}

const USAGE: &str = "usage: plots rd OUT.png TITLE [--peers PEERS.csv] LABEL=EVAL.csv... | plots fig4 FIG4.csv OUT.png";

fn run(args: &[String]) -> Result<(), String> {
    register_font()?;
    match args.first().map(String::as_str) {
        Some("rd") => {
            let [_, out, title, rest @ ..] = args else { return Err(USAGE.into()) };
            let (mut peers, mut series) = (Vec::new(), Vec::new());
            let mut it = rest.iter();
            while let Some(a) = it.next() {
                if a == "--peers" {
                    let path = it.next().ok_or("--peers takes a CSV file")?;
                    peers = read_peers(Path::new(path))?;
                } else {
                    let (label, path) =
                        a.rsplit_once('=').ok_or_else(|| format!("{a}: not LABEL=EVAL.csv\n{USAGE}"))?;
                    series.push((label.to_string(), read_eval_means(Path::new(path))?));
                }
            }
            if series.is_empty() && peers.is_empty() {
                return Err(format!("nothing to draw\n{USAGE}"));
            }
            write_png(Path::new(out), |root| draw_rd(root, title, &series, &peers))
        }
        Some("fig4") => {
            let [_, input, out] = args else { return Err(USAGE.into()) };
            let methods = read_fig4(Path::new(input))?;
            write_png(Path::new(out), |root| draw_fig4(root, &methods))
        }
        _ => Err(USAGE.into()),
    }
}

fn register_font() -> Result<(), String> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| "the embedded DejaVu Sans font does not load".to_string())
}

/// Draws with `draw` into `path` (a `.png`), through a temporary file in the same folder.
fn write_png(
    path: &Path,
    draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<(), String>,
) -> Result<(), String> {
    if path.extension().and_then(|e| e.to_str()) != Some("png") {
        return Err(format!("{}: the output must end in .png", path.display()));
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".plot.")
        .suffix(".png")
        .tempfile_in(dir)
        .map_err(|e| format!("{}: cannot write in {}: {e}", path.display(), dir.display()))?
        .into_temp_path();
    {
        let root = BitMapBackend::new(&tmp, SIZE).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| format!("{}: {e}", path.display()))?;
    }
    // The temporary file is private; the figure is as readable as any other output.
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o644))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    tmp.persist(path).map_err(|e| format!("{}: {}", path.display(), e.error))
}

/// A CSV file's rows as header-name → cell maps, with their line numbers. Cells may be quoted
/// ("a,b", "" for a quote), as pct-eval writes a file name with a comma.
struct Csv {
    path: String,
    header: Vec<String>,
    rows: Vec<(usize, Vec<String>)>,
}

impl Csv {
    fn read(path: &Path) -> Result<Csv, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Csv::parse(&path.display().to_string(), &text)
    }

    fn parse(path: &str, text: &str) -> Result<Csv, String> {
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
        let (_, head) = lines.next().ok_or_else(|| format!("{path}: empty, no header line"))?;
        let header: Vec<String> = split_csv_line(head).into_iter().map(|h| h.trim().to_string()).collect();
        let mut rows = Vec::new();
        for (i, line) in lines {
            let cells = split_csv_line(line);
            if cells.len() != header.len() {
                return Err(format!("{path}:{}: {} cells where the header has {}", i + 1, cells.len(), header.len()));
            }
            rows.push((i + 1, cells));
        }
        Ok(Csv { path: path.to_string(), header, rows })
    }

    fn column(&self, name: &str) -> Result<usize, String> {
        self.header.iter().position(|h| h == name).ok_or_else(|| format!("{}: no column `{name}`", self.path))
    }

    /// The number in column `col` of the row on line `line`.
    fn number(&self, line: usize, cells: &[String], col: usize) -> Result<f64, String> {
        let cell = cells[col].trim();
        cell.parse().map_err(|_| format!("{}:{line}: `{}` is not a number: {cell:?}", self.path, self.header[col]))
    }
}

fn split_csv_line(line: &str) -> Vec<String> {
    let (mut cells, mut cell, mut quoted) = (Vec::new(), String::new(), false);
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cell.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => cells.push(std::mem::take(&mut cell)),
            (c, _) => cell.push(c),
        }
    }
    cells.push(cell);
    cells
}

/// `(bpp, d1_psnr)` of each `mean` row of a `pct-eval --csv` file, by rate.
fn read_eval_means(path: &Path) -> Result<Vec<(f64, f64)>, String> {
    let csv = Csv::read(path)?;
    let (row, bpp, psnr) = (csv.column("row")?, csv.column("bpp")?, csv.column("d1_psnr")?);
    let mut points = Vec::new();
    for (line, cells) in csv.rows.iter().filter(|(_, c)| c[row] == "mean") {
        let (x, y) = (csv.number(*line, cells, bpp)?, csv.number(*line, cells, psnr)?);
        // A lossless row (infinite PSNR) has no place on the axis; say so rather than drop it.
        if !y.is_finite() {
            eprintln!("plots: {}:{line}: D1 PSNR {y} (lossless) is left off the figure", csv.path);
            continue;
        }
        points.push((x, y));
    }
    if points.is_empty() {
        return Err(format!("{}: no `mean` rows (is it a pct-eval --csv file?)", csv.path));
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(points)
}

/// A peer codec's published point.
struct Peer {
    method: String,
    bpp: f64,
    d1_psnr: f64,
}

fn read_peers(path: &Path) -> Result<Vec<Peer>, String> {
    let csv = Csv::read(path)?;
    let (method, bpp, psnr) = (csv.column("method")?, csv.column("bpp")?, csv.column("d1_psnr")?);
    csv.rows
        .iter()
        .map(|(line, c)| {
            Ok(Peer {
                method: c[method].trim().to_string(),
                bpp: csv.number(*line, c, bpp)?,
                d1_psnr: csv.number(*line, c, psnr)?,
            })
        })
        .collect()
}

/// One Fig. 4 point: a code length's compression ratio and MSE (mean and spread over seeds).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fig4Point {
    l: f64,
    ratio: f64,
    mse: f64,
    mse_sd: f64,
}

/// Fig. 4's points, by method in the order they first appear, each method's by ratio.
fn read_fig4(path: &Path) -> Result<Vec<(String, Vec<Fig4Point>)>, String> {
    let csv = Csv::read(path)?;
    parse_fig4(&csv)
}

fn parse_fig4(csv: &Csv) -> Result<Vec<(String, Vec<Fig4Point>)>, String> {
    let cols = ["method", "l", "ratio", "mse", "mse_sd"].map(|c| csv.column(c));
    let [method, l, ratio, mse, mse_sd] = cols;
    let (method, l, ratio, mse, mse_sd) = (method?, l?, ratio?, mse?, mse_sd?);
    let mut order: Vec<String> = Vec::new();
    let mut by_method: BTreeMap<String, Vec<Fig4Point>> = BTreeMap::new();
    for (line, c) in &csv.rows {
        let p = Fig4Point {
            l: csv.number(*line, c, l)?,
            ratio: csv.number(*line, c, ratio)?,
            mse: csv.number(*line, c, mse)?,
            mse_sd: csv.number(*line, c, mse_sd)?,
        };
        if !(p.mse > 0.0 && p.mse.is_finite()) {
            return Err(format!("{}:{line}: mse {} cannot be drawn on a log scale", csv.path, p.mse));
        }
        if !(p.ratio.is_finite() && p.mse_sd.is_finite() && p.mse_sd >= 0.0) {
            return Err(format!(
                "{}:{line}: ratio {} or mse_sd {} is not a finite (non-negative) number",
                csv.path, p.ratio, p.mse_sd
            ));
        }
        let name = c[method].trim().to_string();
        if !by_method.contains_key(&name) {
            order.push(name.clone());
        }
        by_method.entry(name).or_default().push(p);
    }
    if order.is_empty() {
        return Err(format!("{}: no rows", csv.path));
    }
    Ok(order
        .into_iter()
        .map(|name| {
            let mut points = by_method.remove(&name).unwrap_or_default();
            points.sort_by(|a, b| a.ratio.total_cmp(&b.ratio));
            (name, points)
        })
        .collect())
}

fn drawing<E: std::fmt::Display>(e: E) -> String {
    format!("drawing failed: {e}")
}

/// The boxed legend of a chart's labelled series.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(drawing)
}

/// `lo..hi` widened by `pad` of its length on each side (and made non-empty).
fn padded(lo: f64, hi: f64, pad: f64) -> std::ops::Range<f64> {
    let span = (hi - lo).max(hi.abs() * 1e-3).max(1e-9);
    lo - pad * span..hi + pad * span
}

fn draw_rd<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    series: &[(String, Vec<(f64, f64)>)],
    peers: &[Peer],
) -> Result<(), String> {
    root.fill(&WHITE).map_err(drawing)?;
    let xs = series.iter().flat_map(|s| s.1.iter().map(|p| p.0)).chain(peers.iter().map(|p| p.bpp));
    let ys = series.iter().flat_map(|s| s.1.iter().map(|p| p.1)).chain(peers.iter().map(|p| p.d1_psnr));
    let x_max = xs.fold(0.0f64, f64::max);
    let (y_min, y_max) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max * 1.05, padded(y_min, y_max, 0.05))
        .map_err(drawing)?;
    chart
        .configure_mesh()
        .x_desc("geometry bits per input point")
        .y_desc("D1 PSNR (dB), pc_error -r 59.70")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(drawing)?;
    for (k, (label, points)) in series.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(2)))
            .map_err(drawing)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled()))).map_err(drawing)?;
    }
    // Peers: one marker shape and colour a method, in the order they first appear.
    let mut methods: Vec<&str> = Vec::new();
    for p in peers {
        if !methods.contains(&p.method.as_str()) {
            methods.push(&p.method);
        }
    }
    for (m, method) in methods.iter().enumerate() {
        let colour = PALETTE[(series.len() + m) % PALETTE.len()];
        let points: Vec<(f64, f64)> =
            peers.iter().filter(|p| p.method == *method).map(|p| (p.bpp, p.d1_psnr)).collect();
        chart
            .draw_series(points.iter().map(|&p| marker(m, p, colour)))
            .map_err(drawing)?
            .label(*method)
            .legend(move |(x, y)| marker(m, (x + 10, y), colour));
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)
}

/// The `shape`-th peer marker (cross, triangle, ring) at `at`.
fn marker<DB: DrawingBackend, C: Clone + 'static>(shape: usize, at: C, colour: RGBColor) -> DynElement<'static, DB, C> {
    match shape % 3 {
        0 => Cross::new(at, 7, colour.stroke_width(3)).into_dyn(),
        1 => TriangleMarker::new(at, 8, colour.filled()).into_dyn(),
        _ => Circle::new(at, 6, colour.stroke_width(3)).into_dyn(),
    }
}

fn draw_fig4<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    methods: &[(String, Vec<Fig4Point>)],
) -> Result<(), String> {
    root.fill(&WHITE).map_err(drawing)?;
    let all = || methods.iter().flat_map(|m| m.1.iter());
    let (x_min, x_max) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.ratio), b.max(p.ratio)));
    let (y_min, y_max) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        // An error bar below zero is cut at the point's half (a log axis has no zero).
        (a.min((p.mse - p.mse_sd).max(p.mse / 2.0)), b.max(p.mse + p.mse_sd))
    });
    let mut chart = ChartBuilder::on(root)
        .caption("Fig. 4: MSE against compression ratio", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(80)
        .build_cartesian_2d(padded(x_min, x_max, 0.05), (y_min / 1.3..y_max * 1.3).log_scale())
        .map_err(drawing)?;
    chart
        .configure_mesh()
        .x_desc("compression ratio")
        .y_desc("MSE (log scale)")
        .y_labels(16)
        .y_label_formatter(&|v| format!("{v:.1e}"))
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(drawing)?;
    for (k, (name, points)) in methods.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let width = if name == "PCT-GIN" { 3 } else { 2 };
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.ratio, p.mse)), colour.stroke_width(width)))
            .map_err(drawing)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(width)));
        chart
            .draw_series(points.iter().map(|p| {
                let low = (p.mse - p.mse_sd).max(p.mse / 2.0);
                ErrorBar::new_vertical(p.ratio, low, p.mse, p.mse + p.mse_sd, colour.filled(), 8)
            }))
            .map_err(drawing)?;
        chart
            .draw_series(points.iter().map(|p| {
                EmptyElement::at((p.ratio, p.mse))
                    + Circle::new((0, 0), 3, colour.filled())
                    + Text::new(format!("l={}", p.l), (8, -6), ("sans-serif", 13).into_font().color(&colour))
            }))
            .map_err(drawing)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A made-up Fig. 4 table: six methods, four code lengths (not results: a drawing test).
    fn fig4_csv() -> String {
        let mut s = String::from("method,l,ratio,mse,mse_sd\n");
        for (m, name) in ["PCT-GIN", "G-Random", "V-Random", "V-Kmeans", "PointNet", "DGCNN"].iter().enumerate() {
            for (i, l) in [9, 18, 36, 72].iter().enumerate() {
                let mse = 1e-2 * (m + 1) as f64 / (i + 1) as f64;
                s += &format!("{name},{l},{},{mse},{}\n", 1.6 * (1 << i) as f64, mse / 10.0);
            }
        }
        s
    }

    /// Renders into memory and counts the pixels of each colour in `colours`.
    fn pixels_of(
        colours: &[RGBColor],
        draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<(), String>,
    ) -> Vec<usize> {
        register_font().unwrap();
        let mut buf = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
            draw(&root).unwrap();
            root.present().unwrap();
        }
        colours
            .iter()
            .map(|c| buf.chunks_exact(3).filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2).count())
            .collect()
    }

    #[test]
    fn fig4_draws_one_line_per_method() {
        let csv = Csv::parse("fig4.csv", &fig4_csv()).unwrap();
        let methods = parse_fig4(&csv).unwrap();
        assert_eq!(methods.len(), 6);
        assert_eq!(methods[0].0, "PCT-GIN");
        assert_eq!(methods[0].1.len(), 4);
        assert!(methods[0].1.windows(2).all(|w| w[0].ratio < w[1].ratio));
        // Every method's colour is on the figure (its line, error bars, legend).
        let counts = pixels_of(&PALETTE[..6], |root| draw_fig4(root, &methods));
        for (k, &n) in counts.iter().enumerate() {
            assert!(n > 200, "method {k} has {n} pixels of its colour");
        }
        // Without the sixth method, its colour is nowhere.
        let counts = pixels_of(&PALETTE[..6], |root| draw_fig4(root, &methods[..5]));
        assert_eq!(counts[5], 0, "{counts:?}");
    }

    #[test]
    fn fig4_png_file() {
        let dir = tempfile::tempdir().unwrap();
        let (input, out) = (dir.path().join("fig4.csv"), dir.path().join("fig4.png"));
        std::fs::write(&input, fig4_csv()).unwrap();
        let args = ["fig4", input.to_str().unwrap(), out.to_str().unwrap()].map(String::from);
        run(&args).unwrap();
        let png = std::fs::read(&out).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: width and height, big-endian, at bytes 16..24.
        assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), SIZE.0);
        assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), SIZE.1);
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&out).unwrap().permissions().mode() & 0o777, 0o644);
        // Only the figure is left in the folder: no temporary file.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn bad_tables_are_named_by_file_line_and_column() {
        let err = |text: &str| parse_fig4(&Csv::parse("f.csv", text).unwrap()).unwrap_err();
        assert!(err("method,l,ratio,mse\nA,9,1,1\n").contains("f.csv: no column `mse_sd`"));
        let e = err("method,l,ratio,mse,mse_sd\nA,9,1,0.1,0\nA,18,2,x,0\n");
        assert!(e.contains("f.csv:3") && e.contains("`mse`") && e.contains("\"x\""), "{e}");
        assert!(err("method,l,ratio,mse,mse_sd\nA,9,1,0,0\n").contains("log scale"));
        assert!(err("method,l,ratio,mse,mse_sd\n").contains("no rows"));
        let short = Csv::parse("f.csv", "method,l,ratio,mse,mse_sd\nA,9,1\n").err().unwrap();
        assert!(short.contains("f.csv:2: 3 cells where the header has 5"), "{short}");
        // A wrong output name is refused before anything is drawn.
        let e = run(&["fig4", "f.csv", "out.jpg"].map(String::from)).unwrap_err();
        assert!(e.contains("f.csv"), "{e}");
    }

    #[test]
    fn rd_draws_the_modes_and_the_peers() {
        let dir = tempfile::tempdir().unwrap();
        let eval = dir.path().join("eval.csv");
        // As pct-eval --csv writes it: file rows (one with a quoted name), then the means.
        std::fs::write(
            &eval,
            "row,file,precision,bpp,bpp_total,d1_psnr,d2_psnr,mse,cd,hausdorff,enc_ms,dec_ms,points_ratio\n\
             file,\"a,b.bin\",0.01,6.5,6.5,88,93,1e-5,2e-5,0.008,100,10,1\n\
             mean,1,0.01,6.5,6.5,88,93,1e-5,2e-5,0.008,100,10,1\n\
             mean,1,0.05,3.7,3.7,74,79,4e-4,8e-4,0.04,100,10,1\n\
             mean,1,0.001,12.8,12.8,inf,inf,0,0,0,100,10,1\n",
        )
        .unwrap();
        let means = read_eval_means(&eval).unwrap();
        assert_eq!(means, vec![(3.7, 74.0), (6.5, 88.0)], "by rate, the lossless row left off");
        let peers = dir.path().join("peers.csv");
        std::fs::write(&peers, "method,bpp,d1_psnr\nDraco,11.7,86.7\nDraco,5.97,74.7\nG-PCC octree,2.35,70.2\n")
            .unwrap();
        let peers = read_peers(&peers).unwrap();
        let series = vec![("PCT".to_string(), means)];
        let counts = pixels_of(&PALETTE[..4], |root| draw_rd(root, "test", &series, &peers));
        assert!(counts[0] > 100 && counts[1] > 20 && counts[2] > 20, "{counts:?}");
        assert_eq!(counts[3], 0, "{counts:?}");
        let e = read_eval_means(&dir.path().join("missing.csv")).unwrap_err();
        assert!(e.contains("missing.csv"), "{e}");
    }
}
